"""Triton kernels for CUDA: HDAO valley sums and the PCF filter. Imported lazily; CPU-only
installs never import Triton. Notes, floors and measurements: ``TRITON_NOTES.md`` beside this file.

Both kernels compute only the part of the operator that is all arithmetic; what comes before and
after (camera Z, the normal-offset source, the early-rejection factor, the tile test, texel
coordinates, the final normalisation) is the same torch code every engine uses, so the Triton
engine's output is bit-identical to the shift engine's: the valley sums are exact integers in
float32 and the comparisons are the same float32 subtractions and compares.
"""

from __future__ import annotations

import functools

import torch

from .pattern import ValleyPairs

__all__ = ["available", "valley_units_triton", "pcf_triton"]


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
    def hdao_units(src_ptr, src2_ptr, out_ptr, active_ptr, offs_ptr, wts_ptr,
                   H, W, Wp, plane, tiles_x, tiles_per_image, accept, reject,
                   R: tl.constexpr, N_PAIRS: tl.constexpr, TWO: tl.constexpr, USE_ACTIVE: tl.constexpr,
                   TILE: tl.constexpr):
        tile = tl.program_id(0)
        b = tile // tiles_per_image
        t = tile % tiles_per_image
        ty = t // tiles_x
        tx = t % tiles_x
        ys = ty * TILE + tl.arange(0, TILE)[:, None]
        xs = tx * TILE + tl.arange(0, TILE)[None, :]
        inside = (ys < H) & (xs < W)
        acc = tl.zeros((TILE, TILE), dtype=tl.float32)
        if USE_ACTIVE:
            go = tl.load(active_ptr + tile) != 0  # an inactive tile's sums are 0: skip its loads
        else:
            go = tile >= 0
        if go:
            centre = (ys + R) * Wp + (xs + R)
            base = src_ptr + b * plane
            c = tl.load(base + centre, mask=inside, other=0.0)
            if TWO:
                base2 = src2_ptr + b * plane
                c2 = tl.load(base2 + centre, mask=inside, other=0.0)
            for p in tl.static_range(N_PAIRS):
                m_off = tl.load(offs_ptr + 2 * p)
                t_off = tl.load(offs_ptr + 2 * p + 1)
                wt = tl.load(wts_ptr + p)
                a = tl.load(base + centre + m_off, mask=inside, other=0.0)
                bb = tl.load(base + centre + t_off, mask=inside, other=0.0)
                da = c - a
                db = c - bb
                v = (tl.minimum(da, db) > accept) & (tl.maximum(da, db) < reject)
                acc += tl.where(v, wt, 0.0)
                if TWO:
                    a2 = tl.load(base2 + centre + m_off, mask=inside, other=0.0)
                    b2 = tl.load(base2 + centre + t_off, mask=inside, other=0.0)
                    da2 = c2 - a2
                    db2 = c2 - b2
                    v2 = (tl.minimum(da2, db2) > accept) & (tl.maximum(da2, db2) < reject)
                    acc += tl.where(v2, wt, 0.0)
        tl.store(out_ptr + b * H * W + ys * W + xs, acc, mask=inside)

    @triton.jit
    def pcf_filter(tex_ptr, boff_ptr, bx_ptr, by_ptr, fx_ptr, fy_ptr, z_ptr, todo_ptr, w_ptr, out_ptr,
                   n, hs, ws, inv_total,
                   SIZE: tl.constexpr, BLOCK: tl.constexpr):
        pid = tl.program_id(0)
        i = pid * BLOCK + tl.arange(0, BLOCK)
        m = i < n
        todo = tl.load(todo_ptr + i, mask=m, other=0) != 0
        mm = m & todo
        bx = tl.load(bx_ptr + i, mask=mm, other=0)
        by = tl.load(by_ptr + i, mask=mm, other=0)
        fx = tl.load(fx_ptr + i, mask=mm, other=0.0)
        fy = tl.load(fy_ptr + i, mask=mm, other=0.0)
        zc = tl.load(z_ptr + i, mask=mm, other=0.0)
        boff = tl.load(boff_ptr + i, mask=mm, other=0)
        gx0 = 1.0 - fx
        gy0 = 1.0 - fy
        acc = tl.zeros((BLOCK,), dtype=tl.float32)
        for y in tl.static_range(SIZE):
            row = tl.minimum(tl.maximum(by + y, 0), hs - 1)
            for x in tl.static_range(SIZE):
                col = tl.minimum(tl.maximum(bx + x, 0), ws - 1)
                # t(x, y) = (1-fy)((1-fx) w[y][x] + fx w[y][x-1]) + fy((1-fx) w[y-1][x] + fx w[y-1][x-1]),
                # with w padded by a zero row and column on each side: w_ptr holds (SIZE+1)^2 values.
                w00 = tl.load(w_ptr + (y + 1) * (SIZE + 1) + (x + 1))
                w01 = tl.load(w_ptr + (y + 1) * (SIZE + 1) + x)
                w10 = tl.load(w_ptr + y * (SIZE + 1) + (x + 1))
                w11 = tl.load(w_ptr + y * (SIZE + 1) + x)
                tw = gy0 * (gx0 * w00 + fx * w01) + fy * (gx0 * w10 + fx * w11)
                tex = tl.load(tex_ptr + boff + row * ws + col, mask=mm, other=0.0)
                acc += tl.where(zc <= tex, tw, 0.0)
        tl.store(out_ptr + i, acc * inv_total, mask=mm)

    return hdao_units, pcf_filter


