"""The Triton kernels' source (``@triton.jit``), imported only when a kernel is first needed: CPU-only
installs never import Triton. The launches, plans and notes are in ``triton_kernels.py``.

Each operator runs whole in its kernels: depth in, AO out (``hdao_sources``, then ``hdao_rows`` or
the v2 ``hdao_ao``); uvz in, visibility out (``pcf_bounds`` for skipping, ``pcf_fused``). Every
float32 operation the torch engines perform is performed here in the same order, with fp
contraction off, IEEE division and NaN-propagating min/max.
"""

import triton
import triton.language as tl
try:  # griddepcontrol (Triton 3.3 and later), for programmatic dependent launch
    from triton.language.extra.cuda import gdc_launch_dependents, gdc_wait

    HAS_GDC = True
except ImportError:
    HAS_GDC = False


@triton.jit
def _dependent_launch(PDL: tl.constexpr):
    # Programmatic dependent launch (PDL: the launch also sets launch_pdl): this kernel may be
    # started while the one before it in the stream finishes, so it waits for that one, and for
    # its writes, before any read or write of its own; then it lets the next kernel start the
    # same way. Every kernel launched so calls this first, so none touches memory early. (PDL is
    # set only where this Triton has griddepcontrol: triton_kernels._pdl_capable.)
    if PDL:
        gdc_wait()
        gdc_launch_dependents()


@triton.jit
def _grid_tile():
    # A program's tile on a grid of (tile column, tile row, image), and its number as a grid of one
    # dimension would give it (images outermost, then rows): hdao_rows' and pcf_fused's tiles.
    tile_x, tile_y, b = tl.program_id(0), tl.program_id(1), tl.program_id(2)
    return tile_x, tile_y, b, (b * tl.num_programs(1) + tile_y) * tl.num_programs(0) + tile_x


@triton.jit(do_not_specialize=["write_bounds"])
def hdao_sources(depth_ptr, normal_ptr, consts_ptr, out_ptr, H, W, HP, plane, copy_stride, source_stride,
                 sd_b, sd_y, sd_x, sn_b, sn_c, sn_y, sn_x, normal_scale, near_far, span, near,
                 bounds_offset, bounds_source, write_bounds, factor_offset, accept_angle, packed_offset,
                 quads_offset,
                 WP: tl.constexpr, R: tl.constexpr, V: tl.constexpr, CONVENTION: tl.constexpr,
                 SOURCES: tl.constexpr, PER_BATCH: tl.constexpr, BY: tl.constexpr, BX: tl.constexpr,
                 KEYS: tl.constexpr = False, NSY: tl.constexpr = 1, NSX: tl.constexpr = 1,
                 SHIFT: tl.constexpr = 0, FACTORS: tl.constexpr = False, REJECT_PAIRS: tl.constexpr = None,
                 QSCALE: tl.constexpr = 0.0, RB: tl.constexpr = 8, QUAD_MINIMA: tl.constexpr = False,
                 PDL: tl.constexpr = False, FACTOR_STRIDES: tl.constexpr = None, REJECT_REACH: tl.constexpr = 0):
    # Camera Z (and z + n.z * normal_scale) of the edge-padded map, in V copies: copy k holds
    # the padded map shifted left by k texels, so every texel offset of the pattern is an
    # aligned vector load from one of them. KEYS: stored as their order keys (_key), the row
    # kernel's integer valley test. write_bounds: also the least and greatest non-NaN value of
    # every 8 x 8 block of the padded map (_write_bounds), from which hdao_rows' tile test reads
    # a superset of each tile's apron instead of the apron itself. The programs (and the blocks)
    # start SHIFT texels before the map, so that a block boundary falls where every tile's
    # centre starts (padded row and column y0 + R): a tile's centre is whole blocks. FACTORS:
    # also the early-rejection factor of every pixel (padded position y + R, x + R), which
    # hdao_rows then loads instead of computing it twice from 24 normal components. QSCALE (the
    # reduced test's 2**k, 0 for the exact one): also each texel's quantised key with the one
    # below it, as two 16-bit lanes of a word (_packed_keys), at packed_offset; the block
    # bounds are then those of the values the keys quantise (_quantised).
    # A program's BY (= 8) rows go RB at a time, the blocks' bounds gathered over them texel by
    # texel (_gather_bounds) and reduced over each block's 8 columns at the end: with RB = 1 the
    # reduction never crosses a warp (no shared memory, no barrier) and a thread holds one texel
    # a row rather than eight (the H100's Triton 3.6 gave the one-pass form with normals 188
    # registers; TRITON_NOTES.md).
    # FACTOR_STRIDES (with FACTORS; normals whose columns are contiguous): the normals' channel and
    # row strides as constants, and REJECT_REACH the rejection pairs' largest offset. A program
    # whose pixels' rejection texels all lie inside the image then reads them without clamps, at
    # constant offsets from three row pointers (_rejection_inside): the clamped addresses are
    # those, so the factors are the same bits.
    # QUAD_MINIMA (compiled in with skipping only): also, at quads_offset, the least key of every
    # 2 x 2 quad of the padded map (the texel and those right of and below it; NaN left out,
    # _quad_minimum), from which hdao_rows bounds each pixel's pairs before it runs them
    # (_quads_may_hold_valley). With RB = 1 the row below is carried to the next row, where it is
    # the row itself (CARRY): two texels' camera Z a texel (below, below right) and the row right
    # of the first, instead of the row's own and three more. Depth only: on the H200 (session 30,
    # scripts/tree_ab.py) it took hdao_sources from 17.0 to 14.1 us, but with normals from 52.1
    # to 53.6-54.0. Session 34 carried the normals too (4703938, reverted): 10% fewer instructions
    # issued, no faster (H200: 52.0-52.3 -> 53.1-53.2 us, Nsight Compute 59.7 either way); the
    # kernel with normals waits on its 28-32 loads a texel (L1TEX scoreboard stalls, 7.5 -> 9.3 of
    # 12.7 -> 14.2 cycles an instruction), not on issue; the carry leaves fewer loads in flight.
    CARRY: tl.constexpr = QUAD_MINIMA and RB == 1 and V == 1 and SOURCES == 1
    _dependent_launch(PDL)
    b = tl.program_id(2)
    px = tl.program_id(0) * BX + tl.arange(0, BX)[None, :] - SHIFT
    if PER_BATCH:  # near/far given per batch element: the (B, 3) constants
        near_far = tl.load(consts_ptr + 3 * b)
        span = tl.load(consts_ptr + 3 * b + 1)
        near = tl.load(consts_ptr + 3 * b + 2)
    least, greatest = _bound_sentinels(KEYS)
    bound_type = tl.int32 if KEYS else tl.float32
    lo = tl.full((BX,), least, bound_type)  # the bounds of the first source, then of the second
    hi = tl.full((BX,), greatest, bound_type)
    lo_n = tl.full((BX,), least, bound_type)
    hi_n = tl.full((BX,), greatest, bound_type)
    bounds = out_ptr + bounds_offset + b * (2 * NSY * NSX)  # only copy 0 writes them
    if FACTOR_STRIDES is not None:  # the program's pixels are image rows y0 .. y0 + BY - 1, columns x0 ..
        y0 = tl.program_id(1) * BY - SHIFT - R
        x0 = tl.program_id(0) * BX - SHIFT - R
        inside = (y0 >= REJECT_REACH) & (y0 + BY - 1 + REJECT_REACH < H) & (x0 >= REJECT_REACH) \
            & (x0 + BX - 1 + REJECT_REACH < W)
    db = depth_ptr + b * sd_b
    n_z = normal_ptr + b * sn_b + 2 * sn_c
    if CARRY:  # the first row and the row right of it
        py = tl.program_id(1) * BY + tl.arange(0, RB)[:, None] - SHIFT
        z_c = _padded_z(db, py, px, H, W, sd_y, sd_x, R, near_far, span, near, CONVENTION)
        z_cr = _padded_z(db, py, px + 1, H, W, sd_y, sd_x, R, near_far, span, near, CONVENTION)
    for r0 in range(0, BY, RB):
        py = tl.program_id(1) * BY + r0 + tl.arange(0, RB)[:, None] - SHIFT
        m = (py >= 0) & (py < HP) & (px >= 0) & (px < WP)
        y = tl.minimum(tl.maximum(py - R, 0), H - 1)  # clamp-to-edge addressing
        for k in tl.static_range(V):
            x = tl.minimum(tl.maximum(px - R + k, 0), W - 1)
            if CARRY:  # (the same address and operations as below: the same bits)
                z = z_c
            else:
                d = tl.load(db + y * sd_y + x * sd_x).to(tl.float32)
                z = _camera_z(d, near_far, span, near, CONVENTION)
            dst = out_ptr + b * plane + k * copy_stride + py * WP + px
            tl.store(dst, _stored(z, KEYS), mask=m)
            if QSCALE != 0.0:  # (the row kernels read one copy: V is 1)
                y1 = tl.minimum(tl.maximum(py + 1 - R, 0), H - 1)
                d1 = tl.load(depth_ptr + b * sd_b + y1 * sd_y + x * sd_x).to(tl.float32)
                z1 = _camera_z(d1, near_far, span, near, CONVENTION)
                packed = out_ptr + packed_offset + b * plane + py * WP + px
                tl.store(packed, _packed_keys(z, z1, QSCALE), mask=m)
            if k == 0:
                lo, hi = _gather_bounds(lo, hi, _quantised(z, QSCALE), m, KEYS)
                if FACTORS:
                    if FACTOR_STRIDES is not None:
                        if inside:
                            f = _rejection_inside(normal_ptr + b * sn_b, py - R, px - R, accept_angle, REJECT_PAIRS,
                                                  FACTOR_STRIDES)
                        else:
                            f = _rejection(normal_ptr + b * sn_b, py - R, px - R, H, W, sn_c, sn_y, sn_x,
                                           accept_angle, REJECT_PAIRS)
                    else:
                        f = _rejection(normal_ptr + b * sn_b, py - R, px - R, H, W, sn_c, sn_y, sn_x, accept_angle,
                                       REJECT_PAIRS)
                    tl.store(out_ptr + factor_offset + b * plane + py * WP + px, f, mask=m)
            if SOURCES == 2:
                zn = z + tl.load(n_z + y * sn_y + x * sn_x).to(tl.float32) * normal_scale
                tl.store(dst + source_stride, _stored(zn, KEYS), mask=m)
                if QSCALE != 0.0:
                    nz1 = tl.load(normal_ptr + b * sn_b + 2 * sn_c + y1 * sn_y + x * sn_x).to(tl.float32)
                    tl.store(packed + copy_stride, _packed_keys(zn, z1 + nz1 * normal_scale, QSCALE), mask=m)
                if k == 0:
                    lo_n, hi_n = _gather_bounds(lo_n, hi_n, _quantised(zn, QSCALE), m, KEYS)
            if QUAD_MINIMA:
                if k == 0:
                    # The quad's other three texels, as their own rows and columns store them
                    # (the same clamp-to-edge addressing and operations: the same bits).
                    if CARRY:
                        z_r = z_cr
                    else:
                        z_r = _padded_z(db, py, px + 1, H, W, sd_y, sd_x, R, near_far, span, near, CONVENTION)
                    z_b = _padded_z(db, py + 1, px, H, W, sd_y, sd_x, R, near_far, span, near, CONVENTION)
                    z_br = _padded_z(db, py + 1, px + 1, H, W, sd_y, sd_x, R, near_far, span, near, CONVENTION)
                    quads = out_ptr + quads_offset + b * plane + py * WP + px
                    tl.store(quads, _quad_minimum(z, z_r, z_b, z_br), mask=m)
                    if SOURCES == 2:
                        zn_r = z_r + _padded_texel(n_z, py, px + 1, H, W, sn_y, sn_x, R) * normal_scale
                        zn_b = z_b + _padded_texel(n_z, py + 1, px, H, W, sn_y, sn_x, R) * normal_scale
                        zn_br = z_br + _padded_texel(n_z, py + 1, px + 1, H, W, sn_y, sn_x, R) * normal_scale
                        tl.store(quads + copy_stride, _quad_minimum(zn, zn_r, zn_b, zn_br), mask=m)
                    if CARRY:  # the next row's own texels
                        z_c, z_cr = z_b, z_br
    if write_bounds != 0:
        _write_bounds(bounds, lo, hi, BX, NSY, NSX, KEYS)
        if SOURCES == 2:
            _write_bounds(bounds + bounds_source, lo_n, hi_n, BX, NSY, NSX, KEYS)


