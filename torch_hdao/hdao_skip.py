"""Exact skipping for the torch HDAO engines: which tiles can hold a valley (:func:`active_tiles`),
then, in one pass over those tiles, which of their blocks can and the engine on those blocks
alone (:func:`valley_units_skipping`).

A tile or block is skipped only where its valley sums are exactly 0, so ``skip=True`` and
``skip=False`` give the same bits.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F

from .hdao_engines import (
    REJECTION_REACH,
    Scalar,
    ValleyEngine,
    _valley_units_shift_last,
    cpu_tuned,
    pad_edge,
    rejection_factor,
    rejection_factor_padded,
    shifted_views,
    valley_units_at,
    valley_units_shift,
)
from .pattern import ValleyPairs, distinct_pairs

__all__ = ["TILE_SIZE", "BLOCK_SIZE", "pad_to_tiles", "pad_to_whole_tiles", "squares", "active_tiles",
           "rejection_factor_on_tiles", "accepted_pixels", "accepted_tiles", "valley_units_skipping",
           "tiles_with_blocks"]

# Side of the square tiles that skipping works on. 32 keeps a chunk of tiles in cache on the CPU
# while the apron copied with each tile (reach 8 at the sample's scale) stays a small overhead.
TILE_SIZE = 32
# What a chunk of blocks (or of tiles, for the apron test and the factor) holds at most
# (_per_chunk): it bounds the engines' temporaries and the apron copies whatever the image size.
# On the CPU 256 Ki pixels (at most 20 MB of apron copy: 8x8 blocks at reach 14); on a GPU each
# chunk costs a launch per operation and pair, so chunks are large: 8 Mi values of apron copy
# (32 MB in float32, four times a 1920x1080 image). With 4 Mi the built-in 1080p scene's 1620
# active tiles at its reach of 14 (60 x 60 values each, 5.8 Mi) took two chunks, which doubled
# the shift engine's operations (1369 against skip=False's 656, counted by torch.profiler with
# the GPU's tuning on the CPU) where its time on the H200 is the host's (session 30: skip=True
# 14.6 ms against 6.3, 2.3 times); one chunk makes them 722 (on another H200: 1.29 times).
_CHUNK_PIXELS = 1 << 18
_CHUNK_PIXELS_GPU = 1 << 23
# valley_units_skipping's chunks of tiles on the CPU: the tile copies and the block test run on
# each chunk, and the engine on chunks of tiles to run whole, and of _CHUNK_PIXELS of blocks, in
# between. As the engine's strips (hdao_engines._CPU_STRIP_PIXELS), the best sizes depend on the
# machine: on session 17's 2-core CPU (2026-12-17, 1920x1080) 128 Ki took 0.91 of 256 Ki's time
# on the bench's noise tiles, where every tile runs whole, and 1.04 on its scattered tiles. On
# session 26's (2026-12-18, skip=True on the bench's five scenes at 1024x768 and 1920x1080,
# median of 9 calls, alternated), with the engine's strips of 2**19 both ways, 512 Ki chunks of
# tiles and 256 Ki of blocks took against 128 Ki and 64 Ki 0.79-0.83 of the time on the noise
# tiles at 1920x1080, 0.72-0.79 on the built-in scene, 0.85-0.90 on the scattered tiles,
# 0.92-1.01 on the spheres; at 1024x768 0.77-0.78 on the noise tiles, 0.82-0.96 on the spheres
# and the scene; at 640x480 0.86-1.10, within the runs' spread. 256 Ki of tiles and 128 Ki of
# blocks fell in between. With the block test's first look on the pairs' texels, 1 Mi pixels of
# tiles against 512 Ki (the same day, 1920x1080, three rounds alternated in one process): the
# noise tiles, where the 512 Ki chunks left a run of a sixth of the tiles, 53.2-55.7 -> 47.5-52.9
# ms, the columns, scattered tiles and the scene 1-7% faster, the spheres 0-5% slower. The tile
# copies of a chunk then hold at most 3.5 values a pixel at reach 14 (14 MB, 1.75 times a
# 1920x1080 image; the whole call's peak RSS grew 72 MB, against 61 MB and skip=False's 64 MB).
_TILE_CHUNK_PIXELS = 1 << 20
# Side of the blocks that the block test (_blocks_test) splits active tiles into, and that the
# pair loop then runs on. On the benchmark's scenes, 8x8 blocks leave the pair loop 0.1 of the
# pixels where whole tiles leave it 0.3, and a block's apron copy stays a few per cent of its
# pair loop.
BLOCK_SIZE = 8
# valley_units_skipping tests the rows of tiles with at least this fraction of active tiles
# (between their first and last) on the sources in strips, where the strips hold at least
# _STRIP_PIXELS, and the other tiles on copies. On the 2-core CPU (2026-12-17, against copies
# everywhere) the whole built-in scene at 1920x1080 took 0.77 of the time, its 30% columns 0.88;
# the scattered and noise tiles stayed within the runs' noise (5%); strips from any size (no
# _STRIP_PIXELS) took 1.15 on noise tiles at 512x512.
_DENSE_ROWS = 0.75
_STRIP_PIXELS = 1 << 15
# The gather locations whose pairs the block test's first look reads (_top_rows_pass): ring 1's
# two. On noise nearly every pixel passes on any of them; elsewhere the look mostly settles
# nothing, and on the first two it costs a tenth of what it did on all twenty. Since session 26
# it reads the pairs' texels (the pair test's bound) where it read the quads' minima, which are
# now made only where the whole test runs, and a chunk it settles whole skips the pair test's
# sample (the pair test could drop none of its tiles). On session 26's CPU (2026-12-18, skip=True,
# both trees in one process, median of 9, three rounds): the noise tiles at 1024x768 22.8-23.6
# -> 22.0-22.4 ms, at 640x480 8.9-9.2 -> 8.7-8.8; the other scenes within the runs' spread.
_TOP_ROW_LOCATIONS = 2
# Above this fraction of active tiles, rejection_factor_on_tiles computes the whole image: on the
# 2-core CPU, the tiles' pass costs about what the whole image's does at three quarters of them.
_WHOLE_IMAGE_FACTOR = 0.75
# rejection_factor_on_tiles' bands hold at most this many pixels (or one row of tiles): as the
# whole image's strips (hdao_engines._FACTOR_STRIP_PIXELS), their temporaries stay in cache.
_FACTOR_BAND_PIXELS = 1 << 17
# valley_units_skipping runs the whole tiles with the blocks, as their blocks, where that copies at
# most this many apron values more than a run of the tiles would. On the 2-core CPU a run of the
# engine costs about 0.4 ms whatever its size (some 120 operations: an 85 x 85 image took 1.06 ms,
# where a 256 x 256 one took 4.7), and an apron value copied 1/50 of a pixel's pair loop
# (_whole_tile_from), ~1.4 ns: 2**18 of them are about a run.
_WHOLE_AS_BLOCKS_VALUES = 1 << 18
# Where the blocks left to run hold at most _PIXELS_ALONE pixels, their pixels that pass the
# block test run alone (hdao_engines.valley_units_at), with the whole tiles' where those hold at most
# _WHOLE_ALONE_PIXELS; each chunk of them runs _PIXEL_CHUNK pixels at most (about 40 B a pair and
# pixel of temporaries: 13 MB at ring 4 on the CPU). Set by hand on the 2-core CPU (2026-12-17):
# a pixel run alone cost 150-230 ns, against about 120 ns as its share of a run of many blocks
# and more in a run of few, and on the built-in scene a third of the blocks' pixels pass; at
# 256x256 it leaves 114 blocks (7296 pixels), where their pixels alone took 0.85-0.9 of the time
# (BENCHMARKS.md, session 18), at 512x512 335 (21440), where they were slower (a timing script).
# Since session 21 a pixel alone tests each distinct pair once where many coincide, and the
# blocks' runs all 80: the limit grows by as much (timing script, 2026-12-18: pixels alone
# against blocks run, on the built-in scene and the bench's scenes, took 0.77-0.96 of the time
# at 256x256, 0.86-0.91 at 384x384 with 9-16 Ki blocks' pixels, 0.94-0.96 at 512x512 and
# 640x480 up to 21-27 Ki on the built-in scene but 1.05-1.10 on scattered tiles there; at
# 1024x768, all 80 distinct, 0.99 at 4.4 Ki and 1.07-1.38 from 8.6 Ki). Raised to 16 Ki on
# the session-22 CPU (2-core AMD EPYC, 2026-12-18; timing script, 8 Ki and 16 Ki alternated in
# one process, skip=True / skip=False): at 512x512 the built-in scene 0.39-0.40 -> 0.34, with
# normals 0.38-0.39 -> 0.34, spheres 0.47 -> 0.44; at 640x480 the scene 0.34 -> 0.30, with
# normals 0.34 -> 0.30; 256x256 to 384x384 (already below the limit) and 800x600 unchanged;
# at 1024x768 the 30% columns 0.14-0.15 -> 0.15 (their 14.8 Ki blocks' pixels now run alone).
# Forcing either path there: pixels alone took 0.84-1.01 of the blocks' time at 512x512 and
# 640x480 with 16-32 Ki blocks' pixels, 0.92-1.22 at 800x600 from 24 Ki. Until session 25 the
# limit grew by the pattern's pairs over the distinct ones (the blocks' runs tested all 80); since
# the engine too tests each distinct pair once, it is 16 Ki at every scale (timing script,
# 2026-12-18, skip=True / skip=False, the growing limit and the flat one alternated three times
# in one process): scattered tiles at 512x512 0.65-0.66 -> 0.53-0.59, the built-in scene at
# 640x480 0.55-0.57 -> 0.53-0.55, the other scenes of the bench from 256x256 to 800x600 within
# the runs' spread.
_PIXELS_ALONE = 1 << 14
_WHOLE_ALONE_PIXELS = 1 << 11
_PIXEL_CHUNK = 1 << 12

# The pair test (_pairs_pass) before a run of the engine on copies of tiles or blocks (on the CPU;
# untimed on a GPU, where each of its operations is a launch). It costs about a quarter of the
# engine on the same squares (2 operations a pair against 9; measured 0.16-0.34 of it in chunks
# of 128 Ki pixels, more in small ones), so it runs only where a sample of the squares (about
# _PAIR_SAMPLE_PIXELS pixels of them) shows that it leaves at most _PAIR_TEST_UP_TO of their
# work, and only on at least _PAIR_TEST_PIXELS pixels of squares (below that its fixed cost per
# operation, ~160 of them, outweighs what it can save). The sample is tested on the pattern's
# first _PAIR_SAMPLE_PAIRS pairs (ring 1) first: a pass on some is a pass on all, so where most
# squares pass there (noise) the rest of the sample's pairs are not read. On the 2-core CPU
# (2026-12-17, a timing script, skip=True / skip=False): spheres on a wall, where the quads'
# minima pass on the slopes and the pair test drops four blocks in five, 0.52-0.53 -> 0.42 at
# 640x480 and 0.63 -> 0.58 at 1920x1080; the noise tiles and the scattered tiles at 1920x1080
# within the runs' noise (the sample says no; with a sample twice as large, 1.6 ms a call on the
# scattered tiles at 1920x1080, it cost 0.03 of skip=False there).
_PAIR_TEST = True
_PAIR_TEST_PIXELS = 1 << 15
_PAIR_SAMPLE_PIXELS = 1 << 12
_PAIR_SAMPLE_PAIRS = 8
_PAIR_TEST_UP_TO = 0.6
# _copies turns a copy of more than twice this many values squares innermost a piece of this many
# at a time. On session 26's 2-core CPU (2026-12-18, copies of random blocks and tiles of a
# 1920x1080 image at reach 14, median of 9, two rounds): 4096 blocks' 5.3 Mi values took 0.38-0.40
# of the time of one turn, 2830 blocks' 3.7 Mi 0.46-0.52 (its reads and writes outgrow the 16 MB
# L3 and the turn's time jumps: 1536 blocks took 5.7 ms, 2830 took 16); below 2 Mi values the
# pieces cost as much as one turn or more (1536 blocks 0.82-0.94, 512 tiles 1.0-1.5).
_COPY_PIECE_VALUES = 1 << 20
# The tiles' copies for the block test take the texels too near every centre of their tile to
# pair up with any (fl(min(c) - a) >= reject) as +inf (_too_near_as_inf): the block test bounds a
# pair by its texels' distance in front of the centre alone (the accept radius), so a flat wall
# beside a nearer object beyond the reject radius passes it wherever two of a pair's texels lie
# on the object; as +inf they pass nothing, and the engine, which would reject them at the reject
# radius, gives the same sums on them. On session 32's 2-core CPU (2026-12-24, `python
# scripts/skip_ratio.py --shapes 1080x1920,768x1024 --scenes s3,s6,s9,noise,sph,sph2,scene --ab
# _TOO_NEAR=0,1`, median of 9, alternated; skip=True / skip=False): the scattered tiles at 1920x1080
# 0.388 -> 0.252 (blocks computed 0.111 -> 0.025 of the image), at 0.6 a tile 0.534 -> 0.377; at
# 1024x768 0.367 -> 0.279 and 0.452 -> 0.410; the other scenes, where it drops nothing, within the
# runs' spread (noise tiles 0.412 -> 0.420 and 0.452 -> 0.458, spheres 0.422 -> 0.433 and
# 0.363 -> 0.357). Rows of tiles tested on the sources in strips (_dense_strips) go without it.
_TOO_NEAR = True


def _block_grid(h: int, w: int, tile: int) -> tuple[int, int]:
    return math.ceil(h / tile), math.ceil(w / tile)


def _per_chunk(device: torch.device, side: int, span: int, channels: int = 1, cpu_pixels: int | None = None) -> int:
    """How many tiles or blocks of ``side`` pixels, each copied with its apron (``span`` a side,
    ``channels`` planes), a chunk takes. On the CPU, ``cpu_pixels`` pixels (``_CHUNK_PIXELS``
    unless given; the copies hold 20 values a pixel at most, for 8x8 blocks at reach 14: 20 MB
    of float32 for a chunk of blocks, whatever the image); on a GPU, as many as keep the copy
    within ``_CHUNK_PIXELS_GPU`` values (four times a 1920x1080 image), whatever the apron."""
    if cpu_tuned(device):
        return max(1, (_CHUNK_PIXELS if cpu_pixels is None else cpu_pixels) // (side * side))
    return max(1, _CHUNK_PIXELS_GPU // (channels * span * span))


def active_tiles(
    sources: Sequence[torch.Tensor],
    reach: int,
    accept: Scalar,
    reject: Scalar,
    tile: int = TILE_SIZE,
    padded: Sequence[torch.Tensor] | None = None,
) -> torch.Tensor:
    """Which tiles can hold a valley: the exact skipping test.

    A valley at a centre ``c`` of a tile needs a texel ``a`` of its apron (the tile grown by
    ``reach``) with ``accept < c - a < reject``. Rounding is monotonic, so such an ``a`` has
    ``max(c) - a > accept`` and ``min(c) - a < reject``, with ``max`` and ``min`` over the tile's
    centres; a tile where no apron texel passes both has sums of exactly 0. The test runs in two
    stages: on the tile's and its neighbours' bounds (``max(c) - min(a) > accept`` and
    ``min(c) - max(a) < reject``, cheap, on every tile), then on the aprons of the near-flat tiles
    left (``max(c) - min(c) <= accept``; in any other tile ``a = min(c)`` passes): on the bounds
    of the 8x8 blocks around each, which settle most, and texel by texel where they do not. That
    drops flat tiles beside a depth step larger than ``reject_radius`` (sky behind an
    object, a wall behind a nearer one). With several sources a tile counts if one of
    them passes. NaN never forms a valley, so it is left out of the bounds and passes no test.
    Early rejection comes after (:func:`rejection_factor_on_tiles`, :func:`accepted_pixels`).

    Args:
        sources: unpadded sources, each (B, H, W).
        reach, accept, reject: as for the engines.
        tile: the tile side.
        padded: the sources' :func:`pad_to_tiles`, if the caller has them (else made here).

    Returns:
        A bool tensor (B, ceil(H / tile), ceil(W / tile)).
    """
    b, h, w = sources[0].shape
    hb, wb = _block_grid(h, w, tile)
    grow = math.ceil(reach / tile)  # tiles of apron on each side
    block = math.gcd(tile, BLOCK_SIZE)  # the block stage's blocks: whole tiles hold whole blocks
    k = tile // block
    padded = padded if padded is not None else [pad_to_tiles(src, reach, tile) for src in sources]

    def bounds(x: torch.Tensor, nan: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Each block's largest and least texel, (B, hb * k, wb * k), NaN left out when ``nan``."""
        rows = x.reshape(b, hb * k, block, wb * tile)
        if nan:
            below, above = (torch.nan_to_num(rows, nan=v, posinf=math.inf, neginf=-math.inf)
                            for v in (-math.inf, math.inf))
        else:
            below = above = rows
        # Over the block's rows first, then its columns: on the CPU eight times faster than one
        # reduction over both (whose innermost run is a block wide).
        return (below.amax(2).view(b, hb * k, wb * k, block).amax(3),
                above.amin(2).view(b, hb * k, wb * k, block).amin(3))

    active = torch.zeros(b, hb, wb, dtype=torch.bool, device=sources[0].device)
    for grid in padded:
        # The tile grid of the padded source: edge copies leave each edge block's min and max unchanged.
        core = grid[:, reach : reach + hb * tile, reach : reach + wb * tile]
        # A block's maximum and minimum propagate NaN, so where none is NaN no texel is, and the
        # copies without NaN (two passes over the image) are needed only where one is.
        block_hi, block_lo = bounds(core, False)
        if bool(block_hi.isnan().any()):
            block_hi, block_lo = bounds(core, True)
        hi = block_hi.view(b, hb, k, wb, k).amax((2, 4))
        lo = block_lo.view(b, hb, k, wb, k).amin((2, 4))
        size = 2 * grow + 1
        apron_hi = F.max_pool2d(hi[:, None], size, 1, grow)[:, 0]
        apron_lo = -F.max_pool2d(-lo[:, None], size, 1, grow)[:, 0]
        candidates = ((hi - apron_lo) > accept) & ((lo - apron_hi) < reject)
        # A tile's own texels lie in its apron, and a = min(c) passes the texel test when
        # max(c) - min(c) > accept: only near-flat tiles need their aprons read.
        active |= candidates & ((hi - lo) > accept)
        flat = candidates & ~active
        if bool(flat.any()):
            active |= _apron_test(grid, flat, hi, lo, block_hi, block_lo, reach, accept, reject, tile, block)
    return active