def valley_units_triton(sources: list[torch.Tensor], pairs: ValleyPairs, accept: float | torch.Tensor,
                        reject: float | torch.Tensor, active: torch.Tensor | None, tile: int) -> torch.Tensor:
    """Valley sums of unpadded (B, H, W) float32 CUDA sources; ``active`` (B, ty, tx) or None."""
    hdao_units, _ = _kernels()
    r = pairs.reach
    first = sources[0]
    b, h, w = first.shape
    padded = [torch.nn.functional.pad(s[:, None], (r, r, r, r), mode="replicate")[:, 0].contiguous() for s in sources]
    wp = w + 2 * r
    # Each pair as two flat offsets from the centre texel of the padded map, and its weight.
    offs = torch.tensor([[my * wp + mx, ty * wp + tx] for (mx, my), (tx, ty) in zip(pairs.main, pairs.twin)],
                        dtype=torch.int32, device=first.device).reshape(-1)
    wts = torch.tensor(pairs.weight_units, dtype=torch.float32, device=first.device)
    tiles_y, tiles_x = _cdiv(h, tile), _cdiv(w, tile)
    out = torch.empty(b, h, w, dtype=torch.float32, device=first.device)
    act = active.reshape(-1).to(torch.int8).contiguous() if active is not None else out
    grid = (b * tiles_y * tiles_x,)
    hdao_units[grid](padded[0], padded[-1], out, act, offs, wts, h, w, wp, (h + 2 * r) * wp, tiles_x,
                     tiles_y * tiles_x, float(accept), float(reject), R=r, N_PAIRS=len(pairs), TWO=len(padded) == 2,
                     USE_ACTIVE=active is not None, TILE=tile, num_warps=4)
    return out


def pcf_triton(texels: torch.Tensor, batch_offset: torch.Tensor, bx: torch.Tensor, by: torch.Tensor, fx: torch.Tensor,
               fy: torch.Tensor, zc: torch.Tensor, todo: torch.Tensor, W: list[list[float]], hs: int, ws: int,
               inv_total: float) -> torch.Tensor:
    """Σ t(x, y) [zc <= texel] / Σ w for every receiver marked ``todo`` (the others get 0).

    All receiver arrays are flat (R,): ``batch_offset`` the first texel of the receiver's map in
    the flattened maps, ``bx``, ``by`` the footprint's base texel, ``fx``, ``fy`` the bilinear
    fractions (float32), ``zc`` the compare depth (float32).
    """
    _, pcf_filter = _kernels()
    size = len(W) + 1
    padded = torch.zeros(size + 1, size + 1, dtype=torch.float64)
    padded[1:size, 1:size] = torch.tensor(W, dtype=torch.float64)
    wt = padded.to(torch.float32).to(texels.device).contiguous()
    n = fx.numel()
    out = torch.zeros(n, dtype=torch.float32, device=texels.device)
    block = 256
    pcf_filter[(_cdiv(n, block),)](texels, batch_offset, bx, by, fx, fy, zc, todo, wt, out, n, hs, ws, inv_total,
                                        SIZE=size, BLOCK=block, num_warps=4)
    return out


def _cdiv(a: int, b: int) -> int:
    return -(-a // b)
