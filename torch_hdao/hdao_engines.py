"""HDAO engines: the valley sums of ``HDAO.md`` computed by unfold (Gather) or by shifted slices.

Every engine returns the occlusion sum of each pixel in integer ``WEIGHT_UNITS`` (see
``pattern.py``): sums of integers below 2**24 are exact in float32, so engines, reduction orders and
tile layouts agree bit for bit. The comparisons themselves are the spec's, in the working precision:
``acc < c - a < rej`` with ``c - a`` formed as one subtraction (or, in the CPU's float32 pair loop,
the range of texels ``a`` that this passes, :func:`valley_texel_range`: the same predicate).

Sources are camera Z (and, for the normal test, ``z + n.z * normal_scale``) padded by ``reach`` with
edge replication, which is the spec's clamp-to-edge addressing.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Sequence

import torch
import torch.nn.functional as F

from .pattern import COMPONENT_OFFSETS, REJECTION_OFFSETS, TWIN_COMPONENT, ValleyPairs, distinct_pairs

__all__ = [
    "pad_edge",
    "rejection_factor",
    "rejection_factor_padded",
    "valley_units_shift",
    "valley_units_unfold",
    "valley_units_index",
    "valley_units_at",
    "valley_texel_range",
    "tracing",
    "exporting",
    "REJECTION_REACH",
]

# The early-rejection loads reach 9 texels (mirror of (8, -1) is (-9, 0)).
REJECTION_REACH = max(max(abs(c) for c in (px, py, px + 1, py + 1)) for px, py in REJECTION_OFFSETS)


def exporting() -> bool:
    """True under ``torch.export`` (and the ONNX export built on it), False under plain ``torch.compile``.

    Reads the flag export sets: in torch 2.11 Dynamo answers ``torch.compiler.is_exporting()``
    with True under every ``torch.compile`` (fixed in later releases, which read the same flag).
    """
    flag = getattr(torch.compiler, "_is_exporting_flag", None)
    return torch.compiler.is_exporting() if flag is None else bool(flag)


def tracing() -> bool:
    """True under torch.compile and torch.export: no data-dependent shapes, no host syncs."""
    return torch.compiler.is_compiling() or exporting()


# Whether the CPU takes its own tuning: the valley test formed in float operations, passes in
# strips, the quad loop, skipping's pair test, chunk sizes (PCF's too). Every other device takes
# the branches tuned for the GPU, which give the same bits. The tests turn it off to run those
# branches on the CPU (CI has no GPU).
_CPU_TUNING = True


def cpu_tuned(device: torch.device) -> bool:
    """Whether the operators take the CPU's tuning on ``device`` (the CPU, unless the tests
    turned it off), else the GPU's."""
    return _CPU_TUNING and device.type == "cpu"


# Thresholds are Python floats or 0-d tensors of the sources' dtype.
Scalar = float | torch.Tensor
ValleyEngine = Callable[[Sequence[torch.Tensor], ValleyPairs, int, Scalar, Scalar], torch.Tensor]


def pad_edge(x: torch.Tensor, left: int, right: int, top: int, bottom: int) -> torch.Tensor:
    """Edge-replicating pad of the last two dims of a (N, H, W) or (N, C, H, W) tensor."""
    if x.ndim == 3:
        return F.pad(x[:, None], (left, right, top, bottom), mode="replicate")[:, 0]
    return F.pad(x, (left, right, top, bottom), mode="replicate")


def rejection_factor(normals: torch.Tensor, accept_angle: float | torch.Tensor) -> torch.Tensor:
    """The early-rejection factor ``f = 0.5 + 0.25 * s`` of ``HDAO.md`` for every pixel.

    ``s`` adds ``1 - |dot| / 4`` for each of the four load pairs ``(p, -(p + 1))`` whose normals
    disagree (``dot <= accept_angle``). Pixels with ``f == 0.5`` (all pairs agree: a flat area) are
    rejected. A pair with a NaN normal has no vote (it adds 0, as agreeing normals do), so a NaN
    normal changes no other pixel's factor beyond removing that pair.

    Args:
        normals: camera-space normals in the working dtype, (B, 3, H, W).
        accept_angle: the dot product above which two normals count as equal.

    Returns:
        ``f``, shape (B, H, W).
    """
    r = REJECTION_REACH
    padded = pad_edge(normals, r, r, r, r)
    n, _, h, w = normals.shape
    if not cpu_tuned(normals.device) or tracing() or n * h * w <= _FACTOR_STRIP_PIXELS:
        return rejection_factor_padded(padded, accept_angle)
    # On the CPU, strip by strip: the temporaries stay in cache (as the shift engine's strips);
    # each pixel's arithmetic is the same.
    factor = normals.new_empty(n, h, w)
    for images, rows in _cpu_strips(n, h, w, _FACTOR_STRIP_PIXELS):
        factor[images, rows] = rejection_factor_padded(padded[images, :, rows.start : rows.stop + 2 * r], accept_angle)
    return factor


# What a strip of rejection_factor's CPU passes holds. On the 2-core CPU at 1920x1080 (2026-12-17)
# strips of 2**17 pixels with in-place temporaries took 0.5-0.7 of the time of whole-image passes.
_FACTOR_STRIP_PIXELS = 1 << 17


def rejection_factor_padded(padded: torch.Tensor, accept_angle: float | torch.Tensor) -> torch.Tensor:
    """:func:`rejection_factor` of normals (N, 3, h + 2 r, w + 2 r) already padded by
    ``r = REJECTION_REACH``; returns (N, h, w).

    ``dot <= accept_angle`` is False for NaN, so a pair with a NaN normal adds 0. Outside traced
    graphs the temporaries are made once and written in place (the same operations)."""
    r = REJECTION_REACH
    h, w = padded.shape[2] - 2 * r, padded.shape[3] - 2 * r
    s = padded.new_zeros(padded.shape[0], h, w)
    in_place = not tracing()
    dot, term = (torch.empty_like(s), torch.empty_like(s)) if in_place else (None, None)
    for px, py in REJECTION_OFFSETS:
        mx, my = -(px + 1), -(py + 1)
        n1 = padded[:, :, r + py : r + py + h, r + px : r + px + w]
        n2 = padded[:, :, r + my : r + my + h, r + mx : r + mx + w]
        if in_place:
            torch.mul(n1[:, 0], n2[:, 0], out=dot)
            dot.add_(torch.mul(n1[:, 1], n2[:, 1], out=term))
            dot.add_(torch.mul(n1[:, 2], n2[:, 2], out=term))
            # 1 - |dot| / 4 as |dot| * -0.25 + 1: the same rounding (the product's sign is exact).
            weight = torch.abs(dot, out=term).mul_(-0.25).add_(1.0)
            s.add_(torch.where(dot <= accept_angle, weight, 0.0))
        else:
            dot = n1[:, 0] * n2[:, 0] + n1[:, 1] * n2[:, 1] + n1[:, 2] * n2[:, 2]
            s = s + torch.where(dot <= accept_angle, 1.0 - dot.abs() * 0.25, 0.0)
    return 0.5 + s * 0.25