def rejection_factor_on_tiles(normals: torch.Tensor, active: torch.Tensor, accept_angle: Scalar,
                              tile: int = TILE_SIZE, beyond: float | None = None) -> torch.Tensor:
    """The early-rejection factor (:func:`~torch_hdao.hdao_engines.rejection_factor`) on the
    active tiles only, 1.0 elsewhere: outside them the sums are 0 and the output is 1 whatever
    the factor, and with a factor of 1 the epilogue gives 1 there too. Inside, each pixel's value
    is the whole image's, bit for bit (the same texels, clamped at the image's edges, and the
    same operations). A tile copies its apron and its rows are a tile wide, so where active
    tiles are dense the image's pass is the cheaper: above ``_WHOLE_IMAGE_FACTOR`` of the tiles
    it computes the factor everywhere, and elsewhere on bands of rows of tiles where that costs
    less than their active tiles (:func:`_factor_bands`; their inactive tiles are set to 1).

    Args:
        normals: camera-space normals in the working dtype, (B, 3, H, W).
        active: the tiles (B, hb, wb) to compute it on.
        accept_angle: as for ``rejection_factor``.
        tile: the tile side.
        beyond: None, or the value of the pixels past the image when the factor is returned in
            whole tiles (as :func:`pad_to_whole_tiles` would pad it, without the copy).

    Returns:
        The factor (B, H, W), or (B, hb * tile, wb * tile) with ``beyond``.
    """
    r = REJECTION_REACH
    b, _, h, w = normals.shape
    hb, wb = active.shape[1:]
    if int(active.sum()) > _WHOLE_IMAGE_FACTOR * active.numel():
        factor = rejection_factor(normals, accept_angle)
        return factor if beyond is None else pad_to_whole_tiles(factor, tile, beyond)
    factor = normals.new_ones(b, hb, wb, tile, tile)
    padded = pad_edge(normals, r, wb * tile - w + r, r, hb * tile - h + r)
    # Bands of rows of tiles where their active tiles are dense enough (_factor_bands) are computed
    # as images, whose rows are as long as the band's: a tile's rows are a tile wide, and each
    # copies its apron.
    bands = _factor_bands(active, tile)
    for bi, y0, y1, x0, x1 in bands:
        rows, cols = (y1 - y0) * tile, (x1 - x0) * tile
        band = rejection_factor_padded(padded[bi : bi + 1, :, y0 * tile : y0 * tile + rows + 2 * r,
                                              x0 * tile : x0 * tile + cols + 2 * r], accept_angle)
        band = band.view(y1 - y0, tile, x1 - x0, tile).permute(0, 2, 1, 3)
        factor[bi, y0:y1, x0:x1] = band.masked_fill(~active[bi, y0:y1, x0:x1, None, None], 1.0)
    rest = active.clone()
    for bi, y0, y1, x0, x1 in bands:
        rest[bi, y0:y1, x0:x1] = False
    index = rest.nonzero().unbind(1)
    if index[0].numel():
        s0, s1, s2, s3 = padded.stride()
        span = tile + 2 * r
        aprons = padded.as_strided((b, hb, wb, 3, span, span), (s0, tile * s2, tile * s3, s1, s2, s3),
                                   padded.storage_offset())
        per_chunk = _per_chunk(normals.device, tile, span, 3)
        for start in range(0, index[0].numel(), per_chunk):
            chunk = tuple(i[start : start + per_chunk] for i in index)
            factor[chunk] = rejection_factor_padded(aprons[chunk], accept_angle)
    factor = factor.permute(0, 1, 3, 2, 4).reshape(b, hb * tile, wb * tile)
    if beyond is None:
        return factor[:, :h, :w]
    factor[:, h:] = beyond
    factor[:, :, w:] = beyond
    return factor


