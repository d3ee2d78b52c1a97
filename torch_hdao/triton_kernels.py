"""Triton kernels for CUDA, HDAO and PCF each whole: their plans, arguments and launches (the
kernels' source is ``triton_jit.py``, imported on first use; CPU-only installs never import
Triton). Notes, floors and measurements: ``TRITON_NOTES.md`` beside this file.

Each operator runs whole in its kernels: depth in, AO out (``hdao_sources``, then ``hdao_rows``);
uvz in, visibility out (``pcf_bounds`` for skipping, ``pcf_fused``). The valley test is exact
(per-pixel thresholds proved with the float32 test itself), every other float32 operation of the
torch engines is performed in the same order, with fp contraction off, IEEE division and
NaN-propagating min/max, and the valley sums are exact integers in float32: the HDAO output is
bit-identical to the shift engine's. Under ``TRITON_INTERPRET=1`` the kernels run on CPU tensors
(how CI checks them); ``tests/test_triton_compile.py`` compiles them for sm_90 without a GPU.
"""

from __future__ import annotations

import functools
import math
import os
import struct
from collections.abc import Callable

import torch

from .hdao_engines import REJECTION_REACH
from .pattern import REJECTION_OFFSETS, RING_GATHER_COUNTS, valley_pairs

__all__ = ["available", "interpreting", "usable", "hdao_triton", "hdao_launcher", "pcf_triton", "pcf_launcher"]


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
    from . import triton_jit as J  # imports Triton

    return J.hdao_sources, J.hdao_ao, J.pcf_bounds, J.pcf_fused, J.hdao_rows


# Copies of the padded camera Z, shifted by 0..VECTOR-1 texels, so that every pair's loads are
# aligned VECTOR-wide vector loads (see TRITON_NOTES.md); the scratch is VECTOR x sources x the
# padded image. VECTOR is the tile kernel's; the row kernel's loads are scalar, so one copy serves
# it (HDAO_ROWS_VECTOR): camera Z in 5.2 us instead of 10.2 on the H100, the AO pass unchanged.
VECTOR = 2
HDAO_ROWS_VECTOR = 1
HDAO_WARPS = 8
HDAO_FENCE = 8
_CONVENTION_CODES = {"d3d": 0, "reversed": 1, "opengl": 2, "linear": 3}


def f32(value: float) -> float:
    """``value`` rounded to float32 (nearest, as ``torch.tensor(value, dtype=torch.float32)``)."""
    try:
        return struct.unpack("f", struct.pack("f", value))[0]
    except OverflowError:  # beyond float32's range: torch rounds it to an infinity
        return math.copysign(math.inf, value)


@functools.lru_cache(maxsize=256)
def f32s(*values: float) -> tuple[float, ...]:
    """:func:`f32` of each value, remembered (the per-call options of a kernel launch)."""
    return tuple(f32(float(v)) for v in values)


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
    # hdao_rows' QUADS: each gather location's (main, twin) quad offsets from a pixel's row start,
    # each pair once in either order (the test takes the larger of the two; at small kernel
    # scales several locations read the same quads). The locations come ring by ring: the first
    # quads_first are ring 1's (or, where its two coincide, ring 1's and the next).
    quads = tuple(dict.fromkeys(tuple(sorted((dy * wp + r + dx for dx, dy in (mq, tq))))
                                for mq, tq in zip(pairs.main_quads, pairs.twin_quads)))
    quads_first = min(RING_GATHER_COUNTS[0], len(quads))
    return dict(total_units=pairs.total_units, r=r, tiles=tiles_y * tiles_x, tiles_x=tiles_x, hp=hp, wp=wp,
                plane=hp * wp, table=table, groups=_row_groups(pairs, texel), centre=texel(0, 0), quads=quads,
                quads_first=quads_first,
                apron_blocks=_cdiv(tile + 2 * r, tile),
                reject_pairs=tuple((px, py, -(px + 1), -(py + 1)) for px, py in REJECTION_OFFSETS))


def _row_groups(pairs, texel) -> tuple:
    """The pairs as ``hdao_rows`` walks them: per gather and main-quad column, the main column's
    top texel, the twin column's top texel and the weights of its two pairs. A quad's column
    pairs main row 0 with twin row 1 and main row 1 with twin row 0 (``TWIN_COMPONENT``);
    checked here against the pair list, so the kernel sums exactly the pairs of ``valley_pairs``."""
    groups, covered = [], []
    for g, (mq, tq) in enumerate(zip(pairs.main_quads, pairs.twin_quads)):
        idx = [i for i in range(len(pairs)) if pairs.gather_index[i] == g]
        for col in (0, 1):
            mx, tx = mq[0] + col, tq[0] + 1 - col
            top = [i for i in idx if pairs.main[i] == (mx, mq[1]) and pairs.twin[i] == (tx, tq[1] + 1)]
            bottom = [i for i in idx if pairs.main[i] == (mx, mq[1] + 1) and pairs.twin[i] == (tx, tq[1])]
            if len(top) != 1 or len(bottom) != 1:
                raise AssertionError(f"gather {g}: the quad's pairs are not column pairs")
            covered += top + bottom
            groups.append((*texel(mx, mq[1]), *texel(tx, tq[1]),
                           float(pairs.weight_units[top[0]]), float(pairs.weight_units[bottom[0]])))
    if sorted(covered) != list(range(len(pairs))):
        raise AssertionError("the row groups do not cover every valley pair once")
    return tuple(groups)


