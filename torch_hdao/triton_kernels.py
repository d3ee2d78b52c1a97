"""Triton kernels for CUDA: HDAO and PCF, each whole. Imported lazily; CPU-only
installs never import Triton. Notes, floors and measurements: ``TRITON_NOTES.md`` beside this file.

Each operator runs whole in its kernels: depth in, AO out (``hdao_sources``, ``hdao_ao``); uvz in,
visibility out (``pcf_bounds`` for skipping, ``pcf_fused``). Every float32 operation the torch
engines perform is performed here in the same order, with fp contraction off, IEEE division and
NaN-propagating min/max, and the valley sums are exact integers in float32: the HDAO output is
bit-identical to the shift engine's. Under ``TRITON_INTERPRET=1`` the kernels run on CPU tensors
(how CI checks them); ``tests/test_triton_compile.py`` compiles them for sm_90 without a GPU.
"""

from __future__ import annotations

import functools
import math
import os
import struct

import torch

from .pattern import REJECTION_OFFSETS, valley_pairs

__all__ = ["available", "interpreting", "usable", "hdao_triton", "pcf_triton"]


def interpreting() -> bool:
    """True under Triton's CPU interpreter (``TRITON_INTERPRET=1``): the kernels run on CPU tensors,
    which is how CI checks them without a GPU."""
    if os.environ.get("TRITON_INTERPRET") != "1":
        return False
    try:
        import triton  # noqa: F401
    except ImportError:
        return False
    return True


def usable(device: torch.device | None) -> bool:
    """Whether the kernels can run on ``device``: CUDA with Triton, or any device under the interpreter."""
    return (device is not None and device.type == "cuda" and available()) or interpreting()


@functools.lru_cache(maxsize=1)
def available() -> bool:
    """True when Triton imports and a CUDA device is present."""
    if not torch.cuda.is_available():
        return False
    try:
        import triton  # noqa: F401
        import triton.language  # noqa: F401
    except ImportError:
        return False
    return True