def _factor_bands(active: torch.Tensor, tile: int) -> list[tuple[int, ...]]:
    """:func:`rejection_factor_on_tiles`' bands of rows (:func:`_row_bands`), of at most
    ``_FACTOR_BAND_PIXELS`` pixels (or one row), where computing the band as an image costs less
    than its active tiles one by one (:func:`_band_pays`)."""
    area = tile * tile
    return _row_bands(active, area, _FACTOR_BAND_PIXELS, lambda tiles, count: _band_pays(tiles * area, count * area))


def _band_pays(band_pixels: int, active_pixels: int) -> bool:
    """Whether a band of ``band_pixels`` computed as an image costs less than its
    ``active_pixels`` computed tile by tile. On the 2-core CPU (2026-12-17) a pixel of a tile
    cost 3.7 of a band's (22 against 6 ns at 512x512), and a band ~150 us of its own (its ~40
    operations), that is 25,000 of its pixels."""
    return 25_000 + band_pixels <= 3.7 * active_pixels


def pad_to_whole_tiles(x: torch.Tensor, tile: int = TILE_SIZE, value: float = 0.0) -> torch.Tensor:
    """``x`` (B, H, W) padded on the right and bottom with ``value`` to whole tiles (``x``
    itself where it is whole tiles already)."""
    b, h, w = x.shape
    hb, wb = _block_grid(h, w, tile)
    if (hb * tile, wb * tile) == (h, w):
        return x
    return F.pad(x, (0, wb * tile - w, 0, hb * tile - h), value=value)