@triton.jit
def _padded_texel(ptr, py, px, H, W, s_y, s_x, R: tl.constexpr):
    # The float32 texel of a (H, W) map at padded position (py, px): clamp-to-edge addressing.
    y = tl.minimum(tl.maximum(py - R, 0), H - 1)
    x = tl.minimum(tl.maximum(px - R, 0), W - 1)
    return tl.load(ptr + y * s_y + x * s_x).to(tl.float32)


@triton.jit
def _padded_z(depth_ptr, py, px, H, W, sd_y, sd_x, R: tl.constexpr, near_far, span, near, CONVENTION: tl.constexpr):
    # Camera Z at padded position (py, px) (_padded_texel, _camera_z).
    return _camera_z(_padded_texel(depth_ptr, py, px, H, W, sd_y, sd_x, R), near_far, span, near, CONVENTION)


@triton.jit
def _quad_minimum(z0, z1, z2, z3):
    # The least order key (_key) of four texels, NaN left out (2**31 - 1, above every other key,
    # where all four are NaN), as a float32's bits. A pair's texel in this quad has a key at
    # least this; a NaN texel passes no valley test (its key lies beyond the infinities').
    k01 = tl.minimum(tl.where(z0 == z0, _key(z0), 2147483647), tl.where(z1 == z1, _key(z1), 2147483647))
    k23 = tl.minimum(tl.where(z2 == z2, _key(z2), 2147483647), tl.where(z3 == z3, _key(z3), 2147483647))
    return tl.minimum(k01, k23).to(tl.float32, bitcast=True)


@triton.jit
def _camera_z(d, near_far, span, near, CONVENTION: tl.constexpr):
    # camera_z's operations in its order, each rounded (fp fusion is off): its bits.
    if CONVENTION == 3:
        z = d
    else:
        if CONVENTION == 1:
            t = d
        else:
            t = 1.0 - d
        z = tl.math.div_rn(near_far, near + t * span)
    return z


@triton.jit
def _quantised(z, QSCALE: tl.constexpr):
    # The value a texel's reduced key quantises (torch_hdao.reduced.quantize): z, or 0 where
    # z * 2**k is not below 2**31 in magnitude (NaN and the infinities too). Exact: z as is.
    if QSCALE != 0.0:
        z = tl.where(tl.abs(z * QSCALE) < 2147483648.0, z, 0.0)
    return z


@triton.jit
def _packed_keys(z0, z1, QSCALE: tl.constexpr):
    # The low 16 bits of floor(z * 2**k) of a texel (low lane) and of the texel below it (high
    # lane), as a float32's bits: hdao_rows' packed test reads both pixel rows of a pair at once.
    q0 = tl.floor(_quantised(z0, QSCALE) * QSCALE).to(tl.int32) & 0xFFFF
    q1 = tl.floor(_quantised(z1, QSCALE) * QSCALE).to(tl.int32) & 0xFFFF
    return (q0 | (q1 << 16)).to(tl.float32, bitcast=True)


@triton.jit
def _gather_bounds(lo, hi, z, m, KEYS: tl.constexpr):
    # lo and hi (BX,) lowered and raised to the least and greatest of each column of z (RB, BX),
    # NaN and texels outside the padded map (~m) left out; as keys with KEYS.
    ok = m & (z == z)
    v = _key(z) if KEYS else z
    least, greatest = _bound_sentinels(KEYS)
    lo = tl.minimum(lo, tl.min(tl.where(ok, v, least), axis=0))
    hi = tl.maximum(hi, tl.max(tl.where(ok, v, greatest), axis=0))
    return lo, hi