def hdao_triton(depth: torch.Tensor, normals: torch.Tensor | None, planes: tuple[float, float, float] | torch.Tensor,
                rings: int, kernel_scale: tuple[float, float], *, convention: str, use_normals: bool,
                normal_rejection: bool, accept: float, reject: float, accept_angle: float, normal_scale: float,
                intensity: float, skip: bool, tile: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The whole of ``hdao`` in two kernels: depth in, AO out, bit-identical to the shift engine.

    ``hdao_sources`` writes camera Z (and the normal-offset Z) of the edge-padded map in
    :data:`HDAO_ROWS_VECTOR` (or :data:`VECTOR`) shifted copies; ``hdao_rows`` (or the v2
    ``hdao_ao``, :data:`HDAO_LAYOUT`) runs per tile: early-rejection factor, the exact tile
    test, the valley sums (texel offsets as compile-time constants) and the normalisation. The
    float32 operations are the torch engines' in the same order, with fp contraction off and IEEE
    division, so every rounding is the same.
    Everything that depends only on the shapes and options is prepared once (:func:`hdao_launcher`);
    a call allocates its outputs and launches.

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
    return hdao_launcher(depth, normals, planes, rings, kernel_scale, convention=convention, use_normals=use_normals,
                         normal_rejection=normal_rejection, accept=accept, reject=reject, accept_angle=accept_angle,
                         normal_scale=normal_scale, intensity=intensity, skip=skip, tile=tile)(depth, normals)


def hdao_launcher(depth: torch.Tensor, normals: torch.Tensor | None, planes: tuple[float, float, float] | torch.Tensor,
                  rings: int, kernel_scale: tuple[float, float], **options) -> Callable:
    """:func:`hdao_triton` for every call with tensors like ``depth`` and ``normals`` (shapes,
    strides, dtypes, device) and these options: a function ``(depth, normals) -> (ao, flags)``
    that allocates and launches, with the recipe, the launch keys and the compiled kernels'
    launchers found once (``hdao``'s call cache keeps it). It prepares itself again where the
    module's kernel settings (:func:`build_settings`) changed since."""
    per_batch = isinstance(planes, torch.Tensor)
    nrm = normals if normals is not None else depth
    build = build_settings()
    recipe = _hdao_recipe(
        tuple(depth.shape), depth.stride(), depth.dtype, tuple(nrm.shape), nrm.stride(), nrm.dtype, per_batch,
        None if per_batch else tuple(planes), rings, kernel_scale, options["convention"], options["use_normals"],
        options["normal_rejection"], options["accept"], options["reject"], options["accept_angle"],
        options["normal_scale"], options["intensity"], options["skip"], options["tile"], build, interpreting(),
        options.get("qscale", 0.0))
    b = depth.shape[0]
    shape, dtype, device = depth.shape, depth.dtype, depth.device
    tiles, scratch_size = recipe["tiles"], recipe["scratch"]

    like = _output_template(shape, dtype, device)

    def outputs() -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.empty_like(like, memory_format=torch.contiguous_format),
                torch.empty(b * tiles, dtype=torch.int8, device=device))

    rebuilt: dict = {}  # launchers prepared under other settings, by settings

    def launch(depth: torch.Tensor, normals: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        settings = build_settings()
        if settings != build:
            return _launcher_under(rebuilt, settings, lambda: hdao_launcher(depth, normals, planes, rings, kernel_scale,
                                                                            **options))(depth, normals)
        if device.index is not None and torch.cuda.current_device() != device.index:
            # Triton launches on the current device: make it the tensors' one, as torch's own ops do.
            with torch.cuda.device(device):
                return launch(depth, normals)
        nrm = normals if normals is not None else depth
        out = flags = None
        for b0, nb, sources_launch, ao_launch in recipe["chunks"]:
            d, n = (depth, nrm) if nb == b else (depth[b0:b0 + nb], nrm[b0:b0 + nb])
            consts = planes[b0:b0 + nb] if per_batch else depth
            scratch = torch.empty(scratch_size * nb, dtype=torch.float32, device=device)
            _launch_prepared(sources_launch, (d, n, consts, scratch))
            if out is None:
                # Allocated after the first launch, so that the host's allocations overlap the
                # GPU's first kernel rather than delay it.
                out, flags = outputs()
            o = out if nb == b else out[b0:b0 + nb]
            f = flags if b0 == 0 else flags[b0 * tiles:]
            _launch_prepared(ao_launch, (scratch, n, o, f))
        if out is None:  # an empty batch: no chunks
            out, flags = outputs()
        return out, flags

    return launch


# The tile kernel: "rows" (hdao_rows: 4-pixel columns per thread, per-pixel thresholds) or "tile"
# (hdao_ao, v2: one pair at a time on the whole tile). TRITON_NOTES.md has both versions' times.
HDAO_LAYOUT = "rows"
# hdao_rows' valley test as five PTX instructions (inline asm) rather than Triton's nine.
HDAO_ASM = True
# 8 warps (one pixel column per thread) beat 4 (two, as 8-byte loads) and 16 on the H100: 61.1, 72.1
# and 134.6 us at 1080p ring 4 (TRITON_NOTES.md).
HDAO_ROWS_WARPS = 8
# A register cap for hdao_rows (None: ptxas decides). With the order keys, the H100's Triton 3.6
# gives the kernel 127 registers (2 programs of 8 warps an SM); at 80, three fit: 52.6 us depth
# only (53.6 uncapped), 166.2 with normals (172.4 with floats at 80; session 5 uncapped: keys 214.2,
# floats 182.4). 72 and 64 were slower (54.1, 58.6). 128 at 4 warps was no faster (73.6 us).
HDAO_MAXNREG: int | None = 80
# hdao_rows' valley test on order keys (the scratch holds camera Z's keys): 2 ALU-pipe
# instructions a pair instead of 4, the ALU pipe being the kernel's limit (81% on the H100,
# TRITON_NOTES.md). Exact either way (the interpreter tests check both). On the H100 (session 5)
# it took the depth-only AO pass from 60.0 to 52.8 us but the normals pass from 182.4 to 214.2 us,
# at 127 registers; capped at 80 (HDAO_MAXNREG), keys are faster with normals too (session 6).
# True always, "depth-only" without normals only, False never.
HDAO_KEYS: bool | str = True
# hdao_rows' tile test on the least and greatest value of every 8 x 8 block, written by
# hdao_sources (True), or on the tile's exact apron (False). The apron test's loads and reductions
# cost the row kernel ~22 us on the H100 at any active fraction (session 5), for 60 x 60 texels a
# tile at 1080p ring 4; the block bounds are 2 x 8 x 8 values. They bound a superset of the
# apron, so a tile that either test lets go holds no valley and the output is the same; a few
# more tiles may run (on the tests' and the benchmark's scenes, none did).
HDAO_BOUNDS = True
# The early-rejection factors (normal_rejection) computed once by hdao_sources, which writes them
# into the scratch for hdao_rows to load (True), or by hdao_rows itself, twice with skipping: for the
# tile test and for the epilogue (False; kept alive across the pair loop they slowed its compile).
# The same operations in the same order either way.
HDAO_FACTORS = True
# The key test's twin subtraction and max as one VIADDMNMX.U32 (sm_90): four instructions a pair
# and pixel instead of five, the same integer arithmetic (session 8; SASS checked here, untimed).
HDAO_ADDMAX = True
# hdao_sources' rows a step: 1, each of a program's 8 rows on its own, the blocks' bounds gathered
# over the rows texel by texel; or 8, the program's 8 x 128 texels at once, the bounds reduced
# over them (v10). On the H100's Triton 3.6 (compiled here, scripts/compile_report.py --sources)
# the one-pass form took 40 registers and 800 SASS instructions depth only (84 shuffles, 32
# shared stores, 11 barriers) and 188 registers and 2368 instructions with normals; it ran 18.1
# and 116.0 us on the H100 (session 15), against 5.0 us without the bounds.
HDAO_SOURCES_ROWS = 1
# With skipping, hdao_sources also writes each 2 x 2 quad's least key, and hdao_rows runs a
# source's pairs on a tile only where some pixel's gather locations have a main and a twin quad
# whose least keys are both at most its threshold's (exact: every other pixel's sum is 0). A
# tile the block bounds keep pays two loads and two operations a location and pixel, ring 1's
# first and the others only where those pass nowhere: ~90 SASS instructions a thread where a
# tile has valleys, ~380 where it has none, against the pair loop's ~1650. It spares the pair
# loop where slopes and convex shapes pass the block bounds: on the benchmark's built-in 1080p
# scene 0.14 of the tiles run it, against the bounds' 0.79-0.82 (session 23,
# scripts/quad_minima_tiles.py; untimed on a GPU).
HDAO_QUAD_MINIMA = True
# With the rejection factors in hdao_sources (HDAO_FACTORS) and normals whose columns are
# contiguous, the programs whose pixels' rejection texels all lie inside the image (all but the
# image's border programs) read them at constant offsets, without clamps (_rejection_inside): the
# normals' channel and row strides become compile-time constants, so the 24 loads a pixel need no
# address arithmetic (immediate offsets). Triton 3.6.0's SASS for sm_90 with normals: the row loop
# 369 -> 297 instructions in those programs (382 in the border ones). On the H100 (session 37,
# `scripts/setting_ab.py --settings HDAO_FACTORS_INSIDE`, three rounds alternated, outputs equal to
# the shift engine's): pipelined with normals 113.1-113.4 -> 105.9-106.1 us, graphs 118.7-121.8 ->
# 113.4-114.3; depth only unchanged (TRITON_NOTES.md v21).
HDAO_FACTORS_INSIDE = True


# Programmatic dependent launch (Hopper and later) for the row layout's two kernels and PCF's:
# each is launched with launch_pdl and starts with griddepcontrol.wait, before any read or write
# (triton_jit._dependent_launch), so that its launch overlaps the previous kernel's end instead of
# following it. On the H100 (session 36, `scripts/pdl_ab.py`, now `setting_ab.py`, two rounds
# alternated, outputs equal): pipelined calls with normals 116.8-116.9 -> 113.3-113.7 us, PCF 8x8
# 76.1 -> 72.4-72.6, batch 8 366.7-367.2 -> 363.5, depth only b1 50.2-52.0 -> 51.4-52.1; CUDA
# graphs and synchronised calls unchanged (TRITON_NOTES.md v20). The profiler's kernel times then
# include each kernel's wait for the one before it.
HDAO_PDL = True
PCF_PDL = True


@functools.lru_cache(maxsize=1)
def _pdl_capable() -> bool:
    """Whether launches may use programmatic dependent launch: every visible CUDA device of compute
    capability 9.0 or later (griddepcontrol; the recipes are not kept per device), and a Triton with
    both griddepcontrol and the launch_pdl option."""
    try:
        count = torch.cuda.device_count()
        if not count or any(torch.cuda.get_device_capability(i)[0] < 9 for i in range(count)):
            return False
        from triton.backends.nvidia.compiler import CUDAOptions

        from . import triton_jit

        return triton_jit.HAS_GDC and "launch_pdl" in getattr(CUDAOptions, "__dataclass_fields__", {})
    except (RuntimeError, AssertionError, ImportError):
        return False


def build_settings() -> tuple:
    """The module's kernel settings as ``_hdao_recipe`` takes them: (layout, camera-Z copies,
    tile-kernel warps, fence, inline-asm valley test, row-kernel warps, register cap, order keys,
    block bounds, rejection factors from hdao_sources, the fused add-max of the key test,
    hdao_sources' rows a step, the quad-minima test, programmatic dependent launch, unclamped
    rejection texels)."""
    rows = HDAO_LAYOUT == "rows"
    vector = HDAO_ROWS_VECTOR if rows else VECTOR
    keys = HDAO_KEYS if rows else False  # the tile kernel reads floats and tests the exact apron
    return HDAO_LAYOUT, vector, HDAO_WARPS, HDAO_FENCE, HDAO_ASM, HDAO_ROWS_WARPS, HDAO_MAXNREG, keys, \
        HDAO_BOUNDS and rows, HDAO_FACTORS and rows, HDAO_ADDMAX and rows, HDAO_SOURCES_ROWS, \
        HDAO_QUAD_MINIMA and rows and vector == 1, HDAO_PDL and rows, HDAO_FACTORS_INSIDE and rows


@functools.lru_cache(maxsize=64)
def _hdao_recipe(shape, d_stride, d_dtype, n_shape, n_stride, n_dtype, per_batch, planes, rings, kernel_scale,
                 convention, use_normals, normal_rejection, accept, reject, accept_angle, normal_scale, intensity,
                 skip, tile, build, interpret, qscale=0.0) -> dict:
    """Everything about ``hdao_triton``'s launches that the shapes and options decide: the plan,
    the scalar arguments, the compile-time constants, the batch chunks with their two launches
    prepared (:func:`_prepared`). ``build`` holds the module's kernel settings
    (:func:`build_settings`: layout, vector width, warps, fence, asm, register cap, keys, bounds,
    factors, add-max, hdao_sources' rows a step, quad minima, PDL, unclamped rejection texels);
    ``qscale`` is the reduced test's ``2**k`` (:mod:`torch_hdao.reduced`), 0.0 for the exact one."""
    layout, vector, warps, fence, asm, rows_warps, maxnreg, keys, bounds, factors, addmax, sources_rows, quads, pdl, \
        factors_inside = build
    if qscale and (layout != "rows" or vector != 1):
        raise ValueError("precision='reduced' runs on the row kernel with one camera-Z copy "
                         f"(HDAO_LAYOUT 'rows', HDAO_ROWS_VECTOR 1), not {layout!r} with {vector}")
    sources_k, tile_k, _, _, rows_k = _kernels()
    ao_k = rows_k if layout == "rows" else tile_k
    key = (shape, d_dtype, n_dtype, rings, kernel_scale, use_normals, normal_rejection, skip, tile, build, convention,
           per_batch, qscale)
    b, _, h, w = shape
    sources = 2 if use_normals else 1
    keys = keys is True or (keys == "depth-only" and sources == 1)
    plan = _hdao_plan(h, w, rings, kernel_scale, sources, tile, vector)
    hp, wp, plane, tiles = plan["hp"], plan["wp"], plan["plane"], plan["tiles"]
    norm = float((3 if use_normals else 2) * plan["total_units"])
    scalars = (0.0, 0.0, 0.0) if per_batch else planes
    fence = 0 if interpret else fence
    # The block bounds (hdao_sources' _write_bounds) follow the camera-Z copies in the scratch:
    # per source and image, the lows then the highs of the NSY x NSX blocks of 8 x 8 texels, whose
    # grid starts `shift` texels before the padded map (_bounds_layout).
    shift, nsy, nsx = _bounds_grid(plan) if bounds else (0, 1, 1)
    bounds_image = 2 * nsy * nsx if bounds else 0
    factors = factors and normal_rejection  # then a plane of factors follows the bounds
    # The normals' (channel, row) strides as constants for the unclamped rejection texels.
    factor_strides = (n_stride[1], n_stride[2]) if factors and factors_inside and n_stride[3] == 1 else None
    # Offsets are int32 inside a launch: the batch goes in chunks whose scratch, depth, normals and
    # output offsets all stay below 2**31 elements.
    # The reduced test's packed keys (one plane per source), then the quad minima (one plane per
    # source; the exact test only, written and read with skipping only: hdao_sources compiles them
    # in with skip=True alone, hdao_rows keeps one compile for both, skip=False without the planes).
    quads = quads and not qscale
    scratch = sources * (vector * plane + bounds_image) + (plane if factors else 0) + (sources * plane if qscale else 0) \
        + (sources * plane if quads and skip else 0)
    chunk = min(b, _images_per_launch(max(h * w, n_shape[1] * h * w, d_stride[0], n_stride[0], scratch)))
    source_rows = _cdiv(hp + shift, 8)  # hdao_sources' rows of programs (BY = 8 rows of the map each)
    if source_rows > _GRID_YZ:
        raise ValueError(f"depth: {h} rows take {source_rows} rows of hdao_sources programs, more than a CUDA "
                         f"grid's {_GRID_YZ}; use engine='shift'")
    o_stride = (h * w, h * w, w, 1)  # the output is contiguous
    sources_meta = dict(WP=wp, R=plan["r"], V=vector, CONVENTION=_CONVENTION_CODES[convention], SOURCES=sources,
                        PER_BATCH=per_batch, BY=8, BX=128, KEYS=keys, NSY=nsy, NSX=nsx, SHIFT=shift, FACTORS=factors,
                        REJECT_PAIRS=plan["reject_pairs"], QSCALE=qscale, RB=sources_rows, QUAD_MINIMA=quads and skip,
                        FACTOR_STRIDES=factor_strides,
                        REJECT_REACH=REJECTION_REACH, num_warps=4, enable_fp_fusion=False, **_pdl_meta(pdl, interpret))
    common = dict(WP=wp, R=plan["r"], CENTRE=plan["centre"], SOURCES=sources, REJECT=normal_rejection,
                  REJECT_PAIRS=plan["reject_pairs"], APRON_BLOCKS=plan["apron_blocks"], T=tile, FENCE=fence,
                  enable_fp_fusion=False)
    if layout == "rows":
        ao_meta = dict(common, GROUPS=plan["groups"], ASM=asm and not interpret, KEYS=keys,
                       BOUNDS=_bounds_layout(plan, tile) if bounds else None, FACTORS=factors, QSCALE=qscale,
                       ADDMAX=addmax, QUADS=plan["quads"] if quads else None, QUADS_FIRST=plan["quads_first"],
                       num_warps=rows_warps, **_pdl_meta(pdl, interpret))
        if maxnreg:
            ao_meta["maxnreg"] = maxnreg
    else:
        ao_meta = dict(common, PAIRS=plan["table"], SKIP=skip, num_warps=warps)
    chunks = []
    for b0 in range(0, b, chunk):
        nb = min(chunk, b - b0)
        copy_stride, source_stride = nb * plane, vector * nb * plane
        bounds_offset, bounds_source = sources * vector * nb * plane, nb * bounds_image
        factor_offset = bounds_offset + sources * nb * bounds_image
        packed_offset = factor_offset + (nb * plane if factors else 0)
        quads_offset = packed_offset + (sources * nb * plane if qscale else 0)
        sources_args = (h, w, hp, plane, copy_stride, source_stride, d_stride[0], d_stride[2], d_stride[3],
                        n_stride[0], n_stride[1], n_stride[2], n_stride[3], normal_scale, *scalars, bounds_offset,
                        bounds_source, int(bounds and skip), factor_offset, accept_angle, packed_offset,
                        quads_offset)
        ao_args = (h, w, plane, copy_stride, source_stride, plan["tiles_x"], tiles, n_stride[0], n_stride[1],
                   n_stride[2], n_stride[3], o_stride[0], o_stride[2], o_stride[3], accept, reject)
        if layout == "rows":  # skipping is a run-time flag there: one compile serves both
            ao_args += (*_radius_midpoints(accept, reject), accept_angle, norm, intensity, int(skip), 1, bounds_offset,
                        bounds_source, factor_offset, packed_offset, quads_offset)
        else:
            ao_args += (accept_angle, norm, intensity)
        sources_grid = (_cdiv(wp + shift, 128), source_rows, nb)
        # hdao_rows: (tile column, tile row, image); the tile layout's kernel: one dimension.
        ao_grid = (plan["tiles_x"], tiles // plan["tiles_x"], nb) if layout == "rows" else (nb * tiles,)
        # Both launches with all but their tensors fixed (_prepared).
        chunks.append((b0, nb, _prepared(sources_k, sources_grid, sources_args, sources_meta, key),
                       _prepared(ao_k, ao_grid, ao_args, ao_meta, key)))
    return dict(tiles=tiles, scratch=scratch, chunks=chunks)


def _pdl_meta(wanted: bool, interpret: bool) -> dict:
    """A kernel's constant and launch option for programmatic dependent launch: on where the
    setting (HDAO_PDL, PCF_PDL) wants it and the devices and Triton run it (not the interpreter).
    The constant is always given: a launch whose meta leaves out a constexpr with a default loses
    the direct launcher (_direct_launcher needs every trailing parameter in meta)."""
    pdl = wanted and not interpret and _pdl_capable()
    return dict(PDL=True, launch_pdl=True) if pdl else dict(PDL=False)


def _bounds_grid(plan: dict) -> tuple[int, int, int]:
    """(shift, NSY, NSX) of the 8 x 8 block bounds of a plan's padded map (see _bounds_layout)."""
    shift = (8 - plan["r"] % 8) % 8
    return shift, _cdiv(plan["hp"] + shift, 8), _cdiv(plan["wp"] + shift, 8)


def _bounds_layout(plan: dict, tile: int) -> tuple:
    """``hdao_rows``' BOUNDS: (NSY, NSX, P, E, C). The block grid (NSY x NSX blocks of 8 x 8
    texels, :func:`_bounds_grid`) starts ``(8 - r % 8) % 8`` texels before the padded map, so block boundaries fall at
    padded rows and columns ``r (mod 8)``: where every tile's centre starts (``y0 + r``, ``y0`` a
    multiple of the tile side). A tile's centre is then C x C blocks (C = tile / 8), its block
    row and column ``ty * C + E`` with E = ceil(r / 8); with E more blocks on each side they
    hold its apron ([y0, y0 + tile + 2r)). A tile loads a P x P block, P the power of two >= C + 2E."""
    if tile % 8:
        raise ValueError(f"the block bounds need a tile side that is a multiple of 8, got {tile}")
    _, nsy, nsx = _bounds_grid(plan)
    e, c = _cdiv(plan["r"], 8), tile // 8
    return nsy, nsx, _next_pow2(c + 2 * e), e, c


def _next_pow2(n: int) -> int:
    """The least power of two >= ``n`` (a Triton block's side)."""
    return 1 << max(0, n - 1).bit_length()


@functools.lru_cache(maxsize=64)
def _radius_midpoints(accept: float, reject: float) -> tuple[float, float, float, float]:
    """Where rounding makes ``fl(d)`` cross the radii: halfway between ``accept`` and the next
    float32 above it, and between ``reject`` and the next below, each as two float32 halves
    (a Triton float argument is float32) whose float64 sum is exact. ``hdao_rows`` derives its
    threshold candidates from them."""
    def step(x: float, direction: int) -> float:  # the neighbouring float32 of x >= 0
        bits = struct.unpack("<i", struct.pack("<f", x))[0]
        return struct.unpack("<f", struct.pack("<i", bits + direction))[0]

    def halves(x: float) -> tuple[float, float]:
        hi = f32(x)
        return hi, f32(x - hi)

    return (*halves((accept + step(accept, 1)) / 2), *halves((reject + step(reject, -1)) / 2))


def _chunk_limit(per_image: int) -> int:
    return max(1, (2**31 - 1) // per_image)


# Launches with Triton's per-call work done once. kernel[grid](...) binds ~40 arguments, the pair
# table among them, on every call: ~50 us of host time a launch, more than the GPU's work. The
# compiled kernel's own launcher takes the argument list as is. Per fixed part of a launch's key
# (_prepared), the direct launchers by the tensors' part of it.
_LAUNCHES: dict = {}


def _launch(kernel, grid: tuple, tensors: tuple, scalars: tuple, meta: dict, config) -> None:
    """``kernel[grid](*tensors, *scalars, **meta)``: the first call per specialisation goes through
    Triton's launcher (which compiles and returns the compiled kernel); later calls go to the
    compiled kernel's launcher directly. ``config`` is a small hashable that decides ``meta``.

    The key holds what Triton specialises on: each tensor's dtype and 16-byte alignment, and the
    other scalars (Triton specialises integers on 1 and on divisibility by 16 and widens large
    ones); float scalars are not specialised on. Where this Triton's compiled kernel does not
    take its argument list as expected, or a launch hook is set (profilers), every call goes
    through ``kernel[grid]``.
    """
    _launch_prepared(_prepared(kernel, grid, scalars, meta, config), tensors)


def _prepared(kernel, grid: tuple, scalars: tuple, meta: dict, config) -> tuple:
    """A launch with everything but its tensors fixed: (kernel, grid, scalars, meta, the direct
    launchers of its fixed key part by the tensors' dtypes and alignments). Made once by a recipe,
    it spares each call hashing the fixed part (kernel, grid, options, integer scalars)."""
    static = (kernel, grid, config, tuple([a for a in scalars if type(a) is not float]))
    if len(_LAUNCHES) > 512:
        _LAUNCHES.clear()
    return kernel, grid, scalars, meta, _LAUNCHES.setdefault(static, {})


class CallCache(dict):
    """``hdao``'s and ``pcf``'s calls on the Triton path, by a key of everything their checks and
    engine choice read (the tensors' shapes, strides, dtypes and devices, every option's value
    and type): a call whose key passed them before goes straight to its launches. ``find`` gives
    the run kept for a key (None for no key, or one that cannot be hashed: a list among the
    options), ``keep`` keeps one (at most 256 keys, then all are dropped)."""

    def find(self, key: tuple | None) -> Callable | None:
        if key is None:
            return None
        try:
            return self.get(key)
        except TypeError:
            return None

    def keep(self, key: tuple | None, run: Callable) -> None:
        try:
            hash(key)
        except TypeError:
            return
        if key is not None:
            if len(self) >= 256:
                self.clear()
            self[key] = run


def _launcher_under(rebuilt: dict, settings: tuple, prepare: Callable[[], Callable]) -> Callable:
    """The launcher ``prepare()`` makes under ``settings``, made once and kept in ``rebuilt``: a
    launcher whose module settings changed since it was made (an A/B switches them back and
    forth) then prepares once per setting it meets, not on every call."""
    other = rebuilt.get(settings)
    if other is None:
        if len(rebuilt) >= 16:
            rebuilt.clear()
        other = rebuilt[settings] = prepare()
    return other


def _output_template(shape: tuple[int, ...], dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """One element expanded to ``shape``: ``torch.empty_like(template, memory_format=
    torch.contiguous_format)`` allocates a contiguous output of that shape, dtype and device with
    no shape to parse, which on the 2-core dev CPU took 2.7 us against 6.2 for ``torch.empty(shape,
    dtype=, device=)`` (a timing script, 2026-12-18; the allocator's own work is the same)."""
    return torch.empty(1, dtype=dtype, device=device).expand(shape)


def _launch_prepared(prepared: tuple, tensors: tuple) -> None:
    """:func:`_launch` of a :func:`_prepared` launch with these tensors."""
    kernel, grid, scalars, meta, launchers = prepared
    pointers = [t.data_ptr() for t in tensors]
    # The device too: Triton compiles and loads a kernel per device, and its stream is the device's.
    key = (tensors[0].get_device(), *[(t.dtype, p & 15 == 0) for t, p in zip(tensors, pointers)])
    fast = launchers.get(key)
    if fast is not None and not _launch_hooks():
        fast(tensors, pointers, scalars)
        return
    args = tensors + scalars
    compiled = kernel[grid](*args, **meta)
    if fast is None and len(launchers) < 64:
        launchers[key] = _direct_launcher(compiled, kernel, grid, args, meta)


def _direct_launcher(compiled, kernel, grid, args, meta):
    """A function ``(tensors, pointers, scalars)`` launching ``compiled`` with new tensors: the
    compiled kernel's ``run``, which takes (grid, stream, function, metadata, hooks, every
    parameter). It gets the tensors' addresses as integers, which Triton's launcher takes as they
    are: given a tensor, it calls ``data_ptr()`` and asks the driver about the address
    (``cuPointerGetAttribute``), once per pointer and launch. The key already read the addresses,
    and the tensors are CUDA tensors that ``hdao``/``pcf`` checked."""
    slow = lambda tensors, pointers, scalars: kernel[grid](*tensors, *scalars, **meta)  # noqa: E731
    if interpreting():
        return slow
    try:
        names = list(kernel.arg_names)
        signature = compiled.src.signature
        run, function, packed = compiled.run, compiled.function, compiled.packed_metadata
    except Exception:  # another Triton's internals
        return slow
    if len(signature) == len(names):  # the launcher takes every parameter, constexprs included
        tail = tuple(meta[n] for n in names[len(args):]) if all(n in meta for n in names[len(args):]) else None
    elif len(signature) == len(args):  # only the run-time ones
        tail = ()
    else:
        tail = None
    if tail is None:
        return slow
    g = tuple(grid) + (1,) * (3 - len(grid))
    raw_stream = getattr(torch._C, "_cuda_getCurrentRawStream", None)
    if raw_stream is None:
        return slow
    device = args[0].get_device()  # the launch key's device, current at this launch (the launchers see to it)

    def launch(tensors, pointers, scalars):
        run(g[0], g[1], g[2], raw_stream(device), function, packed, None, None, None, *pointers, *scalars, *tail)

    return launch


def _launch_hooks() -> bool:
    """Whether a Triton launch hook is set (proton and other profilers): then every launch goes
    through Triton's own path, which calls it."""
    holder = _hook_holder()
    # Newer Tritons hold a (usually empty) chain of hooks; older ones None or a function.
    for h in (holder.launch_enter_hook, holder.launch_exit_hook):
        if h is not None and getattr(h, "calls", True):
            return True
    return False


@functools.lru_cache(maxsize=1)
def _hook_holder():
    """Where this Triton keeps its launch hooks: ``triton.knobs.runtime`` or ``CompiledKernel``."""
    try:
        from triton import knobs

        knobs.runtime.launch_enter_hook  # noqa: B018
        return knobs.runtime
    except (ImportError, AttributeError):
        from triton.compiler import CompiledKernel

        return CompiledKernel


@functools.lru_cache(maxsize=32)
def _device_scalar(value: float, device: torch.device) -> torch.Tensor:
    """A float64 scalar on the device, made once: a Triton scalar argument is float32, and a fresh
    host-to-device copy per call would make the host wait for the GPU."""
    return torch.tensor([value], dtype=torch.float64, device=device)


PCF_BLOCK = 128
PCF_WARPS = 4
# pcf_fused's receivers a program: PCF_BLOCK in raster order (0) or tiles of PCF_BLOCK / PCF_TILE_X
# rows of PCF_TILE_X (TRITON_NOTES.md). The kernel waits on its footprints' gathers in L1 (Nsight
# Compute: L1/TEX 80% busy, the SMs 44%, 6.5 of 32 bytes a sector used), so receivers whose
# footprints share cache lines should share a warp: on the H200 (session 30, 8x8 Gaussian at
# 1920x1080, `scripts/gpu_targets.py --pcf-layouts`, twice) tiles 16 wide took pcf_fused from
# 70.4-70.6 us (raster) to 64.6-64.7, against 67.9 at 8, 69.4 at 32 and 70.6 at 64.
PCF_TILE_X = 16
# (A footprint row as aligned vector loads of 4 or 2 texels, v9, took 2.06 and 1.67 times the
# time of one load a texel on the H100 at 8 x 8, at 139 and 117 registers against 40: taken out
# in session 40, TRITON_NOTES.md.)
# A register cap for pcf_fused (None: ptxas decides).
PCF_MAXNREG: int | None = None
# For N x N filters up to N = PCF_INSIDE (0: none): a program none of whose filtering receivers'
# footprints crosses the map's edge (nearly all) reads the footprint without clamps or masks, a
# texel at its row's address plus a constant; the others clamp every texel. The same texels and
# sums either way. At 8 x 8 the unclamped footprint is ~290 SASS instructions against ~420
# (TRITON_NOTES.md v10); both are compiled in, which at 8 x 8 takes ~3 s instead of 1.6 on the dev
# machine but at 16 x 16 36 s instead of 10 (`scripts/compile_report.py --pcf --pcf-size N
# [--pcf-inside N | --pcf-no-inside]`, empty cache; BENCHMARKS.md), hence the limit.
PCF_INSIDE = 8
# Side of the shadow-map blocks whose min and max the skip test reads.
PCF_SKIP_BLOCK = 8


def pcf_layout() -> tuple:
    """The module's pcf_fused layout as _pcf_recipe takes it (PCF_BLOCK ... PCF_INSIDE, PCF_PDL)."""
    return PCF_BLOCK, PCF_TILE_X, PCF_WARPS, PCF_MAXNREG, PCF_INSIDE, PCF_PDL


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
        Visibility (B, 1, H, W) in ``uvz``'s dtype, and the receivers filtered by each program of
        ``pcf_fused`` (an int32 tensor: its sum is the number filtered).
    """
    return pcf_launcher(shadow_map, uvz, W, depth_bias, skip, separable_factors)(shadow_map, uvz)


def pcf_launcher(shadow_map: torch.Tensor, uvz: torch.Tensor, W: list[list[float]], depth_bias: float, skip: bool,
                 separable_factors: tuple[list[float], list[float]] | None) -> Callable:
    """:func:`pcf_triton` for every call with tensors like these (shapes, strides, dtype, device)
    and this filter: a function ``(shadow_map, uvz) -> (visibility, counts)`` that allocates and
    launches (``pcf``'s call cache keeps it). It prepares itself again where the module's layout
    (:func:`pcf_layout`) changed since, as :func:`hdao_launcher`'s does for its settings."""
    wkey = W if isinstance(W, tuple) else tuple(tuple(map(float, row)) for row in W)
    fkey = None if separable_factors is None else (tuple(map(float, separable_factors[0])),
                                                   tuple(map(float, separable_factors[1])))
    key = (shadow_map.shape, shadow_map.stride(), uvz.shape, uvz.stride(), uvz.dtype, uvz.device, wkey, fkey,
           float(depth_bias), bool(skip), pcf_layout(), interpreting())
    launch = _PCF_LAUNCHERS.get(key)
    if launch is None:
        if len(_PCF_LAUNCHERS) >= 64:
            _PCF_LAUNCHERS.clear()
        launch = _PCF_LAUNCHERS[key] = _pcf_launcher(shadow_map, uvz, *key[6:11])
    return launch


# pcf_triton's launchers by everything they fix: shapes, strides, dtype, device, filter, layout.
_PCF_LAUNCHERS: dict = {}


def _pcf_launcher(shadow_map: torch.Tensor, uvz: torch.Tensor, W: tuple, factors: tuple | None, depth_bias: float,
                  skip: bool, layout: tuple) -> Callable:
    """``pcf_triton`` for every call with tensors like these: a function ``(shadow_map, uvz)`` that
    allocates the output, the per-program counts and the block bounds, and launches."""
    b, _, h, w = uvz.shape
    block, tile_x = layout[:2]
    # Tiles of receivers go on a grid of (tile column, tile row, image), whose rows CUDA limits to
    # _GRID_YZ: taller receivers (over half a million rows at the default layout) in raster order.
    if tile_x and _cdiv(h, block // tile_x) > _GRID_YZ:
        tile_x = 0
    hs, ws = shadow_map.shape[-2:]
    blocks_y, blocks_x = _cdiv(hs, PCF_SKIP_BLOCK), _cdiv(ws, PCF_SKIP_BLOCK)
    # pcf_bounds puts the map's rows of blocks on its grid's rows: a map taller than that allows
    # (over half a million texels) is filtered without skipping, which gives the same visibility.
    skip = skip and blocks_y <= _GRID_YZ
    recipe = _pcf_recipe(W, factors, depth_bias, skip, (block, tile_x, *layout[2:]), interpreting())
    bounds_k, fused_k = recipe["kernels"]
    dtype, device = uvz.dtype, uvz.device
    bias64 = _device_scalar(float(depth_bias), device) if depth_bias != 0.0 else None
    chunk = _batch_chunk(shadow_map, uvz, scratch_per_image=h * w)  # int32 offsets in a launch (the output's too)
    chunks, programs_total = [], 0  # (b0, nb, first program, bounds launch, fused launch)
    for b0 in range(0, b if h * w else 0, chunk):
        nb = min(chunk, b - b0)
        n = nb * h * w
        if tile_x == 0:
            fused_grid = (_cdiv(n, block),)
        else:
            fused_grid = (_cdiv(w, tile_x), _cdiv(h, block // tile_x), nb)
        programs = math.prod(fused_grid)
        hi_offset = nb * blocks_y * blocks_x
        bounds_grid = (_cdiv(blocks_x, PCF_BOUNDS_ROW), blocks_y, nb)
        bounds_args = (hs, ws, shadow_map.stride(0), shadow_map.stride(2), shadow_map.stride(3), blocks_y, blocks_x,
                       hi_offset)
        fused_args = (n, h, w, hs, ws, shadow_map.stride(0), shadow_map.stride(2), shadow_map.stride(3),
                      uvz.stride(0), uvz.stride(1), uvz.stride(2), uvz.stride(3), h * w, w, 1, blocks_y, blocks_x,
                      hi_offset, recipe["bias32"])
        chunks.append((b0, nb, programs_total, 2 * hi_offset,
                       _prepared(bounds_k, bounds_grid, bounds_args, recipe["bounds_meta"], recipe["key"]),
                       _prepared(fused_k, fused_grid, fused_args, recipe["fused_meta"], recipe["key"])))
        programs_total += programs

    like = _output_template((b, 1, h, w), dtype, device)

    def outputs() -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.empty_like(like, memory_format=torch.contiguous_format),
                torch.empty(max(programs_total, 1), dtype=torch.int32, device=device))

    rebuilt: dict = {}  # launchers prepared under other layouts, by layout

    def launch(shadow_map: torch.Tensor, uvz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        now = pcf_layout()
        if now != layout:
            return _launcher_under(rebuilt, now, lambda: pcf_launcher(shadow_map, uvz, W, depth_bias, skip,
                                                                      factors))(shadow_map, uvz)
        if device.index is not None and torch.cuda.current_device() != device.index:
            with torch.cuda.device(device):  # Triton launches on the current device (hdao_launcher)
                return launch(shadow_map, uvz)
        out = counts = None
        for b0, nb, first, bounds_size, bounds_launch, fused_launch in chunks:
            whole = nb == b
            sm, rv = (shadow_map, uvz) if whole else (shadow_map[b0:b0 + nb], uvz[b0:b0 + nb])
            if skip:
                bounds = torch.empty(bounds_size, dtype=torch.float32, device=device)
                _launch_prepared(bounds_launch, (sm, bounds))
            if out is None:  # after the bounds launch, which the allocations then overlap (hdao_launcher)
                out, counts = outputs()
            o = out if whole else out[b0:b0 + nb]
            c = counts if first == 0 else counts[first:]
            if not skip:
                bounds = c  # not read
            _launch_prepared(fused_launch, (sm, rv, o, c, bounds, c if bias64 is None else bias64))
        if out is None:  # nothing to filter: no chunks, and no program counted
            out, counts = outputs()
            counts.zero_()
        return out, counts

    return launch


# The most programs a CUDA grid takes along its second and third dimensions.
_GRID_YZ = 65535
# Blocks of PCF_SKIP_BLOCK x PCF_SKIP_BLOCK texels a pcf_bounds program reads, in one row.
PCF_BOUNDS_ROW = 32


@functools.lru_cache(maxsize=64)
def _pcf_recipe(W: tuple, factors: tuple | None, depth_bias: float, skip: bool, layout: tuple, interpret: bool) -> dict:
    """The compile-time constants of one filter: padded taps, factors, normalisation; ``layout``
    is (receivers a program, tile width or 0, warps, register cap or None, the largest N with
    unclamped footprints inside the map or 0, programmatic dependent launch)."""
    block, tile_x, warps, maxnreg, inside, pdl = layout
    has_bias = depth_bias != 0.0
    _, _, bounds_k, fused_k, _ = _kernels()
    size = len(W) + 1
    taps = [[0.0] * (size + 1) for _ in range(size + 1)]
    for j in range(size - 1):
        for i in range(size - 1):
            taps[j + 1][i + 1] = float(W[j][i])
    wx, wy = factors if factors is not None else ([0.0] * (size - 1), [0.0] * (size - 1))
    # Both kernels' fused multiply-adds stated, not left to Triton's default (which 3.9 warns
    # about and 3.10 turns off): PCF's sums need only stay within 1e-6 of the reference, and
    # every timing so far had them.
    fused_meta = dict(SIZE=size, TAPS=tuple(tuple(r) for r in taps), GX=(0.0, *map(float, wx), 0.0),
                      GY=(0.0, *map(float, wy), 0.0), SEPARABLE=factors is not None,
                      INV_TOTAL=1.0 / math.fsum(math.fsum(row) for row in W), HAS_BIAS=has_bias, SKIP=skip,
                      SKIP_BLOCK=PCF_SKIP_BLOCK, SKIP_SPAN=_cdiv(size - 1, PCF_SKIP_BLOCK) + 1, BLOCK=block,
                      TX=tile_x, ASM=not interpret, INSIDE=size <= inside, num_warps=warps, enable_fp_fusion=True,
                      **_pdl_meta(pdl, interpret))
    if maxnreg:
        fused_meta["maxnreg"] = maxnreg
    bounds_meta = dict(BLOCK=PCF_SKIP_BLOCK, PER_PROGRAM=PCF_BOUNDS_ROW, num_warps=4, enable_fp_fusion=True,
                       **_pdl_meta(pdl, interpret))
    return dict(kernels=(bounds_k, fused_k), fused_meta=fused_meta, bounds_meta=bounds_meta, bias32=f32(depth_bias),
                key=(W, factors, has_bias, skip, layout))


def _batch_chunk(*tensors: torch.Tensor, scratch_per_image: int = 0) -> int:
    """Batch elements per launch such that every element offset in ``tensors`` (and in a scratch
    buffer of ``scratch_per_image`` elements an image) fits in int32."""
    return _images_per_launch(max([t[0].numel() if t.shape[0] else 1 for t in tensors] + [t.stride(0) for t in tensors]
                                  + [scratch_per_image]))


def _images_per_launch(per_image: int) -> int:
    """Images a launch may take when one spans ``per_image`` elements (of any of its buffers): as
    many as keep its offsets in int32, and no more than a grid's third dimension holds (every
    kernel's grid puts the images there)."""
    per_image = max(per_image, 1)
    if per_image > 2**31 - 1:
        raise ValueError(f"one image of {per_image} elements is too large for the Triton kernels' int32 offsets; "
                         "use engine='shift' / method='gather'")
    return min(_chunk_limit(per_image), _GRID_YZ)


def _cdiv(a: int, b: int) -> int:
    return -(-a // b)