def squares(x: torch.Tensor, side: int) -> torch.Tensor:
    """``x`` (B, H, W), H and W multiples of ``side``, as a view of squares (B, H / side, side,
    W / side, side): pixel (y, x) of square (sy, sx) is ``[:, sy, y, sx, x]``."""
    b, h, w = x.shape
    return x.view(b, h // side, side, w // side, side)


def accepted_pixels(factor: torch.Tensor, tile: int = TILE_SIZE) -> torch.Tensor:
    """The pixels the early-rejection test accepts (``f > 0.5``; the others output 1), tile by
    tile: (B, ceil(H / tile), ceil(W / tile), tile, tile), the padding past the image rejected."""
    return squares(pad_to_whole_tiles(factor, tile, 0.5) > 0.5, tile).permute(0, 1, 3, 2, 4)


def accepted_tiles(factor: torch.Tensor, tile: int = TILE_SIZE,
                   accepted: torch.Tensor | None = None) -> torch.Tensor:
    """The tiles (B, ceil(H / tile), ceil(W / tile)) with a pixel the early-rejection test
    accepts, from ``factor`` or from its :func:`accepted_pixels` where the caller has them."""
    accepted = accepted_pixels(factor, tile) if accepted is None else accepted
    return accepted.flatten(3).any(3)


def pad_to_tiles(src: torch.Tensor, reach: int, tile: int = TILE_SIZE) -> torch.Tensor:
    """``src`` (B, H, W) edge-padded to whole tiles plus ``reach`` on every side: what skipping's
    tile test and the tiled engine read, padded once a call."""
    b, h, w = src.shape
    hb, wb = _block_grid(h, w, tile)
    return pad_edge(src, reach, wb * tile - w + reach, reach, hb * tile - h + reach)


def _tile_aprons(padded: torch.Tensor, reach: int, tile: int) -> torch.Tensor:
    """(B, hb, wb, tile + 2 reach, tile + 2 reach) view of a :func:`pad_to_tiles` output: tile
    (ty, tx) with its apron (or, with ``tile`` a divisor of the tiles', its blocks)."""
    b, hp, wp = padded.shape
    s0, s1, s2 = padded.stride()
    span = tile + 2 * reach
    return padded.as_strided((b, (hp - 2 * reach) // tile, (wp - 2 * reach) // tile, span, span),
                             (s0, tile * s1, tile * s2, s1, s2), padded.storage_offset())


def _apron_test(grid: torch.Tensor, candidates: torch.Tensor, hi: torch.Tensor, lo: torch.Tensor,
                block_hi: torch.Tensor, block_lo: torch.Tensor, reach: int, accept: Scalar, reject: Scalar,
                tile: int, block: int) -> torch.Tensor:
    """The candidate tiles of which an apron texel ``a`` has ``hi - a > accept`` and
    ``lo - a < reject`` (``grid``: a :func:`pad_to_tiles` source; ``hi``, ``lo``: the tiles'
    centre bounds; ``block_hi``, ``block_lo``: its blocks' bounds, NaN left out), in chunks of
    bounded size.

    First on the bounds of the blocks around each tile. ``hi - a > accept`` holds for every
    ``a`` up to some value and ``lo - a < reject`` for every ``a`` from some value on (rounding is
    monotonic), so a block holds a passing texel only if ``hi - min > accept`` and
    ``lo - max < reject``; and its min (or max) passes if it passes both. The blocks within
    ``ceil(reach / block)`` of the tile hold every apron texel's value (the padding copies edge
    texels), those within ``reach // block`` only apron texels: a tile no block of the first
    could pass is dropped, a tile with a passing min or max in the second kept, and only the
    others are read texel by texel."""
    b, hb, wb = candidates.shape
    k, ring, inner = tile // block, math.ceil(reach / block), reach // block
    side = k + 2 * ring
    # Blocks beyond the image pass no test (their min is +inf, their max -inf).
    grown_hi = F.pad(block_hi, (ring, ring, ring, ring), value=-math.inf)
    grown_lo = F.pad(block_lo, (ring, ring, ring, ring), value=math.inf)

    def around(x: torch.Tensor) -> torch.Tensor:  # (B, hb, wb, side, side): the blocks around each tile
        s0, s1, s2 = x.stride()
        return x.as_strided((b, hb, wb, side, side), (s0, k * s1, k * s2, s1, s2), x.storage_offset())

    index = candidates.nonzero().unbind(1)
    tile_hi, tile_lo = hi[index][:, None, None], lo[index][:, None, None]
    near_hi, near_lo = around(grown_hi)[index], around(grown_lo)[index]  # (n, side, side)
    possible = (((tile_hi - near_lo) > accept) & ((tile_lo - near_hi) < reject)).flatten(1).any(1)
    cut = slice(ring - inner, ring + k + inner)
    inner_hi, inner_lo = near_hi[:, cut, cut], near_lo[:, cut, cut]
    found = (((tile_hi - inner_lo) > accept) & ((tile_lo - inner_lo) < reject)
             | ((tile_hi - inner_hi) > accept) & ((tile_lo - inner_hi) < reject)).flatten(1).any(1)
    passed = torch.zeros_like(candidates)
    passed[index] = found
    open_ = possible & ~found
    if bool(open_.any()):
        left = tuple(i[open_] for i in index)
        passed[left] = _texel_test(_tile_aprons(grid, reach, tile), left, hi[left], lo[left], accept, reject)
    return passed


def _texel_test(aprons: torch.Tensor, index: tuple[torch.Tensor, ...], hi: torch.Tensor, lo: torch.Tensor,
                accept: Scalar, reject: Scalar) -> torch.Tensor:
    """:func:`_apron_test` texel by texel on the tiles ``index`` (``aprons``:
    :func:`_tile_aprons`; ``hi``, ``lo``: those tiles' centre bounds), in chunks of bounded size."""
    passed = torch.zeros(index[0].numel(), dtype=torch.bool, device=aprons.device)
    # Four operations a texel instead of the engines' 800: on the CPU, chunks four times theirs.
    chunk_pixels = 4 * _CHUNK_PIXELS if cpu_tuned(aprons.device) else _CHUNK_PIXELS_GPU
    per_chunk = max(1, chunk_pixels // aprons.shape[-1] ** 2)
    for start in range(0, index[0].numel(), per_chunk):
        chunk = tuple(i[start : start + per_chunk] for i in index)
        part = slice(start, start + per_chunk)
        texels = aprons[chunk].flatten(1)
        # hi - a > accept holds for every a up to some value and lo - a < reject for every a from
        # some value on (rounding is monotonic): a texel passes both only if the largest texel
        # passing the first passes the second (-inf where none does: it passes no second test).
        largest = torch.where((hi[part][:, None] - texels) > accept, texels, -math.inf).amax(1)
        passed[part] = (lo[part] - largest) < reject
    return passed


def valley_units_skipping(
    engine: ValleyEngine,
    padded: Sequence[torch.Tensor],
    active: torch.Tensor,
    pairs: ValleyPairs,
    reach: int,
    accept: Scalar,
    reject: Scalar,
    size: tuple[int, int],
    accepted: torch.Tensor | None = None,
    tile: int = TILE_SIZE,
    block: int = BLOCK_SIZE,
    finish: Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor] | None = None,
    factor: torch.Tensor | None = None,
    background: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The valley sums of the active tiles: their blocks are tested, and ``engine`` runs on a
    tile whole where most of its blocks pass, else on the blocks that pass. On a GPU (not
    :func:`~torch_hdao.hdao_engines.cpu_tuned`) the active tiles run whole, without the stages
    below: each of their operations is a launch that costs more than the pixels it spares.

    The test runs on the sources themselves, strip by strip, along rows of tiles that are mostly
    active (:func:`_dense_strips`: the built-in scene, where most tiles pass the tile stage and
    few blocks the block test), and elsewhere chunk by chunk on copies of the active tiles with
    their aprons (:func:`_blocks_test`), which gather scattered tiles into each operation. Where
    every tile of a chunk runs whole (noise), the engine runs on the chunk's copies; the other
    whole tiles and the blocks are gathered over the strips and chunks and run in chunks of
    their own, copied again from the sources, so that no run of the engine is small (its cost
    per operation is mostly fixed below a few 10**4 pixels). Where the blocks left hold at most
    ``_PIXELS_ALONE`` pixels, their pixels that pass the test run alone instead
    (:func:`~torch_hdao.hdao_engines.valley_units_at`, the same arithmetic): on the built-in
    scene at 256x256, a third of the blocks' pixels. Both look at the blocks' top rows
    first while that settles their tiles. On the CPU, before a run on copies, the pair test
    (:func:`_pairs_pass`: the same bound with each pair's own texels) drops the squares where
    no pair has both texels near enough, if a sample shows it pays (``_PAIR_TEST``): on convex
    slopes, where the quads' minima pass.

    The block test: a valley pair at a centre ``c`` needs ``fl(c - a) > accept`` for both its
    texels ``a`` and ``b``, that is ``fl(c - max(a, b)) > accept`` (rounding is monotonic). A
    pair's texels lie in its gather location's main and twin quads, so ``max(a, b)`` is at least
    ``max(min(main quad), min(twin quad))``, and over the pattern at least the least of those:
    where ``fl(c - least) <= accept``, every pair of the pixel fails and its sums are exactly 0.
    That is two operations per gather location against the pair loop's nine per pair, and it
    drops what the tile bounds keep: slopes and convex shapes, where each pair has one texel
    behind the centre. (Where the two quads share their rows, the quads' minima would pass on
    slopes; there the rows' minima bound the pairs, row with row: :func:`_near_test`.) With
    early rejection, a block counts only if one of its pixels has
    ``f > 0.5`` (the others output 1).

    A block copies an apron of ``block + 2 reach`` a side with its pixels (20 values a pixel for
    8x8 blocks at reach 14), so where a tile's blocks are nearly all active (noise, fine
    structure) one tile costs less than its blocks: with an apron value copied at 1/50 of a
    pixel's pair loop (the 2-core CPU), that is 13 of 16 blocks at reach 14, 15 at reach 8 and
    all 16 at reach 5 or less.

    The tiles' copies for the test take the texels too near every centre of their tile to pair
    up with any, ``fl(min(c) - a) >= reject``, as +inf (``_TOO_NEAR``): the block test looks at
    the accept radius alone, and such texels would pass it beside a depth step beyond the reject
    radius. A pair with one is rejected either way, so the engine's sums on those copies (noise)
    are the same bits.

    The strips and the tiles' copies hold NaN as -inf, which the test needs (a quad's minimum
    then leaves a NaN out or is -inf, either of which passes) and the engine does not mind: a
    pair with a -inf operand has ``c - a`` of +inf, -inf or NaN, which no radius accepts, as it
    accepts no NaN. The runs copied again from the sources hold NaN as it is. The sums are the
    same bits as the engine's on the whole image.

    Args:
        engine: :func:`~torch_hdao.hdao_engines.valley_units_shift` or
            :func:`~torch_hdao.hdao_engines.valley_units_unfold`.
        padded: the sources' :func:`pad_to_tiles`, each (B, hb * tile + 2 reach, wb * tile + 2 reach).
        active: the tiles to compute, (B, hb, wb), from :func:`active_tiles` (and
            :func:`accepted_tiles`).
        pairs, reach, accept, reject: as for the engines.
        size: the image's (H, W).
        accepted: the pixels the early-rejection test accepts (:func:`accepted_pixels`), or
            None without the test.
        tile: the tile side; a multiple of ``block``.
        block: the block side.
        finish: if given, what is written instead of the sums: ``finish(sums, f)``, elementwise,
            with ``f`` the pixels' ``factor`` (or None). The caller's epilogue then runs on the
            pixels computed alone.
        factor: the early-rejection factor in whole tiles, (B, hb * tile, wb * tile), for
            ``finish``; or None.
        background: what the tiles not run hold: ``finish`` of sums of 0 (0 without ``finish``).

    Returns:
        The valley sums (B, H, W), 0 outside the blocks run (or ``finish`` of them, and
        ``background`` outside the active tiles), and the blocks run (B, hb * tile / block,
        wb * tile / block): a superset of those that can hold a valley, False outside the active
        tiles.
    """
    b, hb, wb = active.shape
    k, span, block_span = tile // block, tile + 2 * reach, block + 2 * reach
    device = active.device
    # Written in place, tile by tile and block by block, in the image's layout.
    units = padded[0].new_full((b, hb * tile, wb * tile), background)
    blocks_run = torch.zeros(b, hb, wb, k, k, dtype=torch.bool, device=device)
    if bool(active.any()):
        tiled = [_tile_aprons(grid, reach, tile) for grid in padded]
        per_chunk = _per_chunk(device, tile, span, len(padded), _TILE_CHUNK_PIXELS)

        def run(sources: list[torch.Tensor]) -> torch.Tensor:  # (side, side, n) from (span, span, n)
            if engine is valley_units_shift:
                # Tiles innermost: a window's row is one contiguous run of side * n values, which
                # the CPU's vector loops (and the GPU's) stream well.
                return _valley_units_shift_last(sources, pairs, reach, accept, reject)
            sums = engine([t.permute(2, 0, 1) for t in sources], pairs, reach, accept, reject)
            return sums.permute(1, 2, 0).contiguous()

        def write(sums: torch.Tensor, at: tuple[torch.Tensor, ...], side: int) -> None:
            """Write the sums (side, side, n) of the squares ``at`` (batch, row, column) of that side."""
            if finish is not None:
                rejection = None if factor is None else squares(factor, side)[at[0], at[1], :, at[2]].permute(1, 2, 0)
                sums = finish(sums, rejection)
            # Squares outermost first: the scattered write then reads its source in order (on
            # the CPU a third of the time of reading it with the squares innermost).
            squares(units, side)[at[0], at[1], :, at[2]] = sums.permute(2, 0, 1).contiguous()

        if not cpu_tuned(device):
            # On a GPU each operation of these stages is a launch whose host cost (~12 us on the
            # H100's host, whatever its size: skip=False's ~830, counted by torch.profiler with
            # the GPU's tuning on the CPU, took 9.4-10.2 ms) outweighs the pixels it spares, and
            # their tests read counts back to the host: with the block stage the shift engine
            # took 17.6 ms on the built-in 1080p scene and 25.8 on the scattered tiles against
            # skip=False's 10.2 and 9.4 (session 28, BENCHMARKS.md). So there the active tiles
            # run whole, in chunks of their copies (one at 1920x1080: as many launches as
            # skip=False's, plus the test's), NaN as it is (the engine does not mind it). Even
            # so they save nothing where the launches' host cost sets the time: on the H200
            # (session 30, 1920x1080) skip=True took 1.21-1.34 times skip=False's time on the
            # noise and scattered tiles at 30% active, 2.3 on the built-in scene in two chunks
            # and 1.29 in one (see _CHUNK_PIXELS_GPU). They pay where the operations are large
            # (batches, larger images); the Triton engine is the GPU's skipping.
            index = active.nonzero().unbind(1)
            for start in range(0, index[0].numel(), per_chunk):
                chunk = tuple(i[start : start + per_chunk] for i in index)
                write(run(_copies(tiled, chunk)), chunk, tile)
            blocks_run[active] = True
            return _image_units(units, blocks_run, size)

        # The tests read NaN as an infinity (below). Without NaN that takes no pass over the
        # copies and strips: one reduction, which propagates NaN, tells.
        nan_free = not any(bool(grid.amax().isnan()) for grid in padded)

        def nan_as(value: float) -> float | None:
            return None if nan_free else value
        whole_from = _whole_tile_from(reach, tile, block)
        blocked = [_tile_aprons(grid, reach, block) for grid in padded]  # (B, hb * k, wb * k, span, span)
        blocks_per_chunk = _per_chunk(device, block, block_span, len(padded))

        whole_tiles = []  # tiles to run whole, as (batch, tile row, tile column)
        rest = []  # the blocks of the tiles not run whole, as (batch, block row, block column)
        tested_blocks = []  # the blocks of the tiles that the pair test took off the whole tiles

        passing = []  # per settle: its tiles' pixels that pass, for the pixels run alone (below)

        def settle(found: torch.Tensor, at: tuple[torch.Tensor, ...],
                   near: Callable[[torch.Tensor], torch.Tensor] | None, tested: torch.Tensor | None = None) -> None:
            """Sort the tiles ``at`` by their blocks that pass, ``found`` (k, k, n), into tiles
            to run whole and blocks to run; ``near(keep)`` gives the pixels that pass (m, tile,
            tile) of the tiles ``tested`` (None: all) that ``keep`` (bool, over them) keeps, and
            ``tested`` holds every tile that does not run whole (made only if pixels run alone)."""
            whole = found.sum((0, 1)) >= whole_from  # (n,)
            whole_tiles.append(tuple(i[whole] for i in at))
            by, bx, n = (found & ~whole).nonzero().unbind(1)
            rest.append((at[0][n], at[1][n] * k + by, at[2][n] * k + bx))
            blocks_run[at] = (found | whole).permute(2, 0, 1)
            if n.numel():
                passing.append((near, tested, at, whole))

        def pays_to_test(squares_at: list[torch.Tensor], views: list[torch.Tensor], side: int,
                         copies: list[torch.Tensor] | None = None) -> bool:
            """Whether the pair test leaves few enough of these squares' work to pay for itself
            (on the CPU), judged on a sample of them (see _PAIR_TEST), taken from their ``copies`` if given
            (span, span, n, NaN as -inf or +inf), else copied from ``views``."""
            n = squares_at[0].numel()
            if not _PAIR_TEST or n * side * side < _PAIR_TEST_PIXELS:
                return False
            pick = torch.linspace(0, n - 1, min(n, max(1, _PAIR_SAMPLE_PIXELS // (side * side))),
                                  device=device).round().long()
            if copies is not None:
                copies = [_last_of(c, pick) for c in copies]
            else:
                copies = _copies(views, tuple(i[pick] for i in squares_at), nan_as(math.inf))

            def survival(passed: torch.Tensor) -> float:  # the share of the squares' work left (a
                # tile that stays whole keeps all of it, one that turns into blocks their share)
                if side == block:
                    return float(passed.view(side * side, -1).any(0).float().mean())
                found = _blocks_of(passed, k, block).sum((0, 1))
                return float(torch.where(found >= whole_from, k * k, found).float().mean() / (k * k))

            passed = _pairs_pass(copies, pairs, reach, accept, side, 0, _PAIR_SAMPLE_PAIRS)
            if survival(passed) >= _PAIR_TEST_UP_TO:
                return False
            passed |= _pairs_pass(copies, pairs, reach, accept, side, _PAIR_SAMPLE_PAIRS)
            return survival(passed) < _PAIR_TEST_UP_TO

        def pairs_pass(copies: list[torch.Tensor], at: tuple[torch.Tensor, ...],
                       side: int) -> tuple[list[torch.Tensor], tuple[torch.Tensor, ...]]:
            """The squares ``at`` of these copies (span, span, n, no NaN) with a pixel that passes
            :func:`_pairs_pass` (and is accepted by the early rejection), and their copies; the
            others come off ``blocks_run``. A tile left with fewer than ``whole_from`` such blocks
            comes off too, and those blocks go to ``tested_blocks``."""
            passed = _pairs_pass(copies, pairs, reach, accept, side)
            if accepted_image is not None:
                passed &= squares(accepted_image, side)[at[0], at[1], :, at[2]].permute(1, 2, 0)
            if side == block:
                keep = passed.view(side * side, -1).any(0)
                dropped = tuple(i[~keep] for i in at)
                blocks_run[dropped[0], dropped[1] // k, dropped[2] // k, dropped[1] % k, dropped[2] % k] = False
            else:
                found = _blocks_of(passed, k, block)
                keep = found.sum((0, 1)) >= whole_from
                blocks_run[at] = (found | keep).permute(2, 0, 1)
                by, bx, j = (found & ~keep).nonzero().unbind(1)
                if j.numel():
                    tested_blocks.append((at[0][j], at[1][j] * k + by, at[2][j] * k + bx))
            if bool(keep.all()):
                return copies, at
            return [_last_of(c, keep) for c in copies], tuple(i[keep] for i in at)

        # Rows of tiles most of whose tiles are active (between their first and last) are tested
        # on the sources themselves, in strips: no tile copies, and rows as long as the strip.
        dense_rows, strips = _dense_strips(active, tile, _TILE_CHUNK_PIXELS)
        accepted_image = None if accepted is None else accepted.permute(0, 1, 3, 2, 4).reshape(units.shape)
        strip_top_rows = True  # as _blocks_test, while that settles whole strips (noise)
        for bi, y0, y1, x0, x1 in strips:
            rows, cols = (y1 - y0) * tile, (x1 - x0) * tile
            # NaN as -inf, as in the tiles' copies below.
            regions = [grid[bi, y0 * tile : y1 * tile + 2 * reach, x0 * tile : x1 * tile + 2 * reach] for grid in padded]
            if not nan_free:
                regions = [torch.nan_to_num(region, nan=-math.inf, posinf=math.inf, neginf=-math.inf)
                           for region in regions]
            ty, tx = active[bi, y0:y1, x0:x1].nonzero().unbind(1)
            on = ty * (x1 - x0) + tx  # the strip's active tiles, in row-major order

            accepted_strip = None if accepted_image is None else accepted_image[bi, y0 * tile : y1 * tile, x0 * tile : x1 * tile]

            def strip_test(step: int) -> tuple[torch.Tensor, torch.Tensor]:
                """The strip's pixels that pass, of every ``step``-th row (the first look,
                :func:`_top_rows_pass`, where ``step`` > 1), and the blocks (k, k, n) of its
                active tiles with one."""
                if step > 1:
                    near = _top_rows_pass(regions, pairs, reach, accept, accepted_strip, (rows, cols), step)
                else:
                    near = _pixels_pass(regions, [_quad_minima(region) for region in regions], pairs, reach, accept,
                                        accepted_strip, (rows, cols))
                found = near.view((y1 - y0) * k, block // step, (x1 - x0) * k, block).any(3).any(1)
                return near, found.view(y1 - y0, k, x1 - x0, k).permute(1, 3, 0, 2).reshape(k, k, -1)[..., on]

            found = strip_test(block)[1] if strip_top_rows else None
            near = None
            if found is None or not bool((found.sum((0, 1)) >= whole_from).all()):
                near, found = strip_test(1)
                strip_top_rows = bool((found.sum((0, 1)) >= whole_from).all())
                tiles = near.view(y1 - y0, tile, x1 - x0, tile).permute(0, 2, 1, 3)
                near = lambda keep, tiles=tiles, ty=ty, tx=tx: tiles[ty[keep], tx[keep]]
            settle(found, (torch.full_like(ty, bi), ty + y0, tx + x0), near)

        index = (active & ~dense_rows[..., None]).nonzero().unbind(1)
        tile_top_rows = True
        for start in range(0, index[0].numel(), per_chunk):
            chunk = tuple(i[start : start + per_chunk] for i in index)
            # NaN as -inf (see above; fmin would leave NaN out of the minima too, but runs 5x
            # slower on the CPU).
            texels = _copies(tiled, chunk, nan_as(-math.inf), (reach, tile, reject) if _TOO_NEAR else None)
            accepted_chunk = None if accepted is None else accepted[chunk].permute(1, 2, 0)
            found, near, tested = _blocks_test(texels, pairs, reach, accept, accepted_chunk, tile, block, whole_from,
                                               tile_top_rows)
            whole = found.sum((0, 1)) >= whole_from
            # The top rows settle a tile that runs whole, often: look at them first while most do.
            tile_top_rows = 2 * int(whole.sum()) >= whole.numel()
            if bool(whole.all()):  # (noise) every tile whole: run on the copies
                blocks_run[chunk] = True
                # The copies hold NaN as -inf, which the pair test reads as a texel nearer than
                # any centre: a pass where a NaN pair could be none, and never a NaN centre's.
                # Where the first look settled every tile (near is None), each had passes of a
                # pair's bound in enough blocks to run whole, and the pair test, on every pair
                # and row of the same copies, passes them too: it could drop nothing.
                if near is not None and pays_to_test(list(chunk), tiled, tile, texels):
                    texels, chunk = pairs_pass(texels, chunk, tile)
                if chunk[0].numel():
                    write(run(texels), chunk, tile)
            else:
                settle(found, chunk,
                       None if near is None else lambda keep, near=near: _last_of(near, keep).permute(2, 0, 1), tested)

        # Few blocks left: their pixels that pass run alone instead (valley_units_at), where the
        # engine's cost on so few blocks is mostly its fixed cost per operation.
        pixels = []  # as (batch, row, column)
        if 0 < sum(int(r[0].numel()) for r in rest) * block * block <= _PIXELS_ALONE:
            rest = []
            for near, tested, at, whole in passing:
                alone = ~whole if tested is None else ~whole[tested]
                j, py, px = near(alone).nonzero().unbind(1)  # tile by tile, row by row: in cache
                t = (alone.nonzero()[:, 0] if tested is None else tested[alone])[j]
                pixels.append((at[0][t], at[1][t] * tile + py, at[2][t] * tile + px))
        # The tiles to run whole of the chunks where some are not, and the blocks left, gathered
        # over every chunk so that each run of the engine is a whole chunk (the engine's cost per
        # operation is mostly fixed below a few 10**4 pixels): copied again from the sources,
        # NaN as it is (the engine does not mind it). Blocks are cut as rows of block_span
        # texels, twice as fast as out of the tiles' transposed copies.
        if whole_tiles and (rest or pixels):
            bi, ty, tx = (torch.cat(parts) for parts in zip(*whole_tiles))
            if pixels and bi.numel() * tile * tile <= _WHOLE_ALONE_PIXELS:
                # Too few whole tiles to pay for a run of their own: their pixels run alone too.
                pixels.append(_cells((bi, ty, tx), tile))
                whole_tiles = []
            elif rest and (k * k * block_span ** 2 - span ** 2) * bi.numel() <= _WHOLE_AS_BLOCKS_VALUES:
                # Too few whole tiles to pay for a run of their own: their blocks join the others'.
                rest.append(_cells((bi, ty, tx), k))
                whole_tiles = []
        for squares_at, views, side, per_run, untested in ((whole_tiles, tiled, tile, per_chunk, True),
                                                           (rest, blocked, block, blocks_per_chunk, True),
                                                           (tested_blocks, blocked, block, blocks_per_chunk, False)):
            if not squares_at:
                continue
            squares_at = [torch.cat(parts) for parts in zip(*squares_at)]
            pair_test = untested and pays_to_test(squares_at, views, side)
            for first in range(0, squares_at[0].numel(), per_run):
                at = tuple(i[first : first + per_run] for i in squares_at)
                # For the pair test NaN as +inf: a pair with either is no valley, and +inf leaves
                # no NaN in the minima.
                copies = _copies(views, at, nan_as(math.inf) if pair_test else None)
                if pair_test:
                    copies, at = pairs_pass(copies, at, side)
                    if not at[0].numel():
                        continue
                write(run(copies), at, side)
        if pixels:
            bi, py, px = (torch.cat(parts) for parts in zip(*pixels))
            hp, wp = padded[0].shape[1:]
            sums = valley_units_at(padded, (bi * hp + py + reach) * wp + px + reach, pairs, accept, reject,
                                   _PIXEL_CHUNK)
            flat = (bi * units.shape[1] + py) * units.shape[2] + px
            if finish is not None:
                sums = finish(sums, None if factor is None else factor.reshape(-1)[flat])
            units.view(-1)[flat] = sums
    return _image_units(units, blocks_run, size)


def _image_units(units: torch.Tensor, blocks_run: torch.Tensor,
                 size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`valley_units_skipping`'s return: the sums cut to the image's ``size`` and the blocks
    run (B, hb, wb, k, k) in the image's layout (B, hb * k, wb * k)."""
    h, w = size
    if (h, w) != units.shape[1:]:
        units = units[:, :h, :w].contiguous()
    b, hb, wb, k, _ = blocks_run.shape
    return units, blocks_run.permute(0, 1, 3, 2, 4).reshape(b, hb * k, wb * k)


def _pairs_pass(copies: list[torch.Tensor], pairs: ValleyPairs, reach: int, accept: Scalar, side: int,
                first: int = 0, end: int | None = None) -> torch.Tensor:
    """The pixels (side, side, n) of ``copies`` ((side + 2 reach, side + 2 reach, n) each, no
    NaN) that have, in some source, a pair both of whose texels are nearer than the centre by
    more than ``accept``: ``fl(c - max(a, b)) > accept`` (rounding is monotonic), the block
    test's bound with each pair's own texels instead of its quads' least."""
    passed = None
    texel_pairs = distinct_pairs(pairs)[0][first:end]
    for src in copies:
        least = _least_of_maxima(src, src[0:side, 0:side], reach, texel_pairs)
        p = (src[reach : reach + side, reach : reach + side] - least) > accept
        passed = p if passed is None else passed.logical_or_(p)
    return passed


def _least_of_maxima(src: torch.Tensor, corner: torch.Tensor, reach: int,
                     pairs: Sequence[tuple[tuple[int, int], tuple[int, int]]]) -> torch.Tensor:
    """The least over ``pairs`` of offsets ((dx, dy), (dx, dy)) from the centre of the larger of
    their two windows of ``src`` (rows and columns its first two dimensions); ``corner`` is the
    window at offset (-reach, -reach), a view of ``src`` (it gives the windows' shape and row step)."""
    rs, cs = src.stride(0), src.stride(1)

    def offset(dx: int, dy: int) -> int:
        return (reach + dy) * rs + (reach + dx) * cs

    ends = [offset(*xy) for pair in pairs for xy in pair]
    windows = shifted_views(corner, max(ends) + 1)
    least = scratch = None
    for a, b in pairs:
        if least is None:
            least = torch.maximum(windows[offset(*a)], windows[offset(*b)])
            scratch = torch.empty_like(least)
        else:
            torch.minimum(least, torch.maximum(windows[offset(*a)], windows[offset(*b)], out=scratch), out=least)
    return least


def _last_of(x: torch.Tensor, pick: torch.Tensor) -> torch.Tensor:
    """``x[..., pick]`` (``pick`` indices or a bool mask over the last dimension) as a new tensor,
    by one ``index_select`` over ``x`` seen as two dimensions where indexing walks the leading
    ones element by element. On session 32's CPU (2026-12-24, `scripts/skip_ratio.py ... --ab` of
    the two ways, a switch since removed, median of 9): the spheres at 0.2 a tile at 1920x1080,
    whose pair test keeps 70% of 6667 blocks, 70.2 -> 67.9 ms; the other scenes within the runs'
    spread."""
    if pick.dtype == torch.bool:
        pick = pick.nonzero()[:, 0]
    if not x.is_contiguous():
        return x[..., pick]
    return torch.index_select(x.view(-1, x.shape[-1]), 1, pick).view(*x.shape[:-1], pick.numel())


def _blocks_of(pixels: torch.Tensor, k: int, block: int) -> torch.Tensor:
    """The blocks (k, k, n) with a pixel of ``pixels`` (k block, k block, n)."""
    return pixels.view(k, block, k, block, -1).any(3).any(1)


def _copies(views: Sequence[torch.Tensor], at: tuple[torch.Tensor, ...],
            nan: float | None = None, too_near: tuple[int, int, Scalar] | None = None) -> list[torch.Tensor]:
    """Copies (span, span, n) of the squares ``at`` (batch, row, column) of each of ``views``
    (:func:`_tile_aprons`), squares innermost, NaN as ``nan`` if given (infinities kept), and
    with ``too_near = (reach, side, reject)`` the texels too near every centre of their square
    as +inf (:func:`_too_near_as_inf`).

    The squares are gathered square by square and then turned squares innermost; a copy of
    more than twice ``_COPY_PIECE_VALUES`` values does both a piece of that many at a time,
    which keeps the turn's reads and writes in cache."""
    n = at[0].numel()
    area = views[0].shape[-1] * views[0].shape[-2]

    def gathered(v: torch.Tensor, at: tuple[torch.Tensor, ...]) -> torch.Tensor:  # (n, span, span)
        # Before the turn, while each square is contiguous: picking some squares is cheap.
        squares = v[at]
        return squares if too_near is None else _too_near_as_inf(squares, *too_near)

    if n * area <= 2 * _COPY_PIECE_VALUES:
        copies = [gathered(v, at).permute(1, 2, 0).contiguous() for v in views]
    else:
        step = max(1, _COPY_PIECE_VALUES // area)
        copies = [v.new_empty((*v.shape[-2:], n)) for v in views]
        for first in range(0, n, step):
            piece = tuple(i[first : first + step] for i in at)
            for v, c in zip(views, copies):
                c[..., first : first + step].copy_(gathered(v, piece).permute(1, 2, 0))
    if nan is not None:
        for c in copies:
            c.nan_to_num_(nan=nan, posinf=math.inf, neginf=-math.inf)
    return copies


@functools.lru_cache(maxsize=64)
def _quad_pairs(pairs: ValleyPairs) -> tuple[tuple[tuple[int, int], tuple[int, int]], ...]:
    """The gather locations' (main quad, twin quad) offsets, each once, in either order: the
    block test's bound is symmetric in the two quads, and at small kernel scales several
    locations read the same quads (at 256x256, 14 of the 20)."""
    quads = zip(pairs.main_quads, pairs.twin_quads)
    return tuple(dict.fromkeys((min(a, b), max(a, b)) for a, b in quads))


def _cells(at: tuple[torch.Tensor, ...], count: int) -> tuple[torch.Tensor, ...]:
    """The cells (batch, row, column) of the squares ``at`` (batch, row, column) of ``count``
    cells a side (a tile's blocks or pixels), square by square, row by row."""
    bi, sy, sx = at
    cy, cx = (i.flatten() for i in torch.meshgrid(torch.arange(count, device=bi.device),
                                                 torch.arange(count, device=bi.device), indexing="ij"))
    return (bi.repeat_interleave(count * count), (sy[:, None] * count + cy).flatten(),
            (sx[:, None] * count + cx).flatten())


def _blocks_test(texels: list[torch.Tensor], pairs: ValleyPairs, reach: int, accept: Scalar,
                 accepted: torch.Tensor | None, tile: int, block: int, whole_from: int,
                 top_rows_first: bool = True) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """:func:`valley_units_skipping`'s block test on (span, span, n) tile copies without NaN:
    the blocks (block row, block column, n) that can hold a valley, all of a tile's where
    ``whole_from`` of them can (it then runs whole); and the pixels that pass (tile, tile, m) of
    the tiles ``tested`` (m,) (None: all n), which hold every tile that does not run whole (both
    None where the top rows settle every tile).

    With ``top_rows_first``, the test looks at each block's top row first, with the pair test's
    bound on the pairs of the first ``_TOP_ROW_LOCATIONS`` gather locations (:func:`_top_rows_pass`):
    a pass there is a pass, and a tile with passes in ``whole_from`` blocks is settled whatever
    its other rows hold; on noise, where nearly every pixel passes, that is an eighth of the rows
    on a tenth of the pairs, and no quads' minima. The other tiles get the whole test."""
    k = tile // block

    def test(select: torch.Tensor | None) -> torch.Tensor:
        aprons = texels if select is None else [_last_of(t, select) for t in texels]
        return _pixels_pass(aprons, [_quad_minima(t) for t in aprons], pairs, reach, accept,
                            accepted if accepted is None or select is None else _last_of(accepted, select),
                            (tile, tile))

    if not top_rows_first:
        near = test(None)
        return _blocks_of(near, k, block), near, None
    found = _top_rows_pass(texels, pairs, reach, accept, accepted, (tile, tile), block)
    found = found.view(k, k, block, -1).any(2)  # (block row, block column, n)
    settled = found.sum((0, 1)) >= whole_from
    rest = (~settled).nonzero()[:, 0]
    found[:, :, settled] = True
    if not rest.numel():
        return found, None, None
    # The whole test where the top rows leave it open; on all the tiles when that is most of
    # them (no copies of the tiles to test).
    select = None if 2 * rest.numel() > found.shape[-1] else rest
    near = test(select)
    blocks = _blocks_of(near, k, block)
    found[..., rest] = blocks[..., rest] if select is None else blocks
    return found, near, select


def _pixels_pass(aprons: list[torch.Tensor], quad_min: list[torch.Tensor], pairs: ValleyPairs, reach: int,
                 accept: Scalar, accepted: torch.Tensor | None, size: tuple[int, int]) -> torch.Tensor:
    """The block test's pixels that pass (:func:`_near_test`) in one of the sources' ``aprons``
    (their :func:`_quad_minima` beside), and that the early-rejection test accepts where
    ``accepted`` (``size``, ...) is given."""
    near = None
    for a, q in zip(aprons, quad_min):
        passed = _near_test(a, q, pairs, reach, accept, size)
        near = passed if near is None else near.logical_or_(passed)
    if accepted is not None:
        near &= accepted
    return near


def _top_rows_pass(aprons: list[torch.Tensor], pairs: ValleyPairs, reach: int, accept: Scalar,
                   accepted: torch.Tensor | None, size: tuple[int, int], step: int) -> torch.Tensor:
    """The block test's first look (:func:`_blocks_test`): the pixels of every ``step``-th row
    of ``aprons`` ((rows + 2 reach, columns + 2 reach, ...) each, NaN as -inf or none, ``size =
    (rows, columns)``) that pass the pair test's bound (:func:`_pairs_pass`) on the pairs of the
    first ``_TOP_ROW_LOCATIONS`` gather locations in some source, and that the early-rejection
    test accepts where ``accepted`` is given. A pixel that passes a pair's bound passes its
    quads' (each texel is at least its quad's least), so this passes no pixel the block test
    would not; read from the texels, it needs no quads' minima. NaN as -inf passes any bound:
    more passes, never fewer."""
    rows, cols = size
    texel_pairs = _top_row_pairs(pairs)
    near = None
    for a in aprons:
        least = _least_of_maxima(a, a[0:rows:step, 0:cols], reach, texel_pairs)
        passed = (a[reach : reach + rows : step, reach : reach + cols] - least) > accept
        near = passed if near is None else near.logical_or_(passed)
    if accepted is not None:
        near &= accepted[::step]
    return near


@functools.lru_cache(maxsize=64)
def _top_row_pairs(pairs: ValleyPairs) -> tuple[tuple[tuple[int, int], tuple[int, int]], ...]:
    """:func:`_top_rows_pass`' pairs: those of the first ``_TOP_ROW_LOCATIONS`` gather
    locations, each distinct pair of texels once."""
    first = [(a, b) for a, b, g in zip(pairs.main, pairs.twin, pairs.gather_index) if g < _TOP_ROW_LOCATIONS]
    return tuple(dict.fromkeys((min(a, b), max(a, b)) for a, b in first))


def _dense_strips(active: torch.Tensor, tile: int, pixels: int) -> tuple[torch.Tensor, list[tuple[int, ...]]]:
    """The rows of tiles that :func:`valley_units_skipping` tests on the sources, and their
    strips: bands of rows (:func:`_row_bands`) at least ``_DENSE_ROWS`` of whose tiles are
    active, of at most ``pixels`` pixels or one row, and of at least
    ``_STRIP_PIXELS``. Returns the rows (B, hb) and the strips as (batch, first row, end row,
    first column, end column), in tiles."""
    strips = _row_bands(active, tile * tile, pixels, lambda area, count: count >= _DENSE_ROWS * area)
    # A small strip costs the test's fixed cost per operation for little work: its tiles go with
    # the copies, which gather every tile of a chunk into each operation.
    strips = [s for s in strips if (s[2] - s[1]) * (s[4] - s[3]) * tile * tile >= _STRIP_PIXELS]
    dense = torch.zeros(active.shape[:2], dtype=torch.bool)
    for bi, y0, y1, _, _ in strips:
        dense[bi, y0:y1] = True
    return dense.to(active.device), strips


def _row_bands(active: torch.Tensor, tile_pixels: int, pixels: int,
               dense: Callable[[int, int], bool]) -> list[tuple[int, ...]]:
    """Bands of consecutive rows of tiles of one image, each spanning the columns of its rows'
    active tiles (so it holds every active tile of its rows), as (batch, first row, end row,
    first column, end column) in tiles. A row joins the band above it where the joined band is
    ``dense(tiles, active tiles)`` and of at most ``pixels`` pixels (a tile is ``tile_pixels``);
    the bands returned are those that are dense."""
    rows = active.cpu()
    columns = torch.arange(active.shape[2])
    first = torch.where(rows, columns, active.shape[2]).amin(2).tolist()
    last = torch.where(rows, columns, -1).amax(2).tolist()
    count = rows.sum(2).tolist()
    bands: list[tuple[int, ...]] = []  # with their active tiles last
    for bi in range(active.shape[0]):
        for ty in range(active.shape[1]):
            n, x0, x1 = count[bi][ty], first[bi][ty], last[bi][ty] + 1
            if not n:
                continue
            if bands and bands[-1][0] == bi and bands[-1][2] == ty:
                _, y0, _, s0, s1, m = bands[-1]
                u0, u1 = min(s0, x0), max(s1, x1)
                area = (ty + 1 - y0) * (u1 - u0)
                if dense(area, m + n) and area * tile_pixels <= pixels:
                    bands[-1] = (bi, y0, ty + 1, u0, u1, m + n)
                    continue
            bands.append((bi, ty, ty + 1, x0, x1, n))
    return [band[:5] for band in bands if dense((band[2] - band[1]) * (band[4] - band[3]), band[5])]


def _whole_tile_from(reach: int, tile: int, block: int) -> int:
    """How many of a tile's active blocks make it run whole (:func:`valley_units_skipping`)."""

    def cost(side: int) -> float:  # in pixels of the pair loop; an apron value copied costs 1/50 of one
        return side * side + (side + 2 * reach) ** 2 / 50

    return math.ceil(cost(tile) / cost(block) - 1e-9)


def _too_near_as_inf(squares: torch.Tensor, reach: int, side: int, reject: Scalar) -> torch.Tensor:
    """``squares`` (n, side + 2 reach, side + 2 reach), each texel that is too near every centre
    of its square to pair up with any, ``fl(min(c) - a) >= reject``, made +inf (in place). A
    square with a NaN texel, centre or apron, is left as it is (its minima are NaN, which passes
    no comparison): fewer texels made +inf, never a wrong one."""
    least = squares[:, reach : reach + side, reach : reach + side].amin((1, 2))
    some = (least - squares.amin((1, 2))) >= reject  # the squares with such a texel
    count = int(some.sum())
    # Most squares: one pass over all; else only theirs (whole squares, contiguous here, so
    # cheap to pick out: the reason this runs before the copies are turned squares innermost).
    if 2 * count >= some.numel():
        squares.masked_fill_((least[:, None, None] - squares) >= reject, math.inf)
    elif count:
        j = some.nonzero()[:, 0]
        part = squares[j]
        squares[j] = part.masked_fill_((least[j, None, None] - part) >= reject, math.inf)
    return squares


def _quad_minima(aprons: torch.Tensor) -> torch.Tensor:
    """Each quad's least texel, at its top-left texel, of (span, span, N) aprons: a 2x2
    minimum in two passes, (span - 1, span - 1, N)."""
    rows = torch.minimum(aprons[:, :-1], aprons[:, 1:])
    return torch.minimum(rows[:-1], rows[1:])


def _near_test(aprons: torch.Tensor, quad_min: torch.Tensor, pairs: ValleyPairs, reach: int, accept: Scalar,
               size: tuple[int, int]) -> torch.Tensor:
    """:func:`_blocks_test`'s pixel test on (rows + 2 reach, columns + 2 reach, ...) aprons
    without NaN (tiles innermost, or one strip of an image), ``size = (rows, columns)``, and their
    :func:`_quad_minima`, over every gather location; returns (rows, columns, ...) bool."""
    rows, cols = size
    located = _quad_pairs(pairs)
    # Where a location's main and twin quads share their rows, as where the pattern's y offset
    # is -0.5 texel (floor(o + 0.5) = floor(-o - 0.5); its x offsets are never negative), both
    # quads' minima lie in the row nearer the viewer, and along a slope across those rows they
    # pass with the centre between them: on the built-in scene at 384x384 (kernel scale 0.5 on
    # y) they passed 0.55 of the pixels. Their texels pair up row by row (main row dy with twin
    # row 1 - dy), so the minima of each row's two texels, paired so, bound them there instead
    # (0.05 passed).
    quads = [(m, t) for m, t in located if m[1] != t[1]]
    least = _least_of_maxima(quad_min, quad_min[0:rows, 0:cols], reach, quads) if quads else None
    row_min = None  # each texel's minimum with its right neighbour, made where needed

    def row_pair(dx: int, dy: int) -> torch.Tensor:
        return row_min[reach + dy : reach + dy + rows, reach + dx : reach + dx + cols]

    for (mx, my), (tx, ty) in located:
        if my != ty:
            continue
        row_min = torch.minimum(aprons[:, :-1], aprons[:, 1:]) if row_min is None else row_min
        bound = torch.minimum(torch.maximum(row_pair(mx, my), row_pair(tx, ty + 1)),
                              torch.maximum(row_pair(mx, my + 1), row_pair(tx, ty)))
        least = bound if least is None else torch.minimum(least, bound)
    centre = aprons[reach : reach + rows, reach : reach + cols]
    return (centre - least) > accept


def tiles_with_blocks(blocks: torch.Tensor, tile: int = TILE_SIZE, block: int = BLOCK_SIZE) -> torch.Tensor:
    """The tiles (B, hb, wb) that hold a block of ``blocks`` (:func:`valley_units_skipping`)."""
    b, hk, wk = blocks.shape
    k = tile // block
    return blocks.view(b, hk // k, k, wk // k, k).any(4).any(2)