@functools.lru_cache(maxsize=None)
def _kernels():
    import triton
    import triton.language as tl

    @triton.jit
    def hdao_sources(depth_ptr, normal_ptr, consts_ptr, out_ptr, H, W, HP, plane, copy_stride, source_stride,
                     sd_b, sd_y, sd_x, sn_b, sn_c, sn_y, sn_x, normal_scale, near_far, span, near,
                     WP: tl.constexpr, R: tl.constexpr, V: tl.constexpr, CONVENTION: tl.constexpr,
                     SOURCES: tl.constexpr, PER_BATCH: tl.constexpr, BY: tl.constexpr, BX: tl.constexpr):
        # Camera Z (and z + n.z * normal_scale) of the edge-padded map, in V copies: copy k holds
        # the padded map shifted left by k texels, so every texel offset of the pattern is an
        # aligned vector load from one of them.
        b = tl.program_id(2)
        py = tl.program_id(1) * BY + tl.arange(0, BY)[:, None]
        px = tl.program_id(0) * BX + tl.arange(0, BX)[None, :]
        m = (py < HP) & (px < WP)
        y = tl.minimum(tl.maximum(py - R, 0), H - 1)  # clamp-to-edge addressing
        if PER_BATCH:  # near/far given per batch element: the (B, 3) constants
            near_far = tl.load(consts_ptr + 3 * b)
            span = tl.load(consts_ptr + 3 * b + 1)
            near = tl.load(consts_ptr + 3 * b + 2)
        for k in tl.static_range(V):
            x = tl.minimum(tl.maximum(px - R + k, 0), W - 1)
            d = tl.load(depth_ptr + b * sd_b + y * sd_y + x * sd_x).to(tl.float32)
            # camera_z's operations in its order, each rounded (fp fusion is off): its bits.
            if CONVENTION == 3:
                z = d
            else:
                if CONVENTION == 1:
                    t = d
                else:
                    t = 1.0 - d
                z = tl.math.div_rn(near_far, near + t * span)
            dst = out_ptr + b * plane + k * copy_stride + py * WP + px
            tl.store(dst, z, mask=m)
            if SOURCES == 2:
                nz = tl.load(normal_ptr + b * sn_b + 2 * sn_c + y * sn_y + x * sn_x).to(tl.float32)
                tl.store(dst + source_stride, z + nz * normal_scale, mask=m)

    @triton.jit
    def hdao_ao(src_ptr, normal_ptr, out_ptr, flag_ptr, H, W, plane, copy_stride, source_stride,
                tiles_x, tiles_per_image, sn_b, sn_c, sn_y, sn_x, so_b, so_y, so_x,
                accept, reject, accept_angle, norm, intensity,
                WP: tl.constexpr, R: tl.constexpr, PAIRS: tl.constexpr, CENTRE: tl.constexpr,
                SOURCES: tl.constexpr, REJECT: tl.constexpr, REJECT_PAIRS: tl.constexpr, SKIP: tl.constexpr,
                APRON_BLOCKS: tl.constexpr, T: tl.constexpr, FENCE: tl.constexpr):
        tile = tl.program_id(0)
        b = tile // tiles_per_image
        t = tile % tiles_per_image
        y0 = (t // tiles_x) * T
        x0 = (t % tiles_x) * T
        ys = y0 + tl.arange(0, T)[:, None]
        xs = x0 + tl.arange(0, T)[None, :]
        inside = (ys < H) & (xs < W)
        go = tile >= 0
        factor = tl.zeros((T, T), dtype=tl.float32)
        if REJECT:
            # rejection_factor's operations in its order.
            s = tl.zeros((T, T), dtype=tl.float32)
            nb = normal_ptr + b * sn_b
            for i in tl.static_range(4):
                p1 = nb + tl.minimum(tl.maximum(ys + REJECT_PAIRS[i][1], 0), H - 1) * sn_y \
                    + tl.minimum(tl.maximum(xs + REJECT_PAIRS[i][0], 0), W - 1) * sn_x
                p2 = nb + tl.minimum(tl.maximum(ys + REJECT_PAIRS[i][3], 0), H - 1) * sn_y \
                    + tl.minimum(tl.maximum(xs + REJECT_PAIRS[i][2], 0), W - 1) * sn_x
                dot = tl.load(p1).to(tl.float32) * tl.load(p2).to(tl.float32) \
                    + tl.load(p1 + sn_c).to(tl.float32) * tl.load(p2 + sn_c).to(tl.float32)
                dot = dot + tl.load(p1 + 2 * sn_c).to(tl.float32) * tl.load(p2 + 2 * sn_c).to(tl.float32)
                s = s + tl.where((dot > accept_angle) | (dot != dot), 0.0, 1.0 - tl.abs(dot) * 0.25)
            factor = 0.5 + s * 0.25
            if SKIP:  # the kernel runs only where f > 0.5: a tile with no such pixel is done
                go = tl.max((inside & (factor > 0.5)).to(tl.int32)) > 0
        if SKIP:
            # active_tiles' test on this tile's exact apron: when max(c) - min(a) <= accept or
            # min(c) - max(a) >= reject for every source, every pair's c - a fails (rounding is
            # monotonic) and the sum is exactly 0. NaN forms no valley and is left out.
            hit = tile < 0
            for si in tl.static_range(SOURCES):
                base = src_ptr + b * plane + si * source_stride
                c = tl.load(base + (ys + R) * WP + (xs + R))
                ok = inside & (c == c)
                c_hi = tl.max(tl.where(ok, c, float("-inf")))
                c_lo = tl.min(tl.where(ok, c, float("inf")))
                a_lo = tl.full((T, T), float("inf"), tl.float32)
                a_hi = tl.full((T, T), float("-inf"), tl.float32)
                for by in tl.static_range(APRON_BLOCKS):
                    for bx in tl.static_range(APRON_BLOCKS):
                        ry = ys + by * T
                        rx = xs + bx * T
                        m = (ry < y0 + T + 2 * R) & (rx < x0 + T + 2 * R)
                        a = tl.load(base + ry * WP + rx, mask=m, other=float("nan"))
                        a_lo = tl.minimum(a_lo, tl.where(a == a, a, float("inf")))
                        a_hi = tl.maximum(a_hi, tl.where(a == a, a, float("-inf")))
                hit = hit | ((c_hi - tl.min(a_lo) > accept) & (c_lo - tl.max(a_hi) < reject))
            go = go & hit
        units = tl.zeros((T, T), dtype=tl.float32)
        if go:
            row = (ys + R) * WP + xs
            for si in tl.static_range(SOURCES):
                base = src_ptr + b * plane + si * source_stride
                c = tl.load(base + CENTRE[1] * copy_stride + row + CENTRE[0])
                for p in tl.static_range(len(PAIRS)):
                    # PAIRS[p]: main offset, main copy, twin offset, twin copy, weight units.
                    a = tl.load(base + PAIRS[p][1] * copy_stride + row + PAIRS[p][0])
                    bb = tl.load(base + PAIRS[p][3] * copy_stride + row + PAIRS[p][2])
                    da = c - a
                    db = c - bb
                    # NaN must propagate as in torch.minimum (PTX min.f32 would drop it and let
                    # a NaN twin form a valley): min.NaN / max.NaN, one instruction each.
                    valley = (tl.minimum(da, db, propagate_nan=tl.PropagateNan.ALL) > accept) \
                        & (tl.maximum(da, db, propagate_nan=tl.PropagateNan.ALL) < reject)
                    units += tl.where(valley, PAIRS[p][4], 0.0)
                    if FENCE > 0 and p % FENCE == FENCE - 1:
                        # The arithmetic is pure, so the compiler would sink all of it below
                        # the last load and keep every loaded value alive (spilling). Passing
                        # the sum through an opaque move every FENCE pairs pins it here.
                        units = tl.inline_asm_elementwise("mov.b32 $0, $1;", "=r,r", [units], dtype=tl.float32,
                                                          is_pure=False, pack=1)
        # hdao's epilogue, operation for operation.
        if REJECT:
            units = units * factor
        occlusion = tl.math.div_rn(units, norm) * intensity
        ao = 1.0 - tl.minimum(tl.maximum(occlusion, 0.0, propagate_nan=tl.PropagateNan.ALL), 1.0,
                              propagate_nan=tl.PropagateNan.ALL)  # torch.clamp keeps NaN
        if REJECT:
            ao = tl.where(factor > 0.5, ao, 1.0)
        tl.store(out_ptr + b * so_b + ys * so_y + xs * so_x, ao.to(out_ptr.dtype.element_ty), mask=inside)
        tl.store(flag_ptr + tile, go.to(tl.int8))

    @triton.jit
    def pcf_bounds(map_ptr, lo_ptr, hi_ptr, HS, WS, sm_b, sm_y, sm_x, blocks_y, blocks_x,
                   BLOCK: tl.constexpr, PER_PROGRAM: tl.constexpr):
        # Min and max of each BLOCK x BLOCK block of the shadow map, NaN counted as -inf (it never
        # lights): the coarse bounds of the skip test. A program reads one row of PER_PROGRAM blocks.
        b = tl.program_id(2)
        by = tl.program_id(1)
        bx0 = tl.program_id(0) * PER_PROGRAM
        ys = by * BLOCK + tl.arange(0, BLOCK)[:, None]
        xs = bx0 * BLOCK + tl.arange(0, BLOCK * PER_PROGRAM)[None, :]
        m = (ys < HS) & (xs < WS)
        tex = tl.load(map_ptr + b * sm_b + ys * sm_y + xs * sm_x, mask=m, other=0.0).to(tl.float32)
        tex = tl.where(tex == tex, tex, float("-inf"))
        lo = tl.min(tl.reshape(tl.where(m, tex, float("inf")), (BLOCK, PER_PROGRAM, BLOCK)), axis=2)
        hi = tl.max(tl.reshape(tl.where(m, tex, float("-inf")), (BLOCK, PER_PROGRAM, BLOCK)), axis=2)
        cells = bx0 + tl.arange(0, PER_PROGRAM)
        dst = (b * blocks_y + by) * blocks_x + cells
        tl.store(lo_ptr + dst, tl.min(lo, axis=0), mask=cells < blocks_x)
        tl.store(hi_ptr + dst, tl.max(hi, axis=0), mask=cells < blocks_x)

    @triton.jit
    def pcf_fused(map_ptr, uvz_ptr, out_ptr, count_ptr, lo_ptr, hi_ptr, bias64_ptr, n, H, W, HS, WS,
                  sm_b, sm_y, sm_x, su_b, su_c, su_y, su_x, so_b, so_y, so_x, blocks_y, blocks_x, bias32,
                  SIZE: tl.constexpr, TAPS: tl.constexpr, GX: tl.constexpr, GY: tl.constexpr,
                  SEPARABLE: tl.constexpr, INV_TOTAL: tl.constexpr, HAS_BIAS: tl.constexpr, SKIP: tl.constexpr,
                  SKIP_BLOCK: tl.constexpr, SKIP_SPAN: tl.constexpr, BLOCK: tl.constexpr):
        # One receiver per lane: texel coordinates and the compare depth exactly as pcf() forms them
        # (float64 positions, the rounded-up threshold), the coarse lit / shadowed test, then the
        # N x N footprint, each texel read once with its summed bilinear tap weight.
        i = tl.program_id(0) * BLOCK + tl.arange(0, BLOCK)
        m = i < n
        b = i // (H * W)
        r = i % (H * W)
        y = r // W
        x = r % W
        src = uvz_ptr + b * su_b + y * su_y + x * su_x
        u = tl.load(src, mask=m, other=0.0).to(tl.float32)
        v = tl.load(src + su_c, mask=m, other=0.0).to(tl.float32)
        z = tl.load(src + 2 * su_c, mask=m, other=0.0).to(tl.float32)
        nan_receiver = (u != u) | (v != v) | (z != z)
        pu = u.to(tl.float64) * WS.to(tl.float64)
        pu = tl.minimum(tl.maximum(tl.where(pu == pu, pu, 0.0), -16777216.0), WS.to(tl.float64) + 16777216.0)
        pv = v.to(tl.float64) * HS.to(tl.float64)
        pv = tl.minimum(tl.maximum(tl.where(pv == pv, pv, 0.0), -16777216.0), HS.to(tl.float64) + 16777216.0)
        start_x = pu - 0.5 - (SIZE - 2) * 0.5  # texel positions clamped 2**24 past the edge, as pcf()
        start_y = pv - 0.5 - (SIZE - 2) * 0.5
        fbx = tl.floor(start_x)
        fby = tl.floor(start_y)
        fx = (start_x - fbx).to(tl.float32)
        fy = (start_y - fby).to(tl.float32)
        bx = fbx.to(tl.int32)
        by = fby.to(tl.int32)
        zc = z
        if HAS_BIAS:  # _compare_depth: fl(z - bias), one ulp up where it rounded down
            rounded = z - bias32
            down = rounded.to(tl.float64) < z.to(tl.float64) - tl.load(bias64_ptr)
            bits = rounded.to(tl.int32, bitcast=True)
            up = tl.where(rounded == 0.0, 1, tl.where(bits >= 0, bits + 1, bits - 1)).to(tl.float32, bitcast=True)
            zc = tl.where(down, up, rounded)
        vis = tl.where(nan_receiver, 1.0, 0.0)
        todo = m & ~nan_receiver
        plane = b * sm_b
        if SKIP:
            # Bounds over the blocks that hold the (clamped) footprint: coarser than the footprint,
            # so "lit" and "shadowed" are only claimed where the exact test would claim them.
            x0 = tl.minimum(tl.maximum(bx, 0), WS - 1) // SKIP_BLOCK
            x1 = tl.minimum(tl.maximum(bx + SIZE - 1, 0), WS - 1) // SKIP_BLOCK
            y0 = tl.minimum(tl.maximum(by, 0), HS - 1) // SKIP_BLOCK
            y1 = tl.minimum(tl.maximum(by + SIZE - 1, 0), HS - 1) // SKIP_BLOCK
            lo = tl.full((BLOCK,), float("inf"), tl.float32)
            hi = tl.full((BLOCK,), float("-inf"), tl.float32)
            for j in tl.static_range(SKIP_SPAN):
                for k in tl.static_range(SKIP_SPAN):
                    cell = (b * blocks_y + tl.minimum(y0 + j, y1)) * blocks_x + tl.minimum(x0 + k, x1)
                    lo = tl.minimum(lo, tl.load(lo_ptr + cell, mask=todo, other=float("inf")))
                    hi = tl.maximum(hi, tl.load(hi_ptr + cell, mask=todo, other=float("-inf")))
            lit = (zc <= lo) & (zc > float("-inf"))
            dark = zc > hi
            vis = tl.where(todo & lit, 1.0, vis)
            todo = todo & ~lit & ~dark
        filtered = tl.sum(todo.to(tl.int32))
        if filtered > 0:
            gx0 = 1.0 - fx
            gy0 = 1.0 - fy
            acc = tl.zeros((BLOCK,), dtype=tl.float32)
            for ty in tl.static_range(SIZE):
                # Clamp-to-edge addressing; the N column offsets are shared by every row.
                row_ptr = map_ptr + plane + tl.minimum(tl.maximum(by + ty, 0), HS - 1) * sm_y
                row_sum = tl.zeros((BLOCK,), dtype=tl.float32)
                for tx in tl.static_range(SIZE):
                    tex = tl.load(row_ptr + tl.minimum(tl.maximum(bx + tx, 0), WS - 1) * sm_x, mask=todo,
                                  other=0.0).to(tl.float32)
                    if SEPARABLE:  # t(x, y) = Ty(y) Tx(x); the compiler keeps the 2N factors
                        weight = gx0 * GX[tx + 1] + fx * GX[tx]
                    else:  # TAPS holds w padded by a zero row and column on each side
                        weight = gy0 * (gx0 * TAPS[ty + 1][tx + 1] + fx * TAPS[ty + 1][tx]) \
                            + fy * (gx0 * TAPS[ty][tx + 1] + fx * TAPS[ty][tx])
                    row_sum += tl.where(zc <= tex, weight, 0.0)
                if SEPARABLE:
                    acc += (gy0 * GY[ty + 1] + fy * GY[ty]) * row_sum
                else:
                    acc += row_sum
            vis = tl.where(todo, acc * INV_TOTAL, vis)
        tl.store(out_ptr + b * so_b + y * so_y + x * so_x, vis.to(out_ptr.dtype.element_ty), mask=m)
        tl.atomic_add(count_ptr, filtered)

    return hdao_sources, hdao_ao, pcf_bounds, pcf_fused


# Copies of the padded camera Z, shifted by 0..VECTOR-1 texels, so that every pair's loads are
# aligned VECTOR-wide vector loads (see TRITON_NOTES.md); the scratch is VECTOR x sources x the
# padded image.
VECTOR = 2
HDAO_WARPS = 8
HDAO_FENCE = 8
_CONVENTION_CODES = {"d3d": 0, "reversed": 1, "opengl": 2, "linear": 3}


def f32(value: float) -> float:
    """``value`` rounded to float32 (nearest, as ``torch.tensor(value, dtype=torch.float32)``)."""
    try:
        return struct.unpack("f", struct.pack("f", value))[0]
    except OverflowError:  # beyond float32's range: torch rounds it to an infinity
        return math.copysign(math.inf, value)


@functools.lru_cache(maxsize=64)
def _hdao_plan(h: int, w: int, rings: int, scale: tuple[float, float], sources: int, tile: int, vector: int) -> dict:
    """Everything about a launch that depends only on the shape and the pattern, computed once:
    the per-call cost on the host is then two kernel launches."""
    pairs = valley_pairs(rings, scale)
    r = pairs.reach
    tiles_y, tiles_x = _cdiv(h, tile), _cdiv(w, tile)
    hp = tiles_y * tile + 2 * r  # every load of every tile, partial ones too, lies inside: no masks
    wp = _cdiv(tiles_x * tile + 2 * r, 16) * 16

    def texel(dx: int, dy: int) -> tuple[int, int]:
        """A texel's (offset from the pixel's row start, copy) in the shifted copies."""
        k = (r + dx) % vector
        return dy * wp + r + dx - k, k

    table = tuple((*texel(*m), *texel(*t), float(u)) for m, t, u in zip(pairs.main, pairs.twin, pairs.weight_units))
    return dict(total_units=pairs.total_units, r=r, tiles=tiles_y * tiles_x, tiles_x=tiles_x, hp=hp, wp=wp,
                plane=hp * wp, table=table, centre=texel(0, 0), apron_blocks=_cdiv(tile + 2 * r, tile),
                reject_pairs=tuple((px, py, -(px + 1), -(py + 1)) for px, py in REJECTION_OFFSETS))


def hdao_triton(depth: torch.Tensor, normals: torch.Tensor | None, planes: tuple[float, float, float] | torch.Tensor,
                rings: int, kernel_scale: tuple[float, float], *, convention: str, use_normals: bool,
                normal_rejection: bool, accept: float, reject: float, accept_angle: float, normal_scale: float,
                intensity: float, skip: bool, tile: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The whole of ``hdao`` in two kernels: depth in, AO out, bit-identical to the shift engine.

    ``hdao_sources`` writes camera Z (and the normal-offset Z) of the edge-padded map in
    :data:`VECTOR` shifted copies; ``hdao_ao`` runs per tile: early-rejection factor, the exact
    tile test, the valley sums (texel offsets as compile-time constants) and the normalisation.
    The float32 operations are the torch engines' in the same order, with fp contraction off and
    IEEE division, so every rounding is the same.

    Args:
        depth: (B, 1, H, W) depth, any float dtype but float64, on CUDA (or the CPU under the
            interpreter).
        normals: (B, 3, H, W) or None.
        planes: :func:`torch_hdao.depth.plane_constants` as float32 values: three floats shared
            by the batch, or a (B, 3) float32 tensor on the depth's device.
        rings, kernel_scale: the pattern (:func:`torch_hdao.pattern.valley_pairs`).
        accept, reject, accept_angle, normal_scale, intensity: float32 values (see :func:`f32`).
        skip, tile: tile skipping and the tile side.

    Returns:
        AO (B, 1, H, W) in ``depth``'s dtype, and a (B * tiles) int8 tensor: 1 where a tile was computed.
    """
    sources_k, ao_k, _, _ = _kernels()
    b, _, h, w = depth.shape
    v, sources = VECTOR, 2 if use_normals else 1
    plan = _hdao_plan(h, w, rings, kernel_scale, sources, tile, v)
    norm = float((3 if use_normals else 2) * plan["total_units"])
    hp, wp, plane, tiles = plan["hp"], plan["wp"], plan["plane"], plan["tiles"]
    out = torch.empty_like(depth)
    flags = torch.empty(b * tiles, dtype=torch.int8, device=depth.device)
    nrm = normals if normals is not None else depth
    per_batch = isinstance(planes, torch.Tensor)
    scalars = (0.0, 0.0, 0.0) if per_batch else planes
    fence = 0 if interpreting() else HDAO_FENCE
    # Offsets are int32 inside a launch: the batch goes in chunks whose scratch, depth, normals and
    # output offsets all stay below 2**31 elements.
    chunk = _batch_chunk(depth, nrm, out, scratch_per_image=sources * v * plane)
    for b0 in range(0, b, chunk):
        nb = min(chunk, b - b0)
        d, n, o = (depth, nrm, out) if nb == b else (depth[b0:b0 + nb], nrm[b0:b0 + nb], out[b0:b0 + nb])
        consts = planes[b0:b0 + nb] if per_batch else depth
        scratch = torch.empty(sources * v * nb * plane, dtype=torch.float32, device=depth.device)
        copy_stride, source_stride = nb * plane, v * nb * plane
        sources_k[(_cdiv(wp, 128), _cdiv(hp, 8), nb)](
            d, n, consts, scratch, h, w, hp, plane, copy_stride, source_stride,
            d.stride(0), d.stride(2), d.stride(3), n.stride(0), n.stride(1), n.stride(2), n.stride(3), normal_scale,
            *scalars, WP=wp, R=plan["r"], V=v, CONVENTION=_CONVENTION_CODES[convention], SOURCES=sources,
            PER_BATCH=per_batch, BY=8, BX=128, num_warps=4, enable_fp_fusion=False)
        ao_k[(nb * tiles,)](
            scratch, n, o, flags[b0 * tiles:], h, w, plane, copy_stride, source_stride,
            plan["tiles_x"], tiles, n.stride(0), n.stride(1), n.stride(2), n.stride(3),
            o.stride(0), o.stride(2), o.stride(3), accept, reject, accept_angle, norm, intensity,
            WP=wp, R=plan["r"], PAIRS=plan["table"], CENTRE=plan["centre"], SOURCES=sources, REJECT=normal_rejection,
            REJECT_PAIRS=plan["reject_pairs"], SKIP=skip, APRON_BLOCKS=plan["apron_blocks"], T=tile, FENCE=fence,
            num_warps=HDAO_WARPS, enable_fp_fusion=False)
    return out, flags


@functools.lru_cache(maxsize=32)
def _device_scalar(value: float, device: torch.device) -> torch.Tensor:
    """A float64 scalar on the device, made once: a Triton scalar argument is float32, and a fresh
    host-to-device copy per call would make the host wait for the GPU."""
    return torch.tensor([value], dtype=torch.float64, device=device)


PCF_BLOCK = 128
PCF_WARPS = 4
# Side of the shadow-map blocks whose min and max the skip test reads.
PCF_SKIP_BLOCK = 8


def pcf_triton(shadow_map: torch.Tensor, uvz: torch.Tensor, W: list[list[float]], depth_bias: float, skip: bool,
               separable_factors: tuple[list[float], list[float]] | None) -> tuple[torch.Tensor, torch.Tensor]:
    """The whole of ``pcf`` (no receiver-plane bias) in one kernel, two with ``skip``.

    Args:
        shadow_map: (B, 1, Hs, Ws), any float dtype but float64.
        uvz: (B, 3, H, W) receivers, same dtype.
        W: the (N-1) x (N-1) tap weights.
        depth_bias: the compare bias.
        skip: answer receivers whose footprint's blocks are all lit or all shadowing without filtering.
        separable_factors: ``(wx, wy)`` with ``W[j][i] = wy[j] wx[i]``, or None.

    Returns:
        Visibility (B, 1, H, W) in ``uvz``'s dtype, and the number of receivers filtered (a 1-element
        int32 tensor).
    """
    _, _, bounds_k, fused_k = _kernels()
    b, _, h, w = uvz.shape
    hs, ws = shadow_map.shape[-2:]
    size = len(W) + 1
    taps = [[0.0] * (size + 1) for _ in range(size + 1)]
    for j in range(size - 1):
        for i in range(size - 1):
            taps[j + 1][i + 1] = float(W[j][i])
    wx, wy = separable_factors if separable_factors is not None else ([0.0] * (size - 1), [0.0] * (size - 1))
    inv_total = 1.0 / math.fsum(math.fsum(row) for row in W)
    out = torch.empty(b, 1, h, w, dtype=uvz.dtype, device=uvz.device)
    count = torch.zeros(1, dtype=torch.int32, device=uvz.device)
    blocks_y, blocks_x = _cdiv(hs, PCF_SKIP_BLOCK), _cdiv(ws, PCF_SKIP_BLOCK)
    bias64 = _device_scalar(float(depth_bias), uvz.device) if depth_bias != 0.0 else count
    chunk = _batch_chunk(shadow_map, uvz, out)  # int32 offsets inside each launch
    for b0 in range(0, b if h * w else 0, chunk):
        nb = min(chunk, b - b0)
        sm, rv, o = (shadow_map, uvz, out) if nb == b else (shadow_map[b0:b0 + nb], uvz[b0:b0 + nb], out[b0:b0 + nb])
        if skip:
            lo = torch.empty(nb * blocks_y * blocks_x, dtype=torch.float32, device=uvz.device)
            hi = torch.empty_like(lo)
            per_program = 32
            bounds_k[(_cdiv(blocks_x, per_program), blocks_y, nb)](
                sm, lo, hi, hs, ws, sm.stride(0), sm.stride(2), sm.stride(3), blocks_y, blocks_x,
                BLOCK=PCF_SKIP_BLOCK, PER_PROGRAM=per_program, num_warps=4)
        else:
            lo = hi = count
        n = nb * h * w
        fused_k[(_cdiv(n, PCF_BLOCK),)](
            sm, rv, o, count, lo, hi, bias64, n, h, w, hs, ws, sm.stride(0), sm.stride(2), sm.stride(3),
            rv.stride(0), rv.stride(1), rv.stride(2), rv.stride(3), o.stride(0), o.stride(2), o.stride(3),
            blocks_y, blocks_x, f32(float(depth_bias)),
            SIZE=size, TAPS=tuple(tuple(r) for r in taps), GX=(0.0, *map(float, wx), 0.0),
            GY=(0.0, *map(float, wy), 0.0), SEPARABLE=separable_factors is not None, INV_TOTAL=inv_total,
            HAS_BIAS=depth_bias != 0.0, SKIP=skip, SKIP_BLOCK=PCF_SKIP_BLOCK,
            SKIP_SPAN=_cdiv(size - 1, PCF_SKIP_BLOCK) + 1, BLOCK=PCF_BLOCK, num_warps=PCF_WARPS)
    return out, count


def _batch_chunk(*tensors: torch.Tensor, scratch_per_image: int = 0) -> int:
    """Batch elements per launch such that every element offset in ``tensors`` (and in a scratch
    buffer of ``scratch_per_image`` elements an image) fits in int32."""
    per_image = max([t[0].numel() if t.shape[0] else 1 for t in tensors] + [t.stride(0) for t in tensors]
                    + [scratch_per_image, 1])
    if per_image > 2**31 - 1:
        raise ValueError(f"one image of {per_image} elements is too large for the Triton kernels' int32 offsets; "
                         "use engine='shift' / method='gather'")
    return max(1, (2**31 - 1) // per_image)


def _cdiv(a: int, b: int) -> int:
    return -(-a // b)