@triton.jit
def _write_bounds(bounds_ptr, lo, hi, BX: tl.constexpr, NSY: tl.constexpr, NSX: tl.constexpr, KEYS: tl.constexpr):
    # The bounds of this program's BX / 8 blocks of 8 x 8 texels, from their columns' (BX,)
    # (_gather_bounds), at (block row, block column) of the NSY x NSX lows, then of the highs. A
    # block with no value holds the sentinels, which read back as NaN (keys) or +-inf (floats):
    # they make no tile active.
    lo = tl.min(tl.reshape(lo, (BX // 8, 8)), axis=1)
    hi = tl.max(tl.reshape(hi, (BX // 8, 8)), axis=1)
    if KEYS:
        lo = lo.to(tl.float32, bitcast=True)
        hi = hi.to(tl.float32, bitcast=True)
    sx = tl.program_id(0) * (BX // 8) + tl.arange(0, BX // 8)
    dst = bounds_ptr + tl.program_id(1) * NSX + sx
    tl.store(dst, lo, mask=sx < NSX)
    tl.store(dst + NSY * NSX, hi, mask=sx < NSX)


@triton.jit
def _bound_sentinels(KEYS: tl.constexpr):
    # (for a low, for a high) where a block or a mask holds no value: above and below every
    # non-NaN value, as keys (they read back as NaN) or as floats (+-inf).
    if KEYS:
        return 2147483647, -2147483647
    else:
        return float("inf"), float("-inf")


@triton.jit
def _stored(z, KEYS: tl.constexpr):
    # A camera-Z texel as the scratch holds it: the float, or its order key's bits (a move).
    if KEYS:
        z = _key(z).to(tl.float32, bitcast=True)
    return z


@triton.jit
def _loaded(v, KEYS: tl.constexpr):
    # The float back from the scratch (_stored's inverse; exact, NaN payloads included).
    if KEYS:
        v = _unkey(v.to(tl.int32, bitcast=True))
    return v


@triton.jit
def _apron_may_hold_valley(src_ptr, b, plane, source_stride, y0, x0, H, W, accept, reject, WP: tl.constexpr,
                           R: tl.constexpr, SOURCES: tl.constexpr, APRON_BLOCKS: tl.constexpr, T: tl.constexpr,
                           KEYS: tl.constexpr = False):
    # active_tiles' bounds stage on this tile's exact apron: when max(c) - min(a) <= accept or
    # min(c) - max(a) >= reject for every source, every pair's c - a fails (rounding is
    # monotonic) and the sum is exactly 0. NaN forms no valley and is left out.
    ys = y0 + tl.arange(0, T)[:, None]
    xs = x0 + tl.arange(0, T)[None, :]
    inside = (ys < H) & (xs < W)
    hit = b < 0
    for si in tl.static_range(SOURCES):
        base = src_ptr + b * plane + si * source_stride
        c = _loaded(tl.load(base + (ys + R) * WP + (xs + R)), KEYS)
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
                a = _loaded(tl.load(base + ry * WP + rx, mask=m, other=float("nan")), KEYS)
                a_lo = tl.minimum(a_lo, tl.where(a == a, a, float("inf")))
                a_hi = tl.maximum(a_hi, tl.where(a == a, a, float("-inf")))
        hit = hit | ((c_hi - tl.min(a_lo) > accept) & (c_lo - tl.max(a_hi) < reject))
    return hit


@triton.jit
def _bounds_may_hold_valley(bounds_ptr, bounds_source, b, ty, tx, accept, reject, SOURCES: tl.constexpr,
                            T: tl.constexpr, BOUNDS: tl.constexpr, KEYS: tl.constexpr = False,
                            QSCALE: tl.constexpr = 0.0):
    # _apron_may_hold_valley on the 8 x 8 block bounds of hdao_sources. The tile's centre is
    # C x C whole blocks; E = ceil(R / 8) blocks around them hold its apron and a little more.
    # So the lows and highs bound the centre's values exactly (the partial tiles' centres hold
    # edge copies beyond the image too) and the apron's from outside. With c_hi' >= c_hi,
    # a_lo' <= a_lo (and the reverse for the other arm), fl(c_hi' - a_lo') >= fl(c_hi - a_lo)
    # (rounding is monotonic; a NaN or infinity on the superset's side only where the exact
    # sets hold no value that could pass), so a tile this test lets go holds no valley either.
    # BOUNDS: (block rows NSY, block columns NSX, the power-of-two side P >= C + 2E, E, C).
    iy = tl.arange(0, BOUNDS[2])[:, None]
    ix = tl.arange(0, BOUNDS[2])[None, :]
    sy = ty * BOUNDS[4] + iy  # block row ty * C lies E above the tile's centre: the apron's first
    sx = tx * BOUNDS[4] + ix
    span = BOUNDS[4] + 2 * BOUNDS[3]
    apron = (iy < span) & (ix < span) & (sy < BOUNDS[0]) & (sx < BOUNDS[1])
    centre = apron & (iy >= BOUNDS[3]) & (iy < BOUNDS[3] + BOUNDS[4]) & (ix >= BOUNDS[3]) \
        & (ix < BOUNDS[3] + BOUNDS[4])
    hit = b < 0
    for si in tl.static_range(SOURCES):
        p = bounds_ptr + si * bounds_source + b * (2 * BOUNDS[0] * BOUNDS[1]) + sy * BOUNDS[1] + sx
        lo = tl.load(p, mask=apron, other=0.0)
        hi = tl.load(p + BOUNDS[0] * BOUNDS[1], mask=apron, other=0.0)
        if KEYS:
            lo = lo.to(tl.int32, bitcast=True)
            hi = hi.to(tl.int32, bitcast=True)
        least, greatest = _bound_sentinels(KEYS)
        # Reduced as keys (their order is the floats'), then back to floats as the scratch's are.
        c_hi = _loaded(tl.max(tl.where(centre, hi, greatest)).to(tl.float32, bitcast=True), KEYS)
        c_lo = _loaded(tl.min(tl.where(centre, lo, least)).to(tl.float32, bitcast=True), KEYS)
        a_lo = _loaded(tl.min(tl.where(apron, lo, least)).to(tl.float32, bitcast=True), KEYS)
        a_hi = _loaded(tl.max(tl.where(apron, hi, greatest)).to(tl.float32, bitcast=True), KEYS)
        if QSCALE != 0.0:
            hit = hit | _steps_may_hold_valley(c_lo, c_hi, a_lo, a_hi, accept, reject, QSCALE)
        else:
            hit = hit | ((c_hi - a_lo > accept) & (c_lo - a_hi < reject))
    return hit


@triton.jit
def _steps_may_hold_valley(c_lo, c_hi, a_lo, a_hi, accept, reject, QSCALE: tl.constexpr):
    # The reduced test's tile test, on bounds of the centres' values and of the quantised
    # texels' (_quantised). A pixel's steps lo .. hi satisfy lo >= L0 and hi <= H1 below
    # (fl(c - rho) < reject puts rho above c - reject (1 + 2**-23), fl(c - alpha) > accept
    # puts alpha below c - accept (1 - 2**-23); one step of margin each for float64's
    # rounding), a texel's key q lies in [A0, A1], and a pair passes only where
    # q - lo = m 2**16 + j with 0 <= j <= hi - lo: some multiple of 2**16 lies in
    # [A0 - H1, A1 - L0]. Bounds that hold no value (+-inf sentinels) pass nothing.
    h1 = tl.floor((tl.cast(c_hi, tl.float64) - tl.cast(accept, tl.float64) * (1.0 - 2.0**-23)) * QSCALE) + 1.0
    l0 = tl.floor((tl.cast(c_lo, tl.float64) - tl.cast(reject, tl.float64) * (1.0 + 2.0**-23)) * QSCALE) - 1.0
    a0 = tl.floor(tl.cast(a_lo, tl.float64) * QSCALE)
    a1 = tl.floor(tl.cast(a_hi, tl.float64) * QSCALE)
    return (a1 - l0 >= a0 - h1) & (tl.floor((a1 - l0) / 65536.0) * 65536.0 >= a0 - h1)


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
        factor = _rejection(normal_ptr + b * sn_b, ys, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS)
        if SKIP:  # the kernel runs only where f > 0.5: a tile with no such pixel is done
            go = tl.max((inside & (factor > 0.5)).to(tl.int32)) > 0
    if SKIP:
        go = go & _apron_may_hold_valley(src_ptr, b, plane, source_stride, y0, x0, H, W, accept, reject, WP, R,
                                         SOURCES, APRON_BLOCKS, T)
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
                    units = _fence(units)
    _finish(units, factor, out_ptr, b, ys, xs, H, W, so_b, so_y, so_x, norm, intensity, REJECT)
    tl.store(flag_ptr + tile, go.to(tl.int8))


@triton.jit
def _key(x):
    # float32 -> int32 with the floats' order (-0 just below +0); NaNs lie beyond +-inf.
    bits = x.to(tl.int32, bitcast=True)
    return tl.where(bits < 0, bits ^ 0x7FFFFFFF, bits)


@triton.jit
def _unkey(k):
    return tl.where(k < 0, k ^ 0x7FFFFFFF, k).to(tl.float32, bitcast=True)


@triton.jit
def _thresholds(c, accept, reject, accept_hi, accept_lo, reject_hi, reject_lo):
    # fl(c - a) falls as a grows (rounding is monotonic), so "fl(c - a) > accept" holds exactly
    # for a <= alpha and "fl(c - a) < reject" exactly for a >= rho. Candidates come from the
    # exact float64 crossings c - m (m: the midpoint where rounding crosses the radius, given
    # as two float32 halves); alpha and rho are then proved with the float32 test itself on
    # the candidate and its neighbours. `ok` is False where that proof failed (the search
    # below then decides): the thresholds are exact either way.
    c64 = c.to(tl.float64)
    ka = _key((c64 - (tl.cast(accept_hi, tl.float64) + tl.cast(accept_lo, tl.float64))).to(tl.float32))
    kr = _key((c64 - (tl.cast(reject_hi, tl.float64) + tl.cast(reject_lo, tl.float64))).to(tl.float32))
    a_m, a_0, a_p = _unkey(ka - 1), _unkey(ka), _unkey(ka + 1)
    r_m, r_0, r_p = _unkey(kr - 1), _unkey(kr), _unkey(kr + 1)
    alpha = tl.where(c - a_0 > accept, a_0, a_m)
    rho = tl.where(c - r_0 < reject, r_0, r_p)
    ok = (c - a_m > accept) & ~(c - a_p > accept) & ~(c - r_m < reject) & (c - r_p < reject)
    nan = c != c  # no a passes either test
    return tl.where(nan, c, alpha), tl.where(nan, c, rho), ok | nan


@triton.jit
def _search(c, alpha, rho, ok, accept, reject, steps):
    # Bisection over the ordered keys of every non-NaN float32 (`steps` = 33), for the pixels
    # whose candidates failed: the largest a with fl(c - a) > accept, the smallest with
    # fl(c - a) < reject, NaN where there is none. `steps` is a run-time value so that this
    # rare path stays a loop (unrolled, it slowed the compile).
    k_lo = tl.full(c.shape, -2139095042, tl.int64)  # key(-inf) - 1
    k_hi = tl.full(c.shape, 2139095041, tl.int64)  # key(+inf) + 1
    a_lo, a_hi, r_lo, r_hi = k_lo, k_hi, k_lo, k_hi
    for _ in range(steps):
        a_mid = (a_lo + a_hi) >> 1
        r_mid = (r_lo + r_hi) >> 1
        pa = c - _unkey(a_mid.to(tl.int32)) > accept
        pr = c - _unkey(r_mid.to(tl.int32)) < reject
        a_lo = tl.where(pa, a_mid, a_lo)
        a_hi = tl.where(pa, a_hi, a_mid)
        r_hi = tl.where(pr, r_mid, r_hi)
        r_lo = tl.where(pr, r_lo, r_mid)
    found_a = tl.where(a_lo == k_lo, float("nan"), _unkey(a_lo.to(tl.int32)))
    found_r = tl.where(r_hi == k_hi, float("nan"), _unkey(r_hi.to(tl.int32)))
    return tl.where(ok, alpha, found_a), tl.where(ok, rho, found_r)


@triton.jit
def _valley(units, a, b, alpha, rho, weight: tl.constexpr, ASM: tl.constexpr):
    # fl(c - a) and fl(c - b) both in (accept, reject)  <=>  max(a, b) <= alpha and
    # min(a, b) >= rho; NaN propagates through min/max and fails both (as torch's does).
    if ASM:  # five instructions: FMNMX.NAN x2, FSETP, FSET.AND (1.0 or 0.0), FFMA (exact: w or 0 added)
        w = tl.full(a.shape, weight, tl.float32)
        units = tl.inline_asm_elementwise(
            "{ .reg .pred p; .reg .f32 hi, lo, v; max.NaN.f32 hi, $2, $3; min.NaN.f32 lo, $2, $3; "
            "setp.ge.f32 p, lo, $5; set.le.and.f32.f32 v, hi, $4, p; fma.rn.f32 $0, v, $6, $1; }",
            "=r,r,r,r,r,r,r", [units, a, b, alpha, rho, w], dtype=tl.float32, is_pure=True, pack=1)
    else:
        ok = (tl.maximum(a, b, propagate_nan=tl.PropagateNan.ALL) <= alpha) \
            & (tl.minimum(a, b, propagate_nan=tl.PropagateNan.ALL) >= rho)
        units = units + tl.where(ok, weight, 0.0)
    return units


@triton.jit
def _key_interval(alpha, rho):
    # The texels that pass both thresholds, rho <= a <= alpha, are the keys kr .. ka: returned as
    # (-kr, count) for the unsigned test (key(a) - kr) < count. count is 0 where there is none
    # (NaN thresholds, or rho > alpha), so no texel passes, NaN texels included (their keys lie
    # beyond those of +-inf). Both zeros pass or neither: c - (-0) is c - (+0), and alpha and rho
    # are the extreme keys that pass. ka - kr + 1 is at most 2**32 - 2**24 + 2: an unsigned int32.
    ka, kr, some = _key_range(alpha, rho)
    return -kr, tl.where(some, ka - kr + 1, 0)


@triton.jit
def _key_range(alpha, rho):
    # (key(alpha), key(rho), whether some texel passes both thresholds: neither is NaN and
    # rho <= alpha), for _key_interval and _may_pass.
    ka = _key(alpha)
    kr = _key(rho)
    return ka, kr, (alpha == alpha) & (rho == rho) & (ka >= kr)


@triton.jit
def _valley_keys(units, a, b, nkr, count, one, weight: tl.constexpr, ASM: tl.constexpr,
                 ADDMAX: tl.constexpr = False):
    # _valley on order keys: both texels in [kr, ka] <=> max.u32(a - kr, b - kr) < count. The
    # float test's 4 ALU-pipe instructions (FMNMX x2, FSETP, FSET) become 2 (IMNMX, ISETP) and
    # two subtractions written as multiply-adds by a run-time 1 (`one`), which ptxas cannot fold
    # into IADD3 (ALU pipe) and so issues as IMAD, on the FMA pipe; the add is predicated.
    # ADDMAX: the twin's subtraction a plain add, which ptxas fuses with the max into one
    # VIADDMNMX.U32 (sm_90): IMAD, VIADDMNMX, ISETP and the add, four instructions instead of five.
    # units + w is fma(1.0, w, units) rounded once: the float test's sums, bit for bit.
    if ASM:
        w = tl.full(a.shape, weight, tl.float32)
        if ADDMAX:
            units = tl.inline_asm_elementwise(
                "{ .reg .pred p; .reg .u32 da, db; mad.lo.u32 da, $2, $6, $4; add.u32 db, $3, $4; "
                "max.u32 da, da, db; setp.lt.u32 p, da, $5; mov.b32 $0, $1; @p add.f32 $0, $1, $7; }",
                "=r,r,r,r,r,r,r,r", [units, a, b, nkr, count, one, w], dtype=tl.float32, is_pure=True, pack=1)
        else:
            units = tl.inline_asm_elementwise(
                "{ .reg .pred p; .reg .u32 da, db; mad.lo.u32 da, $2, $6, $4; mad.lo.u32 db, $3, $6, $4; "
                "max.u32 da, da, db; setp.lt.u32 p, da, $5; mov.b32 $0, $1; @p add.f32 $0, $1, $7; }",
                "=r,r,r,r,r,r,r,r", [units, a, b, nkr, count, one, w], dtype=tl.float32, is_pure=True, pack=1)
    else:
        da = (a * one + nkr).to(tl.uint32, bitcast=True)
        db = (b * one + nkr).to(tl.uint32, bitcast=True)
        units = units + tl.where(tl.maximum(da, db) < count.to(tl.uint32, bitcast=True), weight, 0.0)
    return units


@triton.jit
def _packed_interval(alpha0, rho0, c0, alpha1, rho1, c1, QSCALE: tl.constexpr):
    # Two pixel rows' intervals of steps for the reduced test (torch_hdao.reduced.intervals), as
    # 16-bit lanes: (-lo mod 2**16, count), row 0 in the low lane. count is 0 where no texel
    # can pass, and at most 0x7BFF: below it the float16 patterns are ordered as integers.
    n0, k0 = _steps_interval(alpha0, rho0, c0, QSCALE)
    n1, k1 = _steps_interval(alpha1, rho1, c1, QSCALE)
    return n0 | (n1 << 16), k0 | (k1 << 16)


@triton.jit
def _steps_interval(alpha, rho, c, QSCALE: tl.constexpr):
    # (The centre itself must quantise too: then the block bounds, of quantised values, hold it.)
    sa = alpha * QSCALE
    sr = rho * QSCALE
    ok = (alpha == alpha) & (rho == rho) & (alpha >= rho) & (tl.abs(sa) < 2147483648.0) \
        & (tl.abs(sr) < 2147483648.0) & (tl.abs(c * QSCALE) < 2147483648.0)
    hi = tl.floor(tl.where(ok, sa, 0.0)).to(tl.int32)
    lo = tl.floor(tl.where(ok, sr, 0.0)).to(tl.int32)
    count = tl.minimum(hi.to(tl.int64) - lo.to(tl.int64) + 1, 0x7BFF).to(tl.int32)
    return (0 - lo) & 0xFFFF, tl.where(ok, count, 0)


@triton.jit
def _valley_packed(u_lo, u_hi, a, b, nlo, count, weight: tl.constexpr, ASM: tl.constexpr):
    # The reduced test of one pair at two pixel rows (torch_hdao.reduced): a and b hold both
    # rows' keys of the main texel and the twin, nlo and count both rows' intervals, as 16-bit
    # lanes. Both twins pass where max((a - lo) mod 2**16, (b - lo) mod 2**16) < count; ASM:
    # VIADD.16x2 and VIADDMNMX.U16x2 (add, max), VIMNMX.U16x2 (the clamp to 0x7C00, float16's
    # infinity), HSETP2 (the compare as float16 patterns, a predicate per lane) and two
    # predicated adds: six instructions for two pixels, against five for one exactly.
    if ASM:
        w = tl.full(a.shape, weight, tl.float32)
        u_lo, u_hi = tl.inline_asm_elementwise(
            "{ .reg .pred p, q; .reg .b32 d, e, m, inf; add.u16x2 d, $4, $6; add.u16x2 e, $5, $6; "
            "max.u16x2 m, d, e; mov.b32 inf, 0x7C007C00; min.u16x2 m, m, inf; setp.lt.f16x2 p|q, m, $7; "
            "mov.b32 $0, $2; mov.b32 $1, $3; @p add.f32 $0, $2, $8; @q add.f32 $1, $3, $8; }",
            "=r,=r,r,r,r,r,r,r,r", [u_lo, u_hi, a, b, nlo, count, w], dtype=(tl.float32, tl.float32),
            is_pure=True, pack=1)
    else:
        lo_a = (a + nlo) & 0xFFFF
        lo_b = (b + nlo) & 0xFFFF
        hi_a = ((a >> 16) + (nlo >> 16)) & 0xFFFF
        hi_b = ((b >> 16) + (nlo >> 16)) & 0xFFFF
        u_lo = u_lo + tl.where(tl.maximum(lo_a, lo_b) < (count & 0xFFFF), weight, 0.0)
        u_hi = u_hi + tl.where(tl.maximum(hi_a, hi_b) < ((count >> 16) & 0xFFFF), weight, 0.0)
    return u_lo, u_hi


@triton.jit
def _fence(x):
    # The arithmetic is pure, so the compiler would sink all of it below the last load and
    # keep every loaded value alive (spilling): an opaque move of the running sums pins it.
    return tl.inline_asm_elementwise("mov.b32 $0, $1;", "=r,r", [x], dtype=tl.float32, is_pure=False, pack=1)


@triton.jit
def _rejection_vote(s, p1, p2, channel, accept_angle):
    # s plus one load pair's term of rejection_factor, its operations in its order: the dot of the
    # normals at p1 and p2 (their components `channel` apart), 0 where they agree or either is NaN.
    dot = tl.load(p1).to(tl.float32) * tl.load(p2).to(tl.float32) \
        + tl.load(p1 + channel).to(tl.float32) * tl.load(p2 + channel).to(tl.float32)
    dot = dot + tl.load(p1 + 2 * channel).to(tl.float32) * tl.load(p2 + 2 * channel).to(tl.float32)
    return s + tl.where((dot > accept_angle) | (dot != dot), 0.0, 1.0 - tl.abs(dot) * 0.25)


@triton.jit
def _rejection(nb, ys, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS: tl.constexpr):
    # rejection_factor's operations in its order, each texel's address clamped to the image.
    s = tl.zeros(ys.shape, dtype=tl.float32) + tl.zeros(xs.shape, dtype=tl.float32)
    for i in tl.static_range(4):
        p1 = nb + tl.minimum(tl.maximum(ys + REJECT_PAIRS[i][1], 0), H - 1) * sn_y \
            + tl.minimum(tl.maximum(xs + REJECT_PAIRS[i][0], 0), W - 1) * sn_x
        p2 = nb + tl.minimum(tl.maximum(ys + REJECT_PAIRS[i][3], 0), H - 1) * sn_y \
            + tl.minimum(tl.maximum(xs + REJECT_PAIRS[i][2], 0), W - 1) * sn_x
        s = _rejection_vote(s, p1, p2, sn_c, accept_angle)
    return 0.5 + s * 0.25


@triton.jit
def _rejection_inside(nb, ys, xs, accept_angle, REJECT_PAIRS: tl.constexpr, STRIDES: tl.constexpr):
    # _rejection where no texel needs a clamp (the caller's test), the normals' columns contiguous
    # and STRIDES = (channel, row) constants: each texel at a constant offset from its channel's
    # row pointer, so the loads need no address arithmetic. The same loads and operations in the
    # same order: the same bits.
    rows = nb + ys * STRIDES[1] + xs
    s = tl.zeros(ys.shape, dtype=tl.float32) + tl.zeros(xs.shape, dtype=tl.float32)
    for i in tl.static_range(4):
        s = _rejection_vote(s, rows + (REJECT_PAIRS[i][1] * STRIDES[1] + REJECT_PAIRS[i][0]),
                            rows + (REJECT_PAIRS[i][3] * STRIDES[1] + REJECT_PAIRS[i][2]), STRIDES[0], accept_angle)
    return 0.5 + s * 0.25


@triton.jit
def _factor(nb, ys, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS: tl.constexpr, factors_ptr,
            WP: tl.constexpr, R: tl.constexpr, FACTORS: tl.constexpr):
    # The early-rejection factor of pixels (ys, xs): hdao_sources' (FACTORS: from this image's
    # plane of factors at factors_ptr, padded positions) or computed here.
    if FACTORS:
        f = tl.load(factors_ptr + (ys + R) * WP + (xs + R))
    else:
        f = _rejection(nb, ys, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS)
    return f


@triton.jit
def _finish(units, factor, out_ptr, b, ys, xs, H, W, so_b, so_y, so_x, norm, intensity, REJECT: tl.constexpr):
    # hdao's epilogue, operation for operation.
    if REJECT:
        units = units * factor
    occlusion = tl.math.div_rn(units, norm) * intensity
    ao = 1.0 - tl.minimum(tl.maximum(occlusion, 0.0, propagate_nan=tl.PropagateNan.ALL), 1.0,
                          propagate_nan=tl.PropagateNan.ALL)  # torch.clamp keeps NaN
    if REJECT:
        ao = tl.where(factor > 0.5, ao, 1.0)
    tl.store(out_ptr + b * so_b + ys * so_y + xs * so_x, ao.to(out_ptr.dtype.element_ty), mask=(ys < H) & (xs < W))


@triton.jit
def _empty_ao(norm, intensity):
    # _finish's output for a sum of 0 (accepted by the early rejection), operation for operation.
    occlusion = tl.math.div_rn(norm * 0.0, norm) * intensity  # (norm is positive and finite)
    return 1.0 - tl.minimum(tl.maximum(occlusion, 0.0, propagate_nan=tl.PropagateNan.ALL), 1.0,
                            propagate_nan=tl.PropagateNan.ALL)


@triton.jit
def _fill_ao(out_ptr, b, gy, xs, H, W, so_b, so_y, so_x):
    # AO 1 at the four pixel rows gy .. gy + 3 of hdao_rows' tile.
    ones = tl.full(xs.shape, 1.0, tl.float32) + tl.zeros(gy.shape, tl.float32)
    for k in tl.static_range(4):
        tl.store(out_ptr + b * so_b + (gy + k) * so_y + xs * so_x, ones.to(out_ptr.dtype.element_ty),
                 mask=(gy + k < H) & (xs < W))


# skip_tiles is a run-time flag (not specialised on), so skip=True and skip=False share one compile;
# `one` is 1, kept a run-time value (see _valley_keys).
@triton.jit(do_not_specialize=["skip_tiles", "one"])
def hdao_rows(src_ptr, normal_ptr, out_ptr, flag_ptr, H, W, plane, copy_stride, source_stride,
              tiles_x, tiles_per_image, sn_b, sn_c, sn_y, sn_x, so_b, so_y, so_x,
              accept, reject, accept_hi, accept_lo, reject_hi, reject_lo, accept_angle, norm, intensity, skip_tiles,
              one, bounds_offset, bounds_source, factor_offset, packed_offset, quads_offset, WP: tl.constexpr,
              R: tl.constexpr, GROUPS: tl.constexpr, CENTRE: tl.constexpr, SOURCES: tl.constexpr,
              REJECT: tl.constexpr, REJECT_PAIRS: tl.constexpr, APRON_BLOCKS: tl.constexpr, T: tl.constexpr,
              FENCE: tl.constexpr, ASM: tl.constexpr, KEYS: tl.constexpr = False, BOUNDS: tl.constexpr = None,
              FACTORS: tl.constexpr = False, QSCALE: tl.constexpr = 0.0, ADDMAX: tl.constexpr = False,
              QUADS: tl.constexpr = None, QUADS_FIRST: tl.constexpr = 0, PDL: tl.constexpr = False):
    # One T x T tile per program; a thread owns columns of 4 pixels (rows gy .. gy + 3), so a
    # quad column's 5 main and 5 twin rows serve 8 pairs: 10 loads instead of 16. The valley
    # test compares the texels themselves with per-pixel thresholds (see _thresholds), as floats
    # or, with KEYS (the scratch holds order keys), as integers (_valley_keys). FACTORS: the
    # early-rejection factors come from hdao_sources (at factor_offset, padded positions).
    # QSCALE (2**k, 0 for the exact test): the reduced test (torch_hdao.reduced) on the packed
    # keys at packed_offset, rows 0 and 1, then 2 and 3, of a quad column in one register.
    # QUADS (with skipping; None: off): the gather locations' (main, twin) quad offsets, the
    # first QUADS_FIRST of them ring 1's; a source's pairs run only where a pixel of the tile may
    # hold one of its valleys by the quads' least keys (_quads_may_hold_valley), and the tile's
    # flag says whether any source's did. PDL: _dependent_launch.
    # The grid is (tile column, tile row, image), so a program needs no division by the run-time
    # tile counts (tiles_x and tiles_per_image, which the tile layout's kernel still takes): 46
    # SASS instructions a thread (Triton 3.6.0), an eighth of what a skipped tile runs. `tile`
    # numbers the programs as a grid of one dimension would, for the flags.
    _dependent_launch(PDL)
    tile_x, tile_y, b, tile = _grid_tile()
    y0 = tile_y * T
    x0 = tile_x * T
    gy = y0 + tl.arange(0, T // 4)[:, None] * 4
    xs = x0 + tl.arange(0, T)[None, :]
    go = tile >= 0
    nb = normal_ptr + b * sn_b
    fb = src_ptr + factor_offset + b * plane  # this image's factors (FACTORS)
    if REJECT:
        if skip_tiles != 0:  # the valleys count only where f > 0.5: a tile with no such pixel is done
            # (The epilogue reads or computes the factors again: kept alive across the pair loop,
            # they made the normals kernel take minutes to compile.)
            live = (gy < H) & (_factor(nb, gy, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS, fb, WP, R,
                                       FACTORS) > 0.5)
            for k in tl.static_range(1, 4):
                live = live | ((gy + k < H)
                               & (_factor(nb, gy + k, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS, fb,
                                          WP, R, FACTORS) > 0.5))
            go = tl.max((live & (xs < W)).to(tl.int32)) > 0
    if skip_tiles != 0:
        if BOUNDS is None:  # the exact apron (the reduced test has only the block bounds' tile test)
            if QSCALE == 0.0:
                go = go & _apron_may_hold_valley(src_ptr, b, plane, source_stride, y0, x0, H, W, accept, reject, WP,
                                                 R, SOURCES, APRON_BLOCKS, T, KEYS)
        else:  # hdao_sources' block bounds
            go = go & _bounds_may_hold_valley(src_ptr + bounds_offset, bounds_source, b, tile_y, tile_x,
                                              accept, reject, SOURCES, T, BOUNDS, KEYS, QSCALE)
    u0 = tl.zeros((T // 4, T), dtype=tl.float32)
    u1, u2, u3 = u0, u0, u0
    ran = tile < 0  # whether a source's pairs ran (QUADS)
    if go:
        row = (gy + R) * WP + xs
        # A run-time loop over the sources: the pair code is compiled once, not once per source
        # (unrolled, the normals kernel took minutes to compile on the H100's host).
        for source in range(SOURCES):
            base = src_ptr + b * plane + source * source_stride
            centre = base + CENTRE[1] * copy_stride + row + CENTRE[0]
            al0, rh0, ok0 = _thresholds(_loaded(tl.load(centre), KEYS), accept, reject, accept_hi, accept_lo,
                                        reject_hi, reject_lo)
            al1, rh1, ok1 = _thresholds(_loaded(tl.load(centre + WP), KEYS), accept, reject, accept_hi, accept_lo,
                                        reject_hi, reject_lo)
            al2, rh2, ok2 = _thresholds(_loaded(tl.load(centre + 2 * WP), KEYS), accept, reject, accept_hi,
                                        accept_lo, reject_hi, reject_lo)
            al3, rh3, ok3 = _thresholds(_loaded(tl.load(centre + 3 * WP), KEYS), accept, reject, accept_hi,
                                        accept_lo, reject_hi, reject_lo)
            if tl.max((~(ok0 & ok1 & ok2 & ok3)).to(tl.int32)) > 0:  # rare: extreme or tiny camera Z
                steps = 33 + tl.minimum(tile, 0)  # 33, opaque to the compiler
                al0, rh0 = _search(_loaded(tl.load(centre), KEYS), al0, rh0, ok0, accept, reject, steps)
                al1, rh1 = _search(_loaded(tl.load(centre + WP), KEYS), al1, rh1, ok1, accept, reject, steps)
                al2, rh2 = _search(_loaded(tl.load(centre + 2 * WP), KEYS), al2, rh2, ok2, accept, reject, steps)
                al3, rh3 = _search(_loaded(tl.load(centre + 3 * WP), KEYS), al3, rh3, ok3, accept, reject, steps)
            if QSCALE != 0.0:
                n01, c01 = _packed_interval(al0, rh0, _loaded(tl.load(centre), KEYS), al1, rh1,
                                            _loaded(tl.load(centre + WP), KEYS), QSCALE)
                n23, c23 = _packed_interval(al2, rh2, _loaded(tl.load(centre + 2 * WP), KEYS), al3, rh3,
                                            _loaded(tl.load(centre + 3 * WP), KEYS), QSCALE)
                packed = src_ptr + packed_offset + source * copy_stride + b * plane + row
                for q in tl.static_range(len(GROUPS)):
                    # Word k of a column holds rows k and k + 1: the pair (main row 0, twin row 1)
                    # at pixel rows 0 and 1 is main word 0 with twin word 1, and so on.
                    mp = packed + GROUPS[q][0]
                    tp = packed + GROUPS[q][2]
                    m0, m1, m2, m3 = tl.load(mp).to(tl.int32, bitcast=True), \
                        tl.load(mp + WP).to(tl.int32, bitcast=True), tl.load(mp + 2 * WP).to(tl.int32, bitcast=True), \
                        tl.load(mp + 3 * WP).to(tl.int32, bitcast=True)
                    t0, t1, t2, t3 = tl.load(tp).to(tl.int32, bitcast=True), \
                        tl.load(tp + WP).to(tl.int32, bitcast=True), tl.load(tp + 2 * WP).to(tl.int32, bitcast=True), \
                        tl.load(tp + 3 * WP).to(tl.int32, bitcast=True)
                    u0, u1 = _valley_packed(u0, u1, m0, t1, n01, c01, GROUPS[q][4], ASM)
                    u0, u1 = _valley_packed(u0, u1, m1, t0, n01, c01, GROUPS[q][5], ASM)
                    u2, u3 = _valley_packed(u2, u3, m2, t3, n23, c23, GROUPS[q][4], ASM)
                    u2, u3 = _valley_packed(u2, u3, m3, t2, n23, c23, GROUPS[q][5], ASM)
                    if FENCE > 0 and q % FENCE == FENCE - 1:
                        u0, u1, u2, u3 = _fence(u0), _fence(u1), _fence(u2), _fence(u3)
            else:
                pairs_go = True
                if QUADS is not None:
                    pairs_go = go
                    if skip_tiles != 0:
                        quads = src_ptr + quads_offset + source * copy_stride + b * plane + row
                        pairs_go = _quads_may_hold_valley(quads, al0, rh0, al1, rh1, al2, rh2, al3, rh3, WP, QUADS,
                                                          QUADS_FIRST, FENCE)
                    ran = ran | pairs_go
                if KEYS:  # the thresholds as key intervals; al* now hold -kr, rh* the counts
                    al0, rh0 = _key_interval(al0, rh0)
                    al1, rh1 = _key_interval(al1, rh1)
                    al2, rh2 = _key_interval(al2, rh2)
                    al3, rh3 = _key_interval(al3, rh3)
                if pairs_go:  # (a run-time branch: the tile's threads take it together)
                    for q in tl.static_range(len(GROUPS)):
                        # GROUPS[q]: main texel (offset, copy), twin texel (offset, copy), weight units
                        # of the pair (main row 0, twin row 1) and of (main row 1, twin row 0).
                        mp = base + GROUPS[q][1] * copy_stride + row + GROUPS[q][0]
                        tp = base + GROUPS[q][3] * copy_stride + row + GROUPS[q][2]
                        m0, m1, m2, m3, m4 = tl.load(mp), tl.load(mp + WP), tl.load(mp + 2 * WP), tl.load(mp + 3 * WP), \
                            tl.load(mp + 4 * WP)
                        t0, t1, t2, t3, t4 = tl.load(tp), tl.load(tp + WP), tl.load(tp + 2 * WP), tl.load(tp + 3 * WP), \
                            tl.load(tp + 4 * WP)
                        if KEYS:
                            m0, m1, m2, m3, m4 = m0.to(tl.int32, bitcast=True), m1.to(tl.int32, bitcast=True), \
                                m2.to(tl.int32, bitcast=True), m3.to(tl.int32, bitcast=True), m4.to(tl.int32, bitcast=True)
                            t0, t1, t2, t3, t4 = t0.to(tl.int32, bitcast=True), t1.to(tl.int32, bitcast=True), \
                                t2.to(tl.int32, bitcast=True), t3.to(tl.int32, bitcast=True), t4.to(tl.int32, bitcast=True)
                            w4, w5 = GROUPS[q][4], GROUPS[q][5]
                            u0 = _valley_keys(_valley_keys(u0, m0, t1, al0, rh0, one, w4, ASM, ADDMAX), m1, t0,
                                              al0, rh0, one, w5, ASM, ADDMAX)
                            u1 = _valley_keys(_valley_keys(u1, m1, t2, al1, rh1, one, w4, ASM, ADDMAX), m2, t1,
                                              al1, rh1, one, w5, ASM, ADDMAX)
                            u2 = _valley_keys(_valley_keys(u2, m2, t3, al2, rh2, one, w4, ASM, ADDMAX), m3, t2,
                                              al2, rh2, one, w5, ASM, ADDMAX)
                            u3 = _valley_keys(_valley_keys(u3, m3, t4, al3, rh3, one, w4, ASM, ADDMAX), m4, t3,
                                              al3, rh3, one, w5, ASM, ADDMAX)
                        else:
                            u0 = _valley(_valley(u0, m0, t1, al0, rh0, GROUPS[q][4], ASM), m1, t0, al0, rh0, GROUPS[q][5],
                                         ASM)
                            u1 = _valley(_valley(u1, m1, t2, al1, rh1, GROUPS[q][4], ASM), m2, t1, al1, rh1, GROUPS[q][5],
                                         ASM)
                            u2 = _valley(_valley(u2, m2, t3, al2, rh2, GROUPS[q][4], ASM), m3, t2, al2, rh2, GROUPS[q][5],
                                         ASM)
                            u3 = _valley(_valley(u3, m3, t4, al3, rh3, GROUPS[q][4], ASM), m4, t3, al3, rh3, GROUPS[q][5],
                                         ASM)
                        if FENCE > 0 and q % FENCE == FENCE - 1:
                            u0, u1, u2, u3 = _fence(u0), _fence(u1), _fence(u2), _fence(u3)
    if QUADS is not None and QSCALE == 0.0:
        go = go & ran  # (the tile's flag: whether any of its pairs ran)
    # Where no pair ran every sum is 0, and so is the epilogue's output that of a sum of 0 at
    # every pixel the early rejection accepts (f > 0.5 is finite: 0 * f = 0), 1 where it rejects:
    # a skipped tile writes 1 without the division and the factors when that output is 1 (it
    # is, unless the intensity is infinite in float32: then 0 * inf is NaN, as the engines give).
    if (go.to(tl.int32) == 0) & (_empty_ao(norm, intensity) == 1.0):
        _fill_ao(out_ptr, b, gy, xs, H, W, so_b, so_y, so_x)
    else:
        f0 = tl.zeros((T // 4, T), dtype=tl.float32)
        f1, f2, f3 = f0, f0, f0
        if REJECT:
            f0 = _factor(nb, gy, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS, fb, WP, R, FACTORS)
            f1 = _factor(nb, gy + 1, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS, fb, WP, R, FACTORS)
            f2 = _factor(nb, gy + 2, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS, fb, WP, R, FACTORS)
            f3 = _factor(nb, gy + 3, xs, H, W, sn_c, sn_y, sn_x, accept_angle, REJECT_PAIRS, fb, WP, R, FACTORS)
        _finish(u0, f0, out_ptr, b, gy, xs, H, W, so_b, so_y, so_x, norm, intensity, REJECT)
        _finish(u1, f1, out_ptr, b, gy + 1, xs, H, W, so_b, so_y, so_x, norm, intensity, REJECT)
        _finish(u2, f2, out_ptr, b, gy + 2, xs, H, W, so_b, so_y, so_x, norm, intensity, REJECT)
        _finish(u3, f3, out_ptr, b, gy + 3, xs, H, W, so_b, so_y, so_x, norm, intensity, REJECT)
    tl.store(flag_ptr + tile, go.to(tl.int8))


@triton.jit
def _quads_may_hold_valley(quads, al0, rh0, al1, rh1, al2, rh2, al3, rh3, WP: tl.constexpr, QUADS: tl.constexpr,
                           FIRST: tl.constexpr, FENCE: tl.constexpr):
    # Whether a pixel of the tile may hold a valley of this source, from hdao_sources' quad
    # minima (`quads`: the source's at this thread's first pixel row). A pair passes only if
    # both its texels' keys lie in [key(rho), key(alpha)] (al*, rh*: the four pixel rows'
    # thresholds, as _thresholds returns them), so only if the larger of the least keys of its
    # main and twin quads is at most key(alpha): where no gather location has one, every pair
    # of the pixel fails and its sum is exactly 0. Two loads and two operations a location and
    # pixel, against eight pairs' loads and tests. QUADS: each location's (main quad, twin quad)
    # offsets from the pixel's row start, once per distinct pair of quads. The FIRST (ring 1's)
    # alone settle a tile where valleys are everywhere (noise); the rest run only where those
    # find none.
    l0 = tl.full(al0.shape, 2147483647, tl.int32)
    l0, l1, l2, l3 = _quad_least(quads, l0, l0, l0, l0, WP, QUADS, 0, FIRST, FENCE)
    may = _may_pass(l0, al0, rh0) | _may_pass(l1, al1, rh1) | _may_pass(l2, al2, rh2) | _may_pass(l3, al3, rh3)
    go = tl.max(may.to(tl.int32)) > 0
    if not go:
        l0, l1, l2, l3 = _quad_least(quads, l0, l1, l2, l3, WP, QUADS, FIRST, len(QUADS), FENCE)
        may = _may_pass(l0, al0, rh0) | _may_pass(l1, al1, rh1) | _may_pass(l2, al2, rh2) | _may_pass(l3, al3, rh3)
        go = tl.max(may.to(tl.int32)) > 0
    return go


@triton.jit
def _quad_least(quads, l0, l1, l2, l3, WP: tl.constexpr, QUADS: tl.constexpr, START: tl.constexpr,
                END: tl.constexpr, FENCE: tl.constexpr):
    # l0 .. l3 (the four pixel rows' running least) lowered to max(main, twin) of QUADS[START:END].
    for g in tl.static_range(START, END):
        mq = quads + QUADS[g][0]
        tq = quads + QUADS[g][1]
        l0 = tl.minimum(l0, tl.maximum(tl.load(mq).to(tl.int32, bitcast=True), tl.load(tq).to(tl.int32, bitcast=True)))
        l1 = tl.minimum(l1, tl.maximum(tl.load(mq + WP).to(tl.int32, bitcast=True),
                                       tl.load(tq + WP).to(tl.int32, bitcast=True)))
        l2 = tl.minimum(l2, tl.maximum(tl.load(mq + 2 * WP).to(tl.int32, bitcast=True),
                                       tl.load(tq + 2 * WP).to(tl.int32, bitcast=True)))
        l3 = tl.minimum(l3, tl.maximum(tl.load(mq + 3 * WP).to(tl.int32, bitcast=True),
                                       tl.load(tq + 3 * WP).to(tl.int32, bitcast=True)))
        if FENCE > 0 and g % FENCE == FENCE - 1:
            l0, l1 = _fence(l0.to(tl.float32, bitcast=True)), _fence(l1.to(tl.float32, bitcast=True))
            l2, l3 = _fence(l2.to(tl.float32, bitcast=True)), _fence(l3.to(tl.float32, bitcast=True))
            l0, l1, l2, l3 = l0.to(tl.int32, bitcast=True), l1.to(tl.int32, bitcast=True), \
                l2.to(tl.int32, bitcast=True), l3.to(tl.int32, bitcast=True)
    return l0, l1, l2, l3


@triton.jit
def _may_pass(least, alpha, rho):
    # Some texel passes both thresholds (_key_interval's count is not 0) and least <= key(alpha).
    ka, _, some = _key_range(alpha, rho)
    return some & (least <= ka)


@triton.jit
def _add_if_lit(acc, zc, tex, weight, ASM: tl.constexpr):
    # acc + weight where the texel lights the receiver (zc <= tex; a NaN texel never does), else
    # acc. ASM: a compare and a predicated add (Triton's select and add take one more
    # instruction); the same add, rounded once, either way.
    if ASM:
        acc = tl.inline_asm_elementwise(
            "{ .reg .pred p; setp.le.f32 p, $2, $3; mov.b32 $0, $1; @p add.f32 $0, $1, $4; }",
            "=r,r,r,r,r", [acc, zc, tex, weight], dtype=tl.float32, is_pure=True, pack=1)
    else:
        acc = acc + tl.where(zc <= tex, weight, 0.0)
    return acc


@triton.jit
def _tap_weight(g0, f, G: tl.constexpr, t: tl.constexpr):
    # A separable filter's weight of footprint column (or row) t at bilinear fraction f (g0 = 1 - f):
    # G holds the factors padded by a zero at each end.
    return g0 * G[t + 1] + f * G[t]


@triton.jit
def _footprint(plane_ptr, bx, by, HS, WS, sm_y, sm_x, zc, fx, fy, gx0, gy0, live, SIZE: tl.constexpr,
               TAPS: tl.constexpr, GX: tl.constexpr, GY: tl.constexpr, SEPARABLE: tl.constexpr,
               BLOCK: tl.constexpr, ASM: tl.constexpr, CLAMPED: tl.constexpr):
    # pcf_fused's N x N footprint at (bx, by), each texel read once with its summed bilinear tap
    # weight, lit weights added in column order, rows in row order. CLAMPED: clamp-to-edge
    # addresses, loads only where `live`. Not CLAMPED: the caller guarantees every lane's footprint
    # inside the map, so a texel's address is its row's plus a constant (an immediate offset when
    # sm_x is 1) and no lane needs a mask; the texels and sums are the clamped path's wherever no
    # clamping was needed.
    acc = tl.zeros((BLOCK,), dtype=tl.float32)
    for ty in tl.static_range(SIZE):
        if CLAMPED:  # the N column offsets are shared by every row
            row_ptr = plane_ptr + tl.minimum(tl.maximum(by + ty, 0), HS - 1) * sm_y
        else:
            row_ptr = plane_ptr + (by + ty) * sm_y + bx * sm_x
        row_sum = tl.zeros((BLOCK,), dtype=tl.float32)
        for tx in tl.static_range(SIZE):
            if CLAMPED:
                # (Lanes not filtering load nothing and leave `tex` undefined: their sums are dropped.)
                tex = tl.load(row_ptr + tl.minimum(tl.maximum(bx + tx, 0), WS - 1) * sm_x, mask=live).to(tl.float32)
            else:
                tex = tl.load(row_ptr + tx * sm_x).to(tl.float32)
            if SEPARABLE:  # t(x, y) = Ty(y) Tx(x); the compiler keeps the 2N factors
                weight = _tap_weight(gx0, fx, GX, tx)
            else:  # TAPS holds w padded by a zero row and column on each side
                weight = gy0 * (gx0 * TAPS[ty + 1][tx + 1] + fx * TAPS[ty + 1][tx]) \
                    + fy * (gx0 * TAPS[ty][tx + 1] + fx * TAPS[ty][tx])
            row_sum = _add_if_lit(row_sum, zc, tex, weight, ASM)
        if SEPARABLE:
            acc += _tap_weight(gy0, fy, GY, ty) * row_sum
        else:
            acc += row_sum
    return acc


@triton.jit
def pcf_bounds(map_ptr, bounds_ptr, HS, WS, sm_b, sm_y, sm_x, blocks_y, blocks_x, hi_offset,
               BLOCK: tl.constexpr, PER_PROGRAM: tl.constexpr, PDL: tl.constexpr = False):
    # Min and max of each BLOCK x BLOCK block of the shadow map, NaN counted as -inf (it never
    # lights): the coarse bounds of the skip test. A program reads one row of PER_PROGRAM blocks.
    _dependent_launch(PDL)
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
    tl.store(bounds_ptr + dst, tl.min(lo, axis=0), mask=cells < blocks_x)
    tl.store(bounds_ptr + hi_offset + dst, tl.max(hi, axis=0), mask=cells < blocks_x)


@triton.jit
def pcf_fused(map_ptr, uvz_ptr, out_ptr, count_ptr, bounds_ptr, bias64_ptr, n, H, W, HS, WS,
              sm_b, sm_y, sm_x, su_b, su_c, su_y, su_x, so_b, so_y, so_x, blocks_y, blocks_x, hi_offset, bias32,
              SIZE: tl.constexpr, TAPS: tl.constexpr, GX: tl.constexpr, GY: tl.constexpr,
              SEPARABLE: tl.constexpr, INV_TOTAL: tl.constexpr, HAS_BIAS: tl.constexpr, SKIP: tl.constexpr,
              SKIP_BLOCK: tl.constexpr, SKIP_SPAN: tl.constexpr, BLOCK: tl.constexpr, TX: tl.constexpr = 0,
              ASM: tl.constexpr = False, INSIDE: tl.constexpr = False, PDL: tl.constexpr = False):
    # One receiver per lane: texel coordinates and the compare depth exactly as pcf() forms them
    # (float64 positions, the rounded-up threshold), the coarse lit / shadowed test, then the
    # N x N footprint, each texel read once with its summed bilinear tap weight. A program takes
    # BLOCK receivers in raster order (TX = 0) or a tile of BLOCK / TX rows of TX receivers: a
    # warp's 32 lanes then cover 32 / TX rows, whose footprints overlap in fewer shadow-map rows
    # (cache lines) than those of 32 receivers in one row. INSIDE: a program none of whose
    # filtering receivers' footprints crosses the map's edge reads them without clamps or masks
    # (_footprint), the others clamp as before. PDL: _dependent_launch.
    _dependent_launch(PDL)
    if TX == 0:
        program = tl.program_id(0)
        i = program * BLOCK + tl.arange(0, BLOCK)
        m = i < n
        b = i // (H * W)
        r = i % (H * W)
        y = r // W
        x = r % W
    else:
        # The grid is (tile column, tile row, image): no division by the run-time tile counts,
        # which put the receivers' first load at SASS instruction 104 instead of 40 (Triton
        # 3.6.0), 64 of the ~285 instructions every warp runs before its footprint. Programs are
        # counted in the same order as a grid of one dimension would number them.
        tile_x, tile_y, b, program = _grid_tile()
        lane = tl.arange(0, BLOCK)
        y = tile_y * (BLOCK // TX) + lane // TX
        x = tile_x * TX + lane % TX
        m = (y < H) & (x < W)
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
                lo = tl.minimum(lo, tl.load(bounds_ptr + cell, mask=todo, other=float("inf")))
                hi = tl.maximum(hi, tl.load(bounds_ptr + hi_offset + cell, mask=todo, other=float("-inf")))
        lit = (zc <= lo) & (zc > float("-inf"))
        dark = zc > hi
        vis = tl.where(todo & lit, 1.0, vis)
        todo = todo & ~lit & ~dark
    if INSIDE:
        # Both counts in one block reduction (BLOCK < 2**16): receivers to filter, and those of
        # them whose footprint crosses the map's edge.
        crossing = todo & ((bx < 0) | (bx > WS - SIZE) | (by < 0) | (by > HS - SIZE))
        counts = tl.sum(todo.to(tl.int32) + (crossing.to(tl.int32) << 16))
        filtered = counts & 0xFFFF
        crossings = counts >> 16
    else:
        filtered = tl.sum(todo.to(tl.int32))
    if filtered > 0:
        gx0 = 1.0 - fx
        gy0 = 1.0 - fy
        acc = tl.zeros((BLOCK,), dtype=tl.float32)
        filtered_clamped = filtered
        if INSIDE:
            if crossings == 0:
                # Every filtering lane's footprint lies inside the map (so the map is at least
                # N x N); the other lanes, whose sums are dropped, read the footprint at (0, 0)
                # of their image (or of image 0 past the last receiver).
                acc = _footprint(map_ptr + tl.where(todo, plane, 0), tl.where(todo, bx, 0), tl.where(todo, by, 0),
                                 HS, WS, sm_y, sm_x, zc, fx, fy, gx0, gy0, todo, SIZE, TAPS, GX, GY, SEPARABLE,
                                 BLOCK, ASM, False)
                filtered_clamped = 0
        if filtered_clamped > 0:
            acc = _footprint(map_ptr + plane, bx, by, HS, WS, sm_y, sm_x, zc, fx, fy, gx0, gy0, todo, SIZE, TAPS,
                             GX, GY, SEPARABLE, BLOCK, ASM, True)
        vis = tl.where(todo, acc * INV_TOTAL, vis)
    tl.store(out_ptr + b * so_b + y * so_y + x * so_x, vis.to(out_ptr.dtype.element_ty), mask=m)
    tl.store(count_ptr + program, filtered)  # per program: no atomics on one address