def _window(src: torch.Tensor, reach: int, dx: int, dy: int, h: int, w: int) -> torch.Tensor:
    return src[:, reach + dy : reach + dy + h, reach + dx : reach + dx + w]


def _window_last(src: torch.Tensor, reach: int, dx: int, dy: int, h: int, w: int) -> torch.Tensor:
    return src[reach + dy : reach + dy + h, reach + dx : reach + dx + w]


def shifted_views(base: torch.Tensor, extent: int) -> torch.Tensor:
    """``base`` (a view) shifted by each of the first ``extent`` element offsets in its storage,
    as one view: ``views[o]`` is ``base`` moved ``o`` elements on, which for a window of a
    source is the window ``o // row_stride`` rows and ``o % row_stride`` columns (in column
    strides) further on. Every shift used must lie within the source, and the last must be one.
    Indexing it costs a third of slicing the window out (0.8 against 2.7 us on the 2-core CPU),
    which for a few 10**4 elements is what an operation on the window costs. Not for traced
    graphs (exports keep plain slices)."""
    return base.as_strided((extent, *base.shape), (1, *base.stride()), base.storage_offset())


def _shift_sums(sources: Sequence[torch.Tensor], pairs: ValleyPairs, reach: int, accept: Scalar, reject: Scalar,
                units: torch.Tensor, window: Callable[..., torch.Tensor], yx_dims: tuple[int, int], h: int,
                w: int) -> torch.Tensor:
    """The shift engine's loop, for either layout (``window`` picks the shifted view, ``yx_dims``
    are the sources' row and column dimensions)."""
    # On the CPU, comparisons that make bool tensors and bool-to-float adds run several times
    # slower than float arithmetic (18-23 us against 3-4 us at 144x192, torch 2.13), so there the
    # test is formed in floats: the same predicate, bit for bit (see _valley_indicator).
    in_floats = cpu_tuned(units.device) and not tracing()
    # Below a kernel scale of 1 several pairs read the same two texels (43 distinct of 80 at
    # 640x480's default scale): where at most _DISTINCT_SHARE are distinct, each goes through the
    # loop once, with its weights added, a pair at a time (the quad loops below need the
    # pattern's gather locations whole).
    distinct = _reads_distinct(pairs)
    # A small window's operations cost mostly their fixed overhead (below torch's parallel grain
    # they also run on one core): up to _QUADS_UP_TO the four pairs of a gather location (or
    # the eight of two) go through every operation together.
    # Smaller windows still, whose operations cost little more than their fixed overhead, go many
    # pairs an operation, their texels copied into stacks (_stack_sums).
    stacked = in_floats and units.numel() <= _STACK_UP_TO and units.is_contiguous()
    by_quads = in_floats and units.numel() <= _QUADS_UP_TO and not distinct and not stacked
    if distinct:
        texel_pairs, weights = distinct_pairs(pairs)
        loop = [(main, twin, weight) for (main, twin), weight in zip(texel_pairs, weights)]
    else:
        loop = list(zip(pairs.main, pairs.twin, pairs.weight_units))
    # The loop's temporaries are made once and written in place (out=): on the CPU a fresh
    # tensor of a strip (1 MB) is fresh pages, which cost about what the operation itself does.
    # Traced graphs keep plain operations.
    if stacked:  # a group of pairs' stacks, as many pairs as _STACK_VALUES holds
        group = max(1, min(len(loop), _STACK_VALUES // max(1, units.numel())))
        buffers = [units.new_empty((group, *units.shape)) for _ in range(3)]
    else:
        buffers = None if tracing() or by_quads else [torch.empty_like(units) for _ in range(3)]
    # In float32 the pair loop tests each pair's texels against the range the centre accepts
    # (valley_texel_range, where it is found): seven operations a pair where the differences
    # take nine, for 15 a window to find the range. Small windows, whose operations cost mostly
    # their fixed overhead, keep the differences (the stacks and quad loops pay few a pair).
    ranged = in_floats and not stacked and not by_quads and units.dtype == torch.float32
    range_buffers = [torch.empty_like(units) for _ in range(2)] if ranged else []
    for src in sources:
        centre = window(src, reach, 0, 0, h, w)
        if by_quads:
            _quad_sums(src, centre, pairs, reach, accept, reject, units, window, yx_dims, h, w)
            continue
        if stacked:
            _stack_sums(src, centre, _stack_index(tuple(loop), src.stride(yx_dims[0]), src.stride(yx_dims[1]),
                                                  reach, units.dtype, units.device),
                        reach, accept, reject, units, window, h, w, buffers)
            continue
        if tracing():
            def at(dx: int, dy: int, src: torch.Tensor = src) -> torch.Tensor:
                return window(src, reach, dx, dy, h, w)
        else:
            # The windows as shifts of the top-left one (shifted_views): a third of the cost.
            row_stride, col_stride = src.stride(yx_dims[0]), src.stride(yx_dims[1])
            views = shifted_views(window(src, reach, -reach, -reach, h, w), 2 * reach * (row_stride + col_stride) + 1)

            def at(dx: int, dy: int, views: torch.Tensor = views) -> torch.Tensor:
                return views[(reach + dy) * row_stride + (reach + dx) * col_stride]
        texel_range = valley_texel_range(centre, accept, reject, range_buffers + buffers[:2]) if ranged else None
        if texel_range is not None:
            lowest, highest = texel_range
            farthest, nearest, margin = buffers
            for (mdx, mdy), (tdx, tdy), weight in loop:
                main, twin = at(mdx, mdy), at(tdx, tdy)
                # Both texels in the range: ``highest - max >= 0`` and ``min - lowest >= 0`` (an
                # IEEE subtraction is zero only for equal operands, and has the exact
                # difference's sign); NaN, in a texel or the range, propagates and fails.
                torch.maximum(main, twin, out=farthest)
                torch.minimum(main, twin, out=nearest)
                torch.minimum(torch.sub(highest, farthest, out=farthest), nearest.sub_(lowest), out=margin)
                units.add_(margin.ge_(_zero(margin.dtype)), alpha=weight)
            continue
        for (mdx, mdy), (tdx, tdy), weight in loop:
            main, twin = at(mdx, mdy), at(tdx, tdy)
            if buffers is None:
                to_main, to_twin = centre - main, centre - twin
                # min/max pick one of the two differences exactly (and propagate NaN), so this is
                # the spec's four comparisons in five operations instead of seven.
                nearest, farthest = torch.minimum(to_main, to_twin), torch.maximum(to_main, to_twin)
            else:
                to_main, to_twin, nearest = buffers
                torch.sub(centre, main, out=to_main)
                torch.sub(centre, twin, out=to_twin)
                torch.minimum(to_main, to_twin, out=nearest)
                farthest = torch.maximum(to_main, to_twin, out=to_main)
            if in_floats:
                units.add_(_valley_indicator(nearest, farthest, accept, reject), alpha=weight)
            else:
                units.add_((nearest > accept) & (farthest < reject), alpha=weight)
    return units


# Windows up to this many elements go _STACK_VALUES // size pairs an operation (all of them up to
# 3 Ki pixels with 80 pairs, 6 Ki with 640x480's 43), copied into stacks (_stack_sums): skipping's
# runs on few blocks or tiles.
# On the 2-core CPU (2026-12-18, session 26, the engine on copies of random blocks and tiles,
# median of 15 calls, three rounds alternated), stacks took 0.39-0.65 of the pair loop's time at
# 8-16 Ki pixels, 0.66-0.82 at 24-28 Ki, and 1.02-1.11 at 32 Ki (640x480's scale, 43 distinct
# pairs); of the quad loops' 0.53-0.78 at 8-16 Ki, 0.67-0.92 at 24-28 Ki and 1.08-1.44 at 32 Ki
# (1920x1080's, 80 pairs), where the loops' operations begin to split across the cores. The
# stacks are three temporaries of _STACK_VALUES values (1 MB each in float32) whatever the image.
_STACK_UP_TO = 28 << 10
_STACK_VALUES = 1 << 18


@functools.lru_cache(maxsize=64)
def _stack_index(loop: tuple[tuple[tuple[int, int], tuple[int, int], int], ...], row_stride: int, col_stride: int,
                 reach: int, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """:func:`_stack_sums`' reads of ``_shift_sums``' loop ((main, twin, weight units) per pair):
    the windows (as :func:`shifted_views` indices from the top-left one, ``reach`` texels up and
    left of the centre) of the pairs' main texels and of their twins, the pairs' weights, and the
    views' extent (every window within ``reach``)."""

    def index(texels: Sequence[tuple[int, int]]) -> torch.Tensor:
        return torch.tensor([(reach + dy) * row_stride + (reach + dx) * col_stride for dx, dy in texels],
                            dtype=torch.int64, device=device)

    mains, twins, weights = zip(*loop)
    extent = 2 * reach * (row_stride + col_stride) + 1
    return index(mains), index(twins), torch.tensor(weights, dtype=dtype, device=device), extent


def _stack_sums(src: torch.Tensor, centre: torch.Tensor, reads: tuple[torch.Tensor, torch.Tensor, torch.Tensor, int],
                reach: int, accept: Scalar, reject: Scalar, units: torch.Tensor, window: Callable[..., torch.Tensor],
                h: int, w: int, buffers: list[torch.Tensor]) -> None:
    """Add one source's valley sums to ``units`` (CPU, contiguous, small), many pairs an operation.

    Each group of pairs copies its main texels' windows into one stack and its twins' into
    another (two ``index_select`` over the source's :func:`shifted_views`), so that each of the
    loop's operations runs over the whole group, and the weighted sum over the group is one
    matrix-vector product. A small window's operation costs mostly its fixed overhead, so the
    copies cost less than the operations they save. Every pair's arithmetic is the one-by-one
    loop's, and the weighted sums add integers of ``WEIGHT_UNITS`` (exact in any order), so the
    sums are the same bits.
    """
    mains, twins, weights, extent = reads
    views = shifted_views(window(src, reach, -reach, -reach, h, w), extent)
    flat_units = units.view(-1)
    group = buffers[0].shape[0]
    for first in range(0, mains.numel(), group):
        count = min(group, mains.numel() - first)
        to_main, to_twin, nearest = (b[:count] for b in buffers)
        torch.index_select(views, 0, mains[first : first + count], out=to_main)
        torch.index_select(views, 0, twins[first : first + count], out=to_twin)
        torch.sub(centre, to_main, out=to_main)
        torch.sub(centre, to_twin, out=to_twin)
        torch.minimum(to_main, to_twin, out=nearest)
        farthest = torch.maximum(to_main, to_twin, out=to_main)
        valley = _valley_indicator(nearest, farthest, accept, reject)
        flat_units.addmv_(valley.view(count, -1).t(), weights[first : first + count])


# Windows up to this many elements go a gather location (or two) an operation (_quad_sums),
# larger ones a pair at a time. torch's CPU kernels split an operation across threads only above
# 32768 elements (at::internal::GRAIN_SIZE), the bound until session 22; on that session's 2-core
# CPU (2026-12-18, the engine on the tile copies of noise, reach 5 and 14, median of 15 calls,
# alternated) locations took 0.75-0.87 of the pairs' time at 16-32 Ki pixels, 0.78-0.89 at 48
# Ki, 0.89-0.98 at 64 Ki, and 0.98-1.08 at 96 Ki, 1.12-1.21 at 128 Ki (the whole-image strips).
_QUADS_UP_TO = 1 << 16
# What a strip of the CPU shift engine's whole-image passes holds (valley_units_shift): its
# temporaries stay in the last-level cache, and each operation's fixed cost (about 5 us on 2
# threads) is spread over many pixels. The best size depends on the machine. Session 17's 2-core
# CPU ran 2**17 fastest (2026-12-17, skip=False on the built-in scene, best of 5: 0.86 of 2**18's
# time at 1920x1080, 0.92 at 512x512). Session 26's (2-core AMD EPYC, 512 KB of L2 a core, 16 MB
# of L3; 2026-12-18, skip=False on the built-in scene, median of 9 calls, two rounds alternated)
# runs 2**19 (2 MB a float32 temporary) fastest: against 2**17, 0.71 of the time at 640x480, 0.78
# at 800x600, 0.71 at 1024x768, 0.67 at 1920x1080 (2**18: 0.84, 0.81, 0.78, 0.78; a whole
# 1920x1080 image a strip: 1.9).
_CPU_STRIP_PIXELS = 1 << 19
# Windows up to this many elements go two gather locations an operation, larger ones one: on
# session 22's CPU (as above) two took 0.89-1.00 of one location's time at 8-32 Ki pixels and
# 1.05-1.13 at 64 Ki, where their eight-window temporaries outgrow the cache.
_TWO_LOCATIONS_UP_TO = 1 << 15


@functools.lru_cache(maxsize=64)
def _quad_groups(pairs: ValleyPairs, dtype: torch.dtype, row_stride: int, col_stride: int,
                 size: int) -> tuple[tuple, ...]:
    """The gather locations ``size`` (1 or 2) at a time, as :func:`_quad_sums` reads them from a
    source with these strides. Per group: its main quads' first top-left texel, the step from it
    to the second (in elements, not negative: the quad with the smaller offset comes first) and
    the number of quads; the twin quads' top-left texels in the main quads' order; and the
    group's weights (four a location) as a tensor in ``[location][dy][dx]`` order of the main
    quads' texels.
    :func:`~torch_hdao.pattern.valley_pairs` makes the four pairs of a location from its main
    quad's component ``(dx, dy)`` and its twin quad's ``(1 - dx, 1 - dy)``."""
    weights = [[0] * 4 for _ in pairs.main_quads]
    for g, c, units in zip(pairs.gather_index, pairs.component, pairs.weight_units):
        dx, dy = COMPONENT_OFFSETS[c]
        weights[g][2 * dy + dx] = units

    def offset(xy: tuple[int, int]) -> int:
        return xy[1] * row_stride + xy[0] * col_stride

    groups = []
    for first in range(0, len(pairs.main_quads), size):
        locations = list(range(first, min(first + size, len(pairs.main_quads))))
        mains = sorted(locations, key=lambda g: offset(pairs.main_quads[g]))
        main_step = offset(pairs.main_quads[mains[-1]]) - offset(pairs.main_quads[mains[0]])
        group_weights = torch.tensor([units for g in mains for units in weights[g]], dtype=dtype)
        groups.append((pairs.main_quads[mains[0]], main_step, len(mains),
                       tuple(pairs.twin_quads[g] for g in mains), group_weights))
    return tuple(groups)


def _quad_sums(src: torch.Tensor, centre: torch.Tensor, pairs: ValleyPairs, reach: int, accept: Scalar,
               reject: Scalar, units: torch.Tensor, window: Callable[..., torch.Tensor], yx_dims: tuple[int, int],
               h: int, w: int) -> None:
    """Add one source's valley sums to ``units`` (CPU, contiguous), one or two gather locations
    at a time.

    A quad's four windows are one strided view of the source, and so are two quads' eight (the
    step between the quads is one more stride), so each operation runs over four or eight
    windows: above torch's parallel grain for a window of a quarter or an eighth of it. The twin
    quads are read point-mirrored, to line up with the main quads, from ``mirrored``: the source
    four times, each copy shifted by the texel its plane's twin lies from the quad's top-left
    (strides cannot be negative). That is four copies of the source a call, where mirroring each
    location's differences took one of four windows a location (on the 2-core CPU, 13% of a call
    at 256x256). Every pair's arithmetic is the one-by-one loop's, and the weighted sum over the
    group's pairs adds integers of ``WEIGHT_UNITS`` (exact in any order), so the sums are the
    same bits.
    """
    row_dim, col_dim = yx_dims
    row_stride, col_stride = src.stride(row_dim), src.stride(col_dim)

    def shifted(dy: int, dx: int) -> torch.Tensor:  # src[p + (1 - dy, 1 - dx)], one texel short a side
        index = [slice(None)] * src.dim()
        index[row_dim] = slice(1 - dy, src.shape[row_dim] - dy)
        index[col_dim] = slice(1 - dx, src.shape[col_dim] - dx)
        return src[tuple(index)]

    # mirrored[dy, dx] at the window of a twin quad's top-left is its texel (1 - dx, 1 - dy).
    planes = [shifted(dy, dx) for dy in (0, 1) for dx in (0, 1)]
    mirrored = torch.stack(planes).view(2, 2, *planes[0].shape)

    # Each view in one as_strided from the centre's (one operation, where slicing a window out
    # takes two or three).
    def quads(xy: tuple[int, int], step: int, count: int) -> torch.Tensor:
        # (count, 2, 2, *window): [q, dy, dx] is the window of texel (x + dx, y + dy) of quad q
        return src.as_strided((count, 2, 2, *centre.shape), (step, row_stride, col_stride, *centre.stride()),
                              centre.storage_offset() + xy[1] * row_stride + xy[0] * col_stride)

    mirrored_rows, mirrored_cols = mirrored.stride(2 + row_dim), mirrored.stride(2 + col_dim)
    mirrored_centre = window(mirrored[0, 0], reach, 0, 0, h, w)

    def twin_quad(xy: tuple[int, int]) -> torch.Tensor:
        # (2, 2, *window): [dy, dx] is the window of texel (x + 1 - dx, y + 1 - dy)
        return mirrored.as_strided((2, 2, *centre.shape), (*mirrored.stride()[:2], *mirrored_centre.stride()),
                                   mirrored_centre.storage_offset() + xy[1] * mirrored_rows + xy[0] * mirrored_cols)

    flat_units = units.view(-1)
    size = 2 if units.numel() <= _TWO_LOCATIONS_UP_TO else 1
    buffers: dict[int, tuple[torch.Tensor, ...]] = {}
    for main_xy, main_step, count, twins_xy, weights in _quad_groups(pairs, units.dtype, row_stride, col_stride,
                                                                     size):
        if count not in buffers:
            to_main = units.new_empty((count, 2, 2, *units.shape))
            buffers[count] = (to_main, torch.empty_like(to_main), torch.empty_like(to_main))
        to_main, to_twin, nearest = buffers[count]
        torch.sub(centre, quads(main_xy, main_step, count), out=to_main)
        for q, twin_xy in enumerate(twins_xy):
            torch.sub(centre, twin_quad(twin_xy), out=to_twin[q])
        torch.minimum(to_main, to_twin, out=nearest)
        farthest = torch.maximum(to_main, to_twin, out=to_main)
        valley = _valley_indicator(nearest, farthest, accept, reject)
        flat_units.addmv_(valley.view(4 * count, -1).t(), weights)


def valley_texel_range(centre: torch.Tensor, accept: Scalar, reject: Scalar,
                       out: Sequence[torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The texel values the valley test accepts at each centre, as a closed range: for every
    texel ``a``, ``accept < fl(c - a) < reject`` exactly when ``lowest <= a <= highest``. Found
    where every centre is finite and at least twice the reject radius and four times the accept
    radius (camera Z of a scene not right at the camera: 0.86 with the sample's radii);
    elsewhere None, and the caller forms the differences.

    ``fl(c - a)`` falls as ``a`` grows (rounding is monotonic), so the texels that pass lie
    below some ``highest`` and above some ``lowest``. ``u = fl(c - accept)`` is the float
    nearest the real ``c - accept``: where ``fl(c - u) > accept``, ``u`` passes and the float
    after it lies above ``c - accept``, so that ``fl(c - a) <= accept`` there (monotonic
    rounding again); elsewhere the float before ``u`` lies below ``c - accept``, and passes
    because ``c - a`` is exact there (Sterbenz: ``a`` within ``[c / 2, 2 c]``, which ``c >= 4
    accept`` ensures). Likewise ``lowest`` from ``fl(c - reject)``, where ``c >= 2 reject`` keeps
    the float after it within ``[c / 2, 2 c]``. The one-float moves are exact: adjacent floats
    differ by a representable power of two. (The Triton kernels find the same range for any
    centre, ``triton_jit._thresholds``.)

    Args:
        centre: the centres' camera Z (or offset Z), float32, any shape.
        accept, reject: the radii (Python floats or 0-d tensors), as float32; ``accept < reject``.
        out: if given, four contiguous float32 tensors of ``centre``'s shape: the first two
            receive ``lowest`` and ``highest``, the others are scratch (on the CPU a fresh
            tensor is fresh pages, which cost about what an operation does).

    Returns:
        ``(lowest, highest)``, float32, of ``centre``'s shape; or None.
    """
    acc = torch.as_tensor(accept, dtype=torch.float32, device=centre.device)
    rej = torch.as_tensor(reject, dtype=torch.float32, device=centre.device)
    if not centre.numel():
        return None
    least, most = torch.aminmax(centre)  # NaN propagates, and fails the regime's test
    if not (float(least) >= max(2 * float(rej), 4 * float(acc)) and float(most) < float("inf")):
        return None
    up, down = _infinities(centre.device)
    zero = _zero(torch.float32) if centre.device.type == "cpu" else centre.new_zeros(())
    lowest, highest, beside, step = out if out is not None else [torch.empty_like(centre) for _ in range(4)]
    torch.sub(centre, acc, out=highest)
    torch.nextafter(highest, down, out=beside)
    # 1.0 where fl(c - u) <= accept (u not below c - accept): then the float before it.
    torch.sub(centre, highest, out=step).sub_(acc).le_(zero)
    highest.addcmul_(torch.sub(highest, beside, out=beside), step, value=-1)
    torch.sub(centre, rej, out=lowest)
    torch.nextafter(lowest, up, out=beside)
    # 1.0 where fl(c - v) >= reject (v not above c - reject): then the float after it.
    torch.sub(centre, lowest, out=step).sub_(rej).ge_(zero)
    lowest.addcmul_(torch.sub(beside, lowest, out=beside), step)
    return lowest, highest


@functools.lru_cache(maxsize=8)
def _infinities(device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """+inf and -inf as float32 0-d tensors on ``device``, for ``nextafter``."""
    return torch.tensor(float("inf"), device=device), torch.tensor(float("-inf"), device=device)


def _valley_indicator(nearest: torch.Tensor, farthest: torch.Tensor, accept: Scalar, reject: Scalar) -> torch.Tensor:
    """``((nearest > accept) & (farthest < reject))`` as 1.0 / 0.0 of their dtype, in float ops,
    written over ``nearest`` (and ``farthest`` used as scratch).

    An IEEE subtraction has the sign of the exact difference and is zero only for equal operands
    (gradual underflow), so ``fl(nearest - accept) > 0`` exactly when ``nearest > accept`` and
    ``fl(reject - farthest) > 0`` exactly when ``farthest < reject``, infinities included. The
    smaller of the two is positive when both hold; NaN compares false. With denormals flushed
    (``torch.set_flush_denormal(True)``) a difference under 1.2e-38 would read as 0: the
    comparisons would then differ for operands that close to a radius.
    """
    margin = torch.minimum(nearest.sub_(accept), torch.sub(reject, farthest, out=farthest), out=nearest)
    return margin.gt_(_zero(margin.dtype))


@functools.lru_cache(maxsize=8)
def _zero(dtype: torch.dtype) -> torch.Tensor:
    """A CPU 0-d zero of ``dtype``, made once: against a Python 0 every comparison first makes a
    tensor of it (on the 2-core CPU, 2026-12-17: 6.4 us against 4.9 for 64 Ki values)."""
    return torch.zeros((), dtype=dtype)


def valley_units_shift(
    sources: Sequence[torch.Tensor], pairs: ValleyPairs, reach: int, accept: Scalar, reject: Scalar
) -> torch.Tensor:
    """Valley sums by shifted slices: one pass over the image per valley pair, no k-fold stack.

    On the CPU (eager), the passes run strip by strip (:data:`_CPU_STRIP_PIXELS` pixels: rows of
    one image, or whole images of a batch), so that the loop's temporaries stay in cache: at
    1920x1080 that is over twice as fast as passes over the whole image, whose temporaries (8 MB
    each) go to memory and back (BENCHMARKS.md). A strip of at most :data:`_QUADS_UP_TO`
    pixels (64 Ki) goes a gather location (four pairs) per pass instead, with temporaries of
    four strips, and one of at most :data:`_STACK_UP_TO` (28 Ki) many pairs per pass, from
    copies of their texels' windows. A larger float32 strip whose centres lie in
    :func:`valley_texel_range`'s regime tests each pair's texels against the centre's range
    instead of forming their differences (seven operations a pair instead of nine). Below a
    kernel scale of 1, where pairs coincide (at most ``_DISTINCT_SHARE`` of them distinct: 43
    of 80 at 640x480's default scale), each distinct pair is tested once with its weights
    added, on any device. Each pixel's arithmetic is the
    same either way, and the sums are integers (exact in any order), so they are the same bits.

    Args:
        sources: padded sources, each (N, h + 2 reach, w + 2 reach); their sums are added.
        pairs: the valley pairs (texel offsets and integer weights).
        reach: the padding of the sources.
        accept, reject: the accept and reject radii.

    Returns:
        The sum of the weights (in ``WEIGHT_UNITS``) of every valley pair, (N, h, w).
    """
    first = sources[0]
    n, h, w = first.shape[0], first.shape[-2] - 2 * reach, first.shape[-1] - 2 * reach
    units = torch.zeros(n, h, w, dtype=first.dtype, device=first.device)
    if not cpu_tuned(first.device) or tracing() or n * h * w <= _CPU_STRIP_PIXELS:
        return _shift_sums(sources, pairs, reach, accept, reject, units, _window, (1, 2), h, w)
    for images, rows in _cpu_strips(n, h, w, _CPU_STRIP_PIXELS):
        # The strip's sources: its rows and ``reach`` rows either side (views, no copy).
        halo = slice(rows.start, rows.stop + 2 * reach)
        _shift_sums([src[images, halo] for src in sources], pairs, reach, accept, reject, units[images, rows],
                    _window, (1, 2), rows.stop - rows.start, w)
    return units


def _cpu_strips(n: int, h: int, w: int, pixels: int) -> Iterator[tuple[slice, slice]]:
    """The strips of at most ``pixels`` pixels (or one row) that CPU passes over (N, H, W)
    images run in, as (images, rows) slices: rows of one image, or whole images of a batch;
    either way each strip of an (N, H, W) tensor is contiguous."""
    rows = max(1, min(h, pixels // max(w, 1)))
    images = max(1, pixels // (rows * max(w, 1))) if rows == h else 1
    for b in range(0, n, images):
        for y in range(0, h, rows):
            yield slice(b, b + images), slice(y, min(y + rows, h))


def _valley_units_shift_last(sources: Sequence[torch.Tensor], pairs: ValleyPairs, reach: int, accept: Scalar,
                             reject: Scalar) -> torch.Tensor:
    """:func:`valley_units_shift` on (h + 2 reach, w + 2 reach, N) sources, batch innermost;
    returns (h, w, N)."""
    first = sources[0]
    h, w = first.shape[0] - 2 * reach, first.shape[1] - 2 * reach
    units = torch.zeros(h, w, first.shape[2], dtype=first.dtype, device=first.device)
    return _shift_sums(sources, pairs, reach, accept, reject, units, _window_last, (0, 1), h, w)


# valley_units_at reads its pixels' texels one by one (160 loads a pixel at ring 4 where all 80
# pairs are distinct, against 80 from a table of texel pairs) where the table would span more
# than this many texels a pixel: on the 2-core CPU (2026-12-17) the table's four values cost
# ~1.5 ns a texel spanned and the extra loads ~70 ns a pixel.
_TABLE_TEXELS_PER_PIXEL = 48
# ... and where the pattern has at most this share of distinct pairs (distinct_pairs): read one
# by one, each distinct pair once, they cost about their share of reading all 80 one by one,
# which took 1.1-1.2 times the table's time (2-core CPU, 2026-12-18, the 3945 pixels run alone
# of the built-in scene at 256x256, seed 1: 27 distinct pairs one by one 0.43-0.46 of the table).
# The shift engine (_shift_sums) then loops over the distinct pairs too, a pair at a time: they
# cost about their share of all 80 a pair at a time, at most 3/4, below the quad loops' 0.75-0.87
# (session 25, 2026-12-18, skip=False on the bench's skipping scenes, before and after twice:
# 256x256 7.8-8.8 -> 2.9-3.5 ms, 640x480 28.3-31.7 -> 15.6-17.8, 800x600 43-51 -> 28-32;
# BENCHMARKS.md). From 1024x768's scale up all 80 are distinct and nothing changes.
_DISTINCT_SHARE = 0.75


@functools.lru_cache(maxsize=64)
def _texel_rows(pairs: ValleyPairs, row_stride: int, dtype: torch.dtype,
                device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`valley_units_at`'s reads from a table, in (gather location, quad row) order: the
    offsets (int32, from the centre, in a layout of this row stride) of every main quad's two
    rows, then of the twin quad rows they pair with; and the pairs' weights in the main rows'
    (location, row, texel) order. A main quad's row ``dy`` pairs with its twin quad's row
    ``1 - dy``, texel ``dx`` with the twin's ``1 - dx`` (``TWIN_COMPONENT``)."""
    weights = [[[0, 0], [0, 0]] for _ in pairs.main_quads]
    for g, c, units, main, twin in zip(pairs.gather_index, pairs.component, pairs.weight_units, pairs.main,
                                       pairs.twin):
        dx, dy = COMPONENT_OFFSETS[c]
        (mx, my), (tx, ty) = pairs.main_quads[g], pairs.twin_quads[g]
        # The layout below rests on this (valley_pairs makes every pair so).
        assert main == (mx + dx, my + dy) and twin == (tx + 1 - dx, ty + 1 - dy), "pairs out of quad order"
        weights[g][dy][dx] = units
    main_rows = [(y + dy) * row_stride + x for x, y in pairs.main_quads for dy in (0, 1)]
    twin_rows = [(y + 1 - dy) * row_stride + x for x, y in pairs.twin_quads for dy in (0, 1)]
    return (torch.tensor(main_rows + twin_rows, dtype=torch.int32, device=device),
            torch.tensor(weights, dtype=dtype, device=device).flatten())


def _reads_distinct(pairs: ValleyPairs) -> bool:
    """Whether the shift engine and :func:`valley_units_at` test each distinct pair once (the
    latter texel by texel, whatever its pixels' span): where at most ``_DISTINCT_SHARE`` of the
    pattern's pairs are distinct."""
    return len(distinct_pairs(pairs)[1]) <= _DISTINCT_SHARE * len(pairs)


@functools.lru_cache(maxsize=64)
def _texel_offsets(pairs: ValleyPairs, row_stride: int, dtype: torch.dtype,
                   device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`valley_units_at`'s reads texel by texel: the offsets (int32, from the centre, in a
    layout of this row stride) of the first texels of the pattern's distinct pairs, then of
    their second texels (:func:`~torch_hdao.pattern.distinct_pairs`); and the pairs' weights,
    added where pairs coincide."""
    texel_pairs, units = distinct_pairs(pairs)
    offsets = [[dy * row_stride + dx for dx, dy in texels] for texels in zip(*texel_pairs)]
    return (torch.tensor(offsets, dtype=torch.int32, device=device).flatten(),
            torch.tensor(units, dtype=dtype, device=device))


def valley_units_at(sources: Sequence[torch.Tensor], at: torch.Tensor, pairs: ValleyPairs, accept: Scalar,
                    reject: Scalar, chunk: int | None = None) -> torch.Tensor:
    """The valley sums of the listed pixels alone, for pixels too few or too scattered for
    shifted windows: the same arithmetic per pair as :func:`valley_units_shift`, so the same bits.

    Each pixel reads its pairs' texels as quad rows of two texels, from a table of each texel's
    pair with its right neighbour, in both orders: a main row as it lies, a twin row reversed,
    which lines its texels up with the main row's they pair with. For float32 a table entry is
    one 8-byte load: 80 loads a pixel at ring 4, where texel by texel took 160 (on the 2-core
    CPU, 2026-12-17, 2391 pixels of the built-in scene at 256x256: 94 against 260 us), and the
    differences of all 160 texels are then one operation. The table (4 values a texel, made
    once a source) spans the texels the pixels read. Where that span is many times the pixels,
    or where pairs coincide (kernel scales below 1: 27 distinct pairs of 80 at 256x256), the
    pixels read texel by texel instead, each distinct pair once with its weights added
    (:func:`~torch_hdao.pattern.distinct_pairs`; the sums are integers in ``WEIGHT_UNITS``, so
    the same bits). The temporaries, about 10 values a pair and pixel, are bounded by running
    ``chunk`` pixels at a time.

    Args:
        sources: padded sources, contiguous, all of one shape.
        at: (P,) integer: each pixel's centre as a flat index into the sources, at least
            ``pairs.reach`` texels from every edge (of its image, in the padded layout).
        pairs, accept, reject: as for :func:`valley_units_shift`.
        chunk: the pixels an operation runs on at most (None: all).

    Returns:
        The sums (P,) in ``WEIGHT_UNITS``, of the sources' dtype.
    """
    first = sources[0]
    offsets, weights = _texel_rows(pairs, first.stride(-2), first.dtype, first.device)
    units = first.new_zeros(at.shape[0])
    if not at.numel():
        return units
    start = int(at.min()) + int(offsets.min())
    stop = int(at.max()) + int(offsets.max()) + 2  # the last row's second texel, and one past it
    index_dtype = torch.int32 if 2 * stop < 2**31 else torch.int64
    chunk = at.shape[0] if chunk is None else chunk
    in_floats = cpu_tuned(first.device)
    # Pixels scattered over a large image would make a table many times their reads: they read
    # their texels one by one instead, each distinct pair once, where the table's four values a
    # texel would cost more than the loads it saves (_TABLE_TEXELS_PER_PIXEL), and where many
    # pairs coincide (_DISTINCT_SHARE).
    by_texel = stop - start > _TABLE_TEXELS_PER_PIXEL * at.shape[0] or _reads_distinct(pairs)
    if by_texel:
        offsets, weights = _texel_offsets(pairs, first.stride(-2), first.dtype, first.device)
        entries = offsets.to(index_dtype)
        base = at.to(index_dtype)
    else:
        # Entry 2 i of the table is texels (i, i + 1) from ``start``, entry 2 i + 1 the same reversed.
        entries = offsets.to(index_dtype) * 2
        entries[offsets.numel() // 2 :] += 1
        base = ((at - start) * 2).to(index_dtype)
    count = weights.numel()  # the pairs each pixel tests: its first texels' differences, then their seconds'
    for src in sources:
        flat = src.view(-1)
        if not by_texel:
            left, right = flat[start : stop - 1], flat[start + 1 : stop]
            table = torch.stack([left, right, right, left], -1)
            table = table.view(torch.int64).view(-1) if first.element_size() == 4 else table.view(-1, 2)
        centres = flat[at]
        for lo in range(0, at.shape[0], chunk):
            hi = min(lo + chunk, at.shape[0])
            index = (base[lo:hi, None] + entries).view(-1)
            if by_texel:
                texels = flat.index_select(0, index).view(hi - lo, 2 * count)
            else:
                # A pair of float32 texels is gathered as one int64: a copy, bit for bit.
                texels = table.index_select(0, index).view(first.dtype).view(hi - lo, 2 * count)
            diff = torch.sub(centres[lo:hi, None], texels, out=texels)
            to_main, to_twin = diff[:, :count], diff[:, count:]
            nearest = torch.minimum(to_main, to_twin)
            farthest = torch.maximum(to_main, to_twin, out=to_main)
            if in_floats:
                valley = _valley_indicator(nearest, farthest, accept, reject)
            else:
                valley = ((nearest > accept) & (farthest < reject)).to(first.dtype)
            units[lo:hi].addmv_(valley, weights)
    return units


def valley_units_unfold(
    sources: Sequence[torch.Tensor], pairs: ValleyPairs, reach: int, accept: Scalar, reject: Scalar
) -> torch.Tensor:
    """Valley sums with Gather emulated by unfold, as the shader reads its texels.

    ``F.unfold`` with a 2x2 kernel is Gather at every texel: the quad whose top-left texel it is.
    ``Tensor.unfold`` then gives each pixel its neighbourhood of quads (a view), from which the ring
    pattern's main and twin quads are picked: a (N, 4 * gathers, h, w) stack of each, so memory
    grows with the number of gathers. Same arguments and result as :func:`valley_units_shift`.
    """
    first = sources[0]
    n, hp, wp = first.shape
    h, w = hp - 2 * reach, wp - 2 * reach
    # Quad components in xyzw order, as indices into F.unfold's (dy, dx) row-major kernel rows.
    xyzw = [dy * 2 + dx for dx, dy in COMPONENT_OFFSETS]
    twin_of = list(TWIN_COMPONENT)
    main_tl = torch.tensor(pairs.main_quads, device=first.device)  # (G, 2) as (dx, dy)
    twin_tl = torch.tensor(pairs.twin_quads, device=first.device)
    weights = torch.tensor(pairs.weight_units, dtype=first.dtype, device=first.device)
    units = torch.zeros(n, h, w, dtype=first.dtype, device=first.device)
    for src in sources:
        # gather[:, c, y, x] = component c of the quad with top-left texel (x, y) of the padded map.
        gather = F.unfold(src[:, None], kernel_size=2).view(n, 4, hp - 1, wp - 1)[:, xyzw]
        # neighbourhood[:, c, y, x, j, i] = gather[:, c, y + j, x + i]: quads at offsets i - reach,
        # j - reach from pixel (x, y), a view of shape (n, 4, h, w, 2 reach, 2 reach).
        neighbourhood = gather.unfold(2, 2 * reach, 1).unfold(3, 2 * reach, 1)
        main = neighbourhood[..., main_tl[:, 1] + reach, main_tl[:, 0] + reach]  # (n, 4, h, w, G)
        twin = neighbourhood[..., twin_tl[:, 1] + reach, twin_tl[:, 0] + reach][:, twin_of]
        # Pair order g * 4 + c, as in ValleyPairs.
        pairs_count = 4 * main.shape[-1]  # explicit: an empty batch leaves -1 ambiguous
        main = main.permute(0, 4, 1, 2, 3).reshape(n, pairs_count, h, w)
        twin = twin.permute(0, 4, 1, 2, 3).reshape(n, pairs_count, h, w)
        centre = src[:, None, reach : reach + h, reach : reach + w]
        to_main = centre - main
        to_twin = centre - twin
        valley = (to_main > accept) & (to_main < reject) & (to_twin > accept) & (to_twin < reject)
        units = units + (valley * weights[:, None, None]).sum(1)
    return units


def valley_units_index(
    sources: Sequence[torch.Tensor],
    rings: int,
    kernel_scale: tuple[torch.Tensor, torch.Tensor],
    accept: Scalar,
    reject: Scalar,
) -> torch.Tensor:
    """Valley sums with the texel offsets as tensors, computed at run time from ``kernel_scale``.

    The other engines turn the pattern into Python integers once per call, which a traced graph
    would freeze at the tracing resolution. Here ``o = s * pattern``, ``floor(o + 0.5)`` and
    ``floor(-o - 0.5)`` are float64 tensor ops (the same IEEE arithmetic as ``pattern.py``), and the
    eight texels of a gather location (its main and twin quads) are read in one clamped gather, so
    one exported graph serves every size and stays small (temporaries of eight image planes).

    Args:
        sources: unpadded sources, each (N, H, W).
        rings: 1 to 4.
        kernel_scale: (sx, sy) as float64 0-d tensors.
        accept, reject: the accept and reject radii.

    Returns:
        The valley sums in ``WEIGHT_UNITS``, (N, H, W).
    """
    from .pattern import GATHER_LOCATIONS, RING_GATHER_COUNTS, RING_WEIGHTS, WEIGHT_UNITS

    first = sources[0]
    n, h, w = first.shape
    device = first.device
    count = RING_GATHER_COUNTS[rings - 1]
    pattern = torch.tensor(GATHER_LOCATIONS[:count], dtype=torch.float64, device=device)  # (G, 2)
    offset = pattern * torch.stack([kernel_scale[0], kernel_scale[1]]).to(device)
    main_tl = torch.floor(offset + 0.5).long()
    twin_tl = torch.floor(-offset - 0.5).long()
    comp = torch.tensor(COMPONENT_OFFSETS, device=device)  # (4, 2): xyzw as (dx, dy)
    twin_comp = comp[list(TWIN_COMPONENT)]
    # Texel offsets of every pair, main then twin per gather location: (G, 8, 2).
    texel = torch.cat([main_tl[:, None] + comp[None], twin_tl[:, None] + twin_comp[None]], 1)
    cols = (torch.arange(w, device=device) + texel[..., :1]).clamp(0, w - 1)  # (G, 8, W)
    rows = (torch.arange(h, device=device) + texel[..., 1:]).clamp(0, h - 1)  # (G, 8, H)
    units = torch.zeros(n, h, w, dtype=first.dtype, device=device)
    weights = torch.tensor([[round(v / WEIGHT_UNITS) for v in RING_WEIGHTS[g]] for g in range(count)],
                           dtype=first.dtype, device=device).view(count, 1, 4, 1, 1)
    for src in sources:
        flat = src.reshape(n, h * w)
        centre = src[:, None, None]
        for g in range(count):
            # The 4 main and 4 twin texels of gather location g, clamped, in one gather.
            index = (rows[g][:, :, None] * w + cols[g][:, None, :]).reshape(1, -1).expand(n, -1)
            texels = flat.gather(1, index).view(n, 2, 4, h, w)
            diff = centre - texels
            valley = (torch.minimum(diff[:, 0], diff[:, 1]) > accept) & (torch.maximum(diff[:, 0], diff[:, 1]) < reject)
            units = units + (valley * weights[g]).sum(1)
    return units
