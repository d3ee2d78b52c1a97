"""HDAO against the independent float64 reference (tests/reference.py) and hand-made scenes."""

import math

import pytest
import torch

from reference import PATTERN, TOTALS, WEIGHTS, _loader, hdao_reference
from torch_hdao import HDAO, hdao, scenes
from torch_hdao import hdao_skip as S
from torch_hdao.pattern import valley_pairs

ENGINES = ["shift", "unfold"]


def _noisy_scene(h, w, seed):
    """The built-in scene, plus sub-millimetre noise so that thresholds see varied values."""
    s = scenes.render(h, w, seed=seed, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    z = s.camera_z * (1 + 1e-4 * torch.rand(s.camera_z.shape, generator=g, dtype=torch.float64))
    q = s.far / (s.far - s.near)
    depth = (q * (1 - s.near / z)).clamp(0, 1)
    return depth, s.normals, s


@pytest.fixture(scope="module")
def scene_1024():
    return _noisy_scene(768, 1024, seed=11)


@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("rings", [1, 2, 3, 4])
def test_float64_matches_reference_1024x768(scene_1024, rings, with_normals):
    depth, normals, s = scene_1024
    nrm = normals if with_normals else None
    want = hdao_reference(depth, nrm, near=s.near, far=s.far, rings=rings)
    for engine, skip in [("shift", True), ("shift", False), ("unfold", True)]:
        got = hdao(depth, normals=nrm, near=s.near, far=s.far, rings=rings, engine=engine, skip=skip)
        assert got.dtype == torch.float64
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12, msg=f"{engine} skip={skip}")
    assert (want < 1).any(), "the scene must have occlusion for the test to mean anything"


@pytest.mark.parametrize("hw", [(389, 500), (700, 1300)])
@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("rings", [1, 2, 3, 4])
def test_float64_matches_reference_non_integer_scale(hw, rings, with_normals, fresh_seed):
    h, w = hw
    depth, normals, s = _noisy_scene(h, w, seed=fresh_seed % 1000)
    nrm = normals if with_normals else None
    want = hdao_reference(depth, nrm, near=s.near, far=s.far, rings=rings)
    engines = ENGINES if h * w < 300_000 else ["shift"]
    for engine in engines:
        got = hdao(depth, normals=nrm, near=s.near, far=s.far, rings=rings, engine=engine)
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12, msg=engine)


def test_random_depth_and_explicit_scale(fresh_seed):
    g = torch.Generator().manual_seed(fresh_seed)
    z = 5 + 0.3 * torch.rand(2, 1, 45, 61, generator=g, dtype=torch.float64)
    n = torch.nn.functional.normalize(torch.randn(2, 3, 45, 61, generator=g, dtype=torch.float64), dim=1)
    for scale in [(1.0, 1.0), (0.73, 1.37), (2.5, 0.4)]:
        for nrm in [None, n]:
            want = hdao_reference(z, nrm, rings=4, kernel_scale=scale, linear=True)
            for engine in ENGINES:
                got = hdao(z, normals=nrm, convention="linear", kernel_scale=scale, engine=engine)
                torch.testing.assert_close(got, want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("with_normals", [False, True])
def test_float32_close_to_reference(scene_1024, with_normals):
    """Float32 computation against float64 on the same (float32) input values: only the
    arithmetic's rounding can flip a threshold. (Rounding the input itself to float32 moves NDC
    depth near the far plane far more, and is the caller's choice of storage.)"""
    depth, normals, s = scene_1024
    depth = depth.float()
    nrm = normals.float() if with_normals else None
    want = hdao_reference(depth.double(), None if nrm is None else nrm.double(), near=s.near, far=s.far)
    outs = [hdao(depth, normals=nrm, near=s.near, far=s.far, engine=e, skip=k)
            for e, k in [("shift", True), ("shift", False), ("unfold", True)]]
    for out in outs:
        assert out.dtype == torch.float32
        assert torch.equal(out, outs[0]), "float32 engines must agree bit for bit"
    differ = ((outs[0].double() - want).abs() > 1e-5).double().mean().item()
    assert differ <= 1e-3, f"{differ:.2%} of pixels differ (threshold flips)"


def test_non_finite_camera_z_matches_reference(fresh_seed):
    """NaN and infinite texels (holes, sky) on random camera Z: every engine, with and without
    skipping, against the float64 reference, where a comparison with NaN is false; and the float32
    engines bit for bit alike (the CPU shift engine forms its test in float arithmetic)."""
    g = torch.Generator().manual_seed(fresh_seed)
    z = 5 + 0.3 * torch.rand(2, 1, 52, 70, generator=g, dtype=torch.float64)
    holes = torch.rand(z.shape, generator=g)
    z[holes < 0.02] = float("nan")
    z[(holes >= 0.02) & (holes < 0.03)] = float("inf")
    z[(holes >= 0.03) & (holes < 0.035)] = -float("inf")
    n = torch.nn.functional.normalize(torch.randn(2, 3, 52, 70, generator=g, dtype=torch.float64), dim=1)
    for nrm in [None, n]:
        want = hdao_reference(z, nrm, rings=4, kernel_scale=(1.0, 1.0), linear=True)
        assert (want < 1).any() and (want == 1).any()
        outs32 = []
        for engine, skip in [("shift", True), ("shift", False), ("index", True), ("unfold", False)]:
            kw = dict(normals=nrm, convention="linear", kernel_scale=(1.0, 1.0), engine=engine, skip=skip)
            torch.testing.assert_close(hdao(z, **kw), want, rtol=0, atol=1e-12, msg=f"{engine} skip={skip}")
            kw["normals"] = None if nrm is None else nrm.float()
            outs32.append(hdao(z.float(), **kw))
        for out in outs32[1:]:
            assert torch.equal(out, outs32[0])


@pytest.mark.parametrize("scale", [(1.37, 0.81), (0.45, 0.3)])
@pytest.mark.parametrize("loop", ["pairs", "quads", "two quads", "distinct pairs", "stacks", "distinct stacks"])
def test_cpu_pair_and_quad_loops_match_reference(monkeypatch, fresh_seed, loop, scale):
    """The CPU shift engine runs the smallest windows many pairs at a time from stacked copies,
    small ones one or two gather locations (four or eight pairs) at a time, larger ones a pair
    at a time, and where many pairs coincide each distinct pair once with its weights added.
    Each loop forced on its own (the stacks in groups of a few pairs, the last one shorter),
    whole image and tiled, depth only and with normals, at non-integer scales and with NaN and
    infinite holes: against the float64 reference, and float32 bit for bit alike across
    engines and tilings. At (1.37, 0.81) every pair of locations has its twin quads in the other
    order and 68 of the 80 pairs are distinct; at (0.45, 0.3) some locations share their quads
    and 31 pairs are distinct."""
    import torch_hdao.hdao_engines as E

    stacks = loop.endswith("stacks")
    monkeypatch.setattr(E, "_STACK_UP_TO", 1 << 62 if stacks else -1)
    monkeypatch.setattr(E, "_STACK_VALUES", 1 << 16)
    monkeypatch.setattr(E, "_QUADS_UP_TO", -1 if loop == "pairs" else 1 << 62)
    monkeypatch.setattr(E, "_TWO_LOCATIONS_UP_TO", 1 << 62 if loop == "two quads" else 0)
    monkeypatch.setattr(E, "_DISTINCT_SHARE", 1.0 if loop.startswith("distinct") else 0.0)
    g = torch.Generator().manual_seed(fresh_seed)
    z = 5 + 0.3 * torch.rand(2, 1, 75, 101, generator=g, dtype=torch.float64)
    holes = torch.rand(z.shape, generator=g)
    z[holes < 0.02] = float("nan")
    z[(holes >= 0.02) & (holes < 0.03)] = float("inf")
    z[:, :, :32, 32:64] = 5.0  # a flat tile, which skipping leaves out
    n = torch.nn.functional.normalize(torch.randn(2, 3, 75, 101, generator=g, dtype=torch.float64), dim=1)
    for nrm in [None, n]:
        kw = dict(convention="linear", kernel_scale=scale, rings=4)
        want = hdao_reference(z, nrm, linear=True, rings=4, kernel_scale=scale)
        assert (want < 1).any() and (want == 1).any()
        outs32 = [hdao(z.float(), normals=None if nrm is None else nrm.float(), engine="unfold", skip=False, **kw)]
        for skip in (True, False):
            torch.testing.assert_close(hdao(z, normals=nrm, engine="shift", skip=skip, **kw), want, rtol=0,
                                       atol=1e-12, msg=f"{loop} skip={skip}")
            outs32.append(hdao(z.float(), normals=None if nrm is None else nrm.float(), engine="shift", skip=skip,
                               **kw))
        for out in outs32[1:]:
            assert torch.equal(out, outs32[0]), loop


def _valley_units_float32(sources, pairs, accept, reject):
    """The valley sums of HDAO.md step 3 in float32, straight from the text: each pair's two
    differences ``c - a`` compared with the radii, texels clamped to the edge; sources (B, H, W)."""
    acc, rej = torch.tensor(accept, dtype=torch.float32), torch.tensor(reject, dtype=torch.float32)
    units = torch.zeros_like(sources[0])
    for src in sources:
        load = _loader(src)
        for main, twin, weight in zip(pairs.main, pairs.twin, pairs.weight_units):
            to_main, to_twin = src - load(*main), src - load(*twin)
            valley = (acc < to_main) & (to_main < rej) & (acc < to_twin) & (to_twin < rej)
            units = units + weight * valley.float()
    return units


_UP, _DOWN = torch.tensor(math.inf), torch.tensor(-math.inf)


@pytest.mark.parametrize("radii", [(0.00312, 0.43), (0.0, 0.43), (1 / 64, 3 / 64), (1e-40, 2e-40), (0.3, 0.3000001),
                                   (5.0, 1e30)])
def test_valley_texel_range_is_the_valley_test(fresh_seed, radii):
    """``valley_texel_range``: ``lowest <= a <= highest`` exactly where ``accept < fl(c - a) <
    reject``, for centres from the regime's edge (twice the reject radius or four times the
    accept radius, whichever is larger) to near the float32 maximum, and texels at the range's
    ends and one float either side of them, at ``c - accept`` and ``c - reject``, at random,
    and NaN and infinite; None where a centre is below the edge, NaN or infinite."""
    from torch_hdao.hdao_engines import valley_texel_range

    accept, reject = radii
    acc, rej = torch.tensor(accept), torch.tensor(reject)
    edge = max(2 * float(rej), 4 * float(acc))
    g = torch.Generator().manual_seed(fresh_seed)
    n = 1 << 16
    scales = 10.0 ** torch.randint(0, 38, (n,), generator=g).float()
    centres = [edge + 1000 * torch.rand(n, generator=g) ** 3,
               (edge * (1 + torch.rand(n, generator=g)) * scales).clamp(max=3e38),
               torch.nextafter(torch.full((n,), edge), _UP) * torch.randint(0, 2, (n,), generator=g)
               + torch.full((n,), edge) * torch.randint(0, 2, (n,), generator=g)]
    passes = 0
    for c in centres:
        c = c.clamp(min=edge)
        lowest, highest = valley_texel_range(c, accept, reject)
        texels = [highest, lowest, torch.nextafter(highest, _UP), torch.nextafter(lowest, _DOWN),
                  torch.nextafter(highest, _DOWN), torch.nextafter(lowest, _UP), c - acc, c - rej, c,
                  c * torch.rand(n, generator=g), torch.zeros(n), torch.full((n,), math.nan),
                  torch.full((n,), math.inf), torch.full((n,), -math.inf)]
        for a in texels:
            want = (acc < c - a) & (c - a < rej)
            assert torch.equal((lowest <= a) & (a <= highest), want)
            passes += int(want.sum())
    assert passes > n
    for bad in (torch.tensor([edge, torch.nextafter(torch.tensor(edge), _DOWN)]), torch.tensor([edge, math.nan]),
                torch.tensor([edge, math.inf])):
        assert valley_texel_range(bad, accept, reject) is None


@pytest.mark.parametrize("case", ["grid", "ulps", "edge", "mixed strips"])
def test_cpu_pair_loop_on_texel_ranges_is_the_spec(monkeypatch, fresh_seed, case):
    """The CPU pair loop tests each pair's texels against the range its centre accepts
    (``valley_texel_range``) where every centre of a strip lies in the range's regime, and
    forms the differences elsewhere. Against the spec's float32 differences, bit for bit, with
    two sources: camera Z on a grid of 1/64 where every difference is a multiple of the radii
    1/64 and 3/64 (the strict comparisons' equalities); the same moved by a float either way at
    random (one float either side of them); the sample's radii with centres from the regime's
    edge up; and strips of a few rows, some with a NaN, so that both loops run."""
    import torch_hdao.hdao_engines as E

    monkeypatch.setattr(E, "_STACK_UP_TO", -1)
    monkeypatch.setattr(E, "_QUADS_UP_TO", -1)
    ranged = []
    real = E.valley_texel_range

    def spy(*args, **kwargs):
        found = real(*args, **kwargs)
        ranged.append(found is not None)
        return found

    monkeypatch.setattr(E, "valley_texel_range", spy)
    g = torch.Generator().manual_seed(fresh_seed)
    shape = (2, 40, 57)
    accept, reject = (1 / 64, 3 / 64) if case != "edge" else (0.00312, 0.43)
    if case == "edge":
        z = 2 * float(torch.tensor(0.43)) * (1 + 0.3 * torch.rand(shape, generator=g))
    else:
        z = 2 + torch.randint(0, 5, shape, generator=g).float() / 64
    if case in ("ulps", "mixed strips"):
        nudge = torch.randint(-1, 2, shape, generator=g)
        z = torch.where(nudge > 0, torch.nextafter(z, _UP), torch.where(nudge < 0, torch.nextafter(z, _DOWN), z))
    if case == "mixed strips":
        monkeypatch.setattr(E, "_CPU_STRIP_PIXELS", 7 * shape[2])
        z[0, 3, 5] = z[1, 30, 40] = float("nan")
    sources = [z, z + 0.3 * torch.rand(shape, generator=g) - 0.15]
    pairs = valley_pairs(4, (1.0, 1.0))
    reach = pairs.reach
    padded = [E.pad_edge(s, reach, reach, reach, reach) for s in sources]
    got = E.valley_units_shift(padded, pairs, reach, torch.tensor(accept), torch.tensor(reject))
    want = _valley_units_float32(sources, pairs, accept, reject)
    assert (want > 0).any() and (want == 0).any()
    assert torch.equal(got, want)
    assert any(ranged)
    if case == "mixed strips":
        assert not all(ranged)
    # Skipping's runs on the tiles' and blocks' copies go through the same loop.
    ranged.clear()
    kw = dict(convention="linear", kernel_scale=(1.0, 1.0), accept_radius=accept, reject_radius=reject)
    skipping = hdao(z[:, None], engine="shift", skip=True, **kw)
    assert any(ranged) or case == "mixed strips"  # (a copy with a NaN centre forms the differences)
    assert torch.equal(skipping, hdao(z[:, None], engine="unfold", skip=False, **kw))


@pytest.mark.parametrize("strip", ["rows", "images"])
def test_cpu_strips_match_whole_image(monkeypatch, fresh_seed, strip):
    """The CPU shift engine runs whole-image passes strip by strip (rows of one image, or whole
    images of a batch, the last strip shorter). Forced to small strips, with and without normals
    and with NaN and infinite holes: against the float64 reference, and float32 bit for bit
    alike with the one-pass engine (strips larger than the batch)."""
    import torch_hdao.hdao_engines as E

    g = torch.Generator().manual_seed(fresh_seed)
    z = 5 + 0.3 * torch.rand(3, 1, 75, 101, generator=g, dtype=torch.float64)
    holes = torch.rand(z.shape, generator=g)
    z[holes < 0.02] = float("nan")
    z[(holes >= 0.02) & (holes < 0.03)] = float("inf")
    n = torch.nn.functional.normalize(torch.randn(3, 3, 75, 101, generator=g, dtype=torch.float64), dim=1)
    # 9 rows a strip (the last 3), or two whole images and then one.
    small = 9 * 101 if strip == "rows" else 2 * 75 * 101
    for nrm in [None, n]:
        kw = dict(convention="linear", kernel_scale=(1.37, 0.81), rings=4, engine="shift", skip=False)
        want = hdao_reference(z, nrm, linear=True, rings=4, kernel_scale=(1.37, 0.81))
        assert (want < 1).any() and (want == 1).any()
        monkeypatch.setattr(E, "_CPU_STRIP_PIXELS", 1 << 62)
        whole = hdao(z.float(), normals=None if nrm is None else nrm.float(), **kw)
        monkeypatch.setattr(E, "_CPU_STRIP_PIXELS", small)
        torch.testing.assert_close(hdao(z, normals=nrm, **kw), want, rtol=0, atol=1e-12, msg=strip)
        assert torch.equal(hdao(z.float(), normals=None if nrm is None else nrm.float(), **kw), whole), strip


def _ulps(x: float, steps: range) -> list[float]:
    """float32 values ``steps`` units in the last place from float32 ``x``."""
    v = torch.tensor(x, dtype=torch.float32)
    out = []
    for k in steps:
        y = v.clone()
        for _ in range(abs(k)):
            y = torch.nextafter(y, torch.tensor(math.copysign(math.inf, k), dtype=torch.float32))
        out.append(float(y))
    return out


_ACC32, _REJ32 = (float(torch.tensor(v, dtype=torch.float32)) for v in (0.00312, 0.43))
# (wall Z, ridge Z): steps inside, beyond and behind the radii at Z = 10, and ridges at and a few
# float32 ulps either side of each radius below a wall at twice that radius (so that the step
# is exact and meets the radius exactly at 0 ulps).
_WALL_RIDGE = ([(10.0, 9.8), (10.0, 9.0), (10.0, 10.2)]
               + [(2 * _ACC32, r) for r in _ulps(_ACC32, range(-2, 3))]
               + [(2 * _REJ32, r) for r in _ulps(_REJ32, range(-2, 3))])


def _tile_stage(z, kernel_scale):
    """The tiles :func:`torch_hdao.hdao_skip.active_tiles` keeps for linear Z (B, 1, H, W),
    depth only, at the default radii: the tile stage alone, before the block stage."""
    pairs = valley_pairs(4, kernel_scale)
    accept, reject = torch.tensor(0.00312, dtype=z.dtype), torch.tensor(0.43, dtype=z.dtype)
    return S.active_tiles([z[:, 0]], pairs.reach, accept, reject, S.TILE_SIZE)


@pytest.mark.parametrize("reads", ["table", "texels"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kernel_scale", [(1.37, 0.81), (0.25, 1 / 3)])
def test_pixel_list_matches_shift_engine(monkeypatch, fresh_seed, dtype, reads, kernel_scale):
    """valley_units_at on random pixels (in random order, some repeated, in chunks of 7) of two
    sources of random depth with NaN and infinities, at non-integer scales (256x256's, where 27
    of the 80 pairs are distinct, and one where 68 are), reading a table of texel pairs or the
    texels one by one (each distinct pair once): the shift engine's sums at those pixels, bit for
    bit; and no pixel at all gives no sums."""
    from torch_hdao import hdao_engines as E

    monkeypatch.setattr(E, "_TABLE_TEXELS_PER_PIXEL", 1 << 40 if reads == "table" else 0)
    monkeypatch.setattr(E, "_DISTINCT_SHARE", 0.0 if reads == "table" else 1.0)

    g = torch.Generator().manual_seed(fresh_seed)
    pairs = valley_pairs(4, kernel_scale)
    reach = pairs.reach
    sources = [E.pad_edge(5 + 0.3 * torch.rand(2, 40, 53, generator=g, dtype=dtype), reach, reach, reach, reach)
               for _ in range(2)]
    holes = torch.rand(sources[0].shape, generator=g)
    sources[0][holes < 0.01] = float("nan")
    sources[1][holes > 0.99] = float("inf")
    accept, reject = torch.tensor(0.00312, dtype=dtype), torch.tensor(0.43, dtype=dtype)
    want = E.valley_units_shift(sources, pairs, reach, accept, reject)
    assert (want > 0).any() and (want == 0).any()
    b, y, x = (torch.randint(0, n, (300,), generator=g) for n in (2, 40, 53))
    _, hp, wp = sources[0].shape
    at = (b * hp + y + reach) * wp + x + reach
    got = E.valley_units_at([s.contiguous() for s in sources], at, pairs, accept, reject, chunk=7)
    assert got.dtype == dtype
    assert torch.equal(got, want[b, y, x])
    assert E.valley_units_at(sources, at[:0], pairs, accept, reject).shape == (0,)


def _force_pair_test(monkeypatch):
    """Skipping's pair test before every run of the engine on copies, whatever a sample says."""
    monkeypatch.setattr(S, "_PAIR_TEST_PIXELS", 0)
    monkeypatch.setattr(S, "_PAIR_TEST_UP_TO", 2.0)


@pytest.fixture(params=["strips", "tiles", "strips, blocks run", "tiles, blocks run", "strips, pair test",
                        "tiles, pair test"])
def block_test_path(request, monkeypatch):
    """Skipping's block test on the sources in strips (every row of tiles with an active tile,
    however small its strip) or on the tiles' copies (every tile, two tiles a chunk: so that the
    chunks where every tile runs whole and the others, and the test with and without its top-row
    pass, come in one call); the blocks left run pixel by pixel (the pixels that pass, as on
    these small scenes by default) or, with "blocks run", as blocks, and with "pair test" as
    blocks after the pair test (which these small scenes are below by default)."""
    if request.param.startswith("strips"):
        monkeypatch.setattr(S, "_DENSE_ROWS", 0.0)
        monkeypatch.setattr(S, "_STRIP_PIXELS", 0)
    else:
        monkeypatch.setattr(S, "_DENSE_ROWS", 2.0)
        monkeypatch.setattr(S, "_TILE_CHUNK_PIXELS", 2 * S.TILE_SIZE ** 2)
    monkeypatch.setattr(S, "_PIXELS_ALONE", 1 << 40 if request.param in ("strips", "tiles") else 0)
    if request.param.endswith("pair test"):
        _force_pair_test(monkeypatch)
    return request.param


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pair_test_is_its_definition(fresh_seed, dtype):
    """The pair test against its definition, pair by pair: a pixel of the copies passes exactly
    when some pattern pair (main texel a, twin texel b) of some source has fl(c - a) > accept and
    fl(c - b) > accept, in the copies' dtype; random depth near the accept radius (so that both
    answers come often), with +inf and -inf, at a non-integer scale and at one where gather
    locations read the same texels; and the pattern read in two parts gives the same."""
    g = torch.Generator().manual_seed(fresh_seed)
    for scale in ((1.37, 0.81), (0.25, 0.3)):
        pairs = valley_pairs(4, scale)
        reach, side, n = pairs.reach, 8, 5
        span = side + 2 * reach
        copies = [5 + 0.01 * torch.rand(span, span, n, generator=g, dtype=dtype) for _ in range(2)]
        holes = torch.rand(copies[0].shape, generator=g)
        copies[0][holes < 0.02] = math.inf
        copies[1][holes > 0.98] = -math.inf
        accept = torch.tensor(0.00312, dtype=dtype)
        want = torch.zeros(side, side, n, dtype=torch.bool)
        for src in copies:
            centre = src[reach : reach + side, reach : reach + side]
            for (ax, ay), (bx, by) in zip(pairs.main, pairs.twin):
                a = src[reach + ay : reach + ay + side, reach + ax : reach + ax + side]
                b = src[reach + by : reach + by + side, reach + bx : reach + bx + side]
                want |= ((centre - a) > accept) & ((centre - b) > accept)
        assert want.any() and not want.all()
        assert torch.equal(S._pairs_pass(copies, pairs, reach, accept, side), want)
        parts = S._pairs_pass(copies, pairs, reach, accept, side, 0, 5) | S._pairs_pass(copies, pairs, reach, accept,
                                                                                        side, 5)
        assert torch.equal(parts, want)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_too_near_texels_are_their_definition(fresh_seed, dtype):
    """The tiles' copies before the block test (_too_near_as_inf), texel by texel: a texel becomes
    +inf exactly when fl(min(c) - a) >= reject, with min(c) its square's least centre, in the
    copies' dtype; every other texel keeps its bits. Depth within a few reject radii of the
    centres (so that both answers come often), texels a float either side of the threshold, +inf
    and -inf (the copies' NaN) among the texels and the centres; squares with no such texel, a
    square at a time, and one square with such texels among several without (the two ways the
    function takes) go the same way; a square with NaN is left whole."""
    g = torch.Generator().manual_seed(fresh_seed)
    reach, side, n = 3, 4, 9
    span = side + 2 * reach
    reject = torch.tensor(0.43, dtype=dtype)
    aprons = 5 + 1.5 * torch.rand(span, span, n, generator=g, dtype=dtype)
    holes = torch.rand(aprons.shape, generator=g)
    aprons[holes < 0.02] = math.inf
    aprons[holes > 0.98] = -math.inf
    # Finite centres above much of their apron from square 2 on, one of them +inf.
    aprons[reach : reach + side, reach : reach + side, 2:] = 6 + 1.5 * torch.rand(side, side, n - 2, generator=g,
                                                                                  dtype=dtype)
    aprons[reach, reach, 4] = math.inf
    aprons[..., 0] = 5.0  # flat: nothing too near
    aprons[reach + 1, reach + 2, 1] = -math.inf  # a -inf centre: nothing too near
    # Texels at the threshold of square 3, a float either side of fl(min(c) - reject).
    least = aprons[reach : reach + side, reach : reach + side, 3].min()
    at = least - reject
    aprons[0, :3, 3] = torch.stack([at, torch.nextafter(at, at + 1), torch.nextafter(at, at - 1)])
    want = aprons.clone()
    for k in range(n):
        least = aprons[reach : reach + side, reach : reach + side, k].min()
        for y in range(span):
            for x in range(span):
                if least - aprons[y, x, k] >= reject:
                    want[y, x, k] = math.inf
    masked = want != aprons
    assert masked[..., 2:].any(0).any(0).all() and not masked[..., :2].any() and not masked.all()
    squares = aprons.permute(2, 0, 1)  # as _copies gathers them, squares outermost
    assert torch.equal(S._too_near_as_inf(squares.clone(), reach, side, reject), want.permute(2, 0, 1))
    for k in (0, 1, 2):  # one square at a time: with no such texel, and with some
        assert torch.equal(S._too_near_as_inf(squares[k : k + 1].clone(), reach, side, reject), want[..., k][None])
    few = torch.cat([squares[:1].expand(6, -1, -1), squares[2:3]])  # one square in 7 with such texels
    assert torch.equal(S._too_near_as_inf(few.clone(), reach, side, reject),
                       torch.cat([want[..., 0][None].expand(6, -1, -1), want[..., 2][None]]))
    # A NaN texel, in the apron or among the centres, leaves its square as it is (fewer texels
    # made +inf than the definition allows, never one more).
    for y, x in ((0, 1), (reach, reach + 1)):
        with_nan = squares.clone()
        with_nan[2:, y, x] = math.nan
        got = S._too_near_as_inf(with_nan.clone(), reach, side, reject)
        assert torch.equal(got[:2], want.permute(2, 0, 1)[:2])
        assert torch.equal(got[2:].nan_to_num(nan=-1.0), with_nan[2:].nan_to_num(nan=-1.0))


def test_too_near_texels_drop_blocks_between_nearer_slabs(monkeypatch):
    """A wall tile between two tiles of slab 1.0 nearer (beyond the reject radius), with a groove
    that makes it active, at kernel scale 3 (reach 24, so a pair of the wall tile's middle
    columns can have both texels on the slabs): its wall has pairs nearer by more than the accept
    radius on both sides, so the block test alone keeps its blocks; with the slabs' texels too
    near every centre of the tile (_too_near_as_inf) it drops them, and only the groove's blocks
    run. Output: skip=False's bit for bit, with and without."""
    monkeypatch.setattr(S, "_DENSE_ROWS", 2.0)  # the tiles' copies (the strips have no such step)
    z = torch.full((1, 1, 64, 160), 10.0)
    z[..., :, 32:64] = 9.0
    z[..., :, 96:128] = 9.0
    z[..., :, 80] = 10.2  # the groove, in block column 10
    kw = dict(convention="linear", kernel_scale=(3.0, 3.0))
    want = hdao(z, skip=False, **kw)
    assert bool((want[..., 80] < 1).all()) and bool((want[..., :, 64:80] == 1).all())
    blocks = {}
    for too_near in (False, True):
        monkeypatch.setattr(S, "_TOO_NEAR", too_near)
        ao, stats = hdao(z, return_stats=True, **kw)
        assert torch.equal(ao, want), too_near
        blocks[too_near] = stats.blocks_computed
    assert blocks[True] == 8 < blocks[False]  # the groove's column of blocks, then the wall's too


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_last_of_is_indexing_the_last_dimension(fresh_seed, dtype):
    """_last_of(x, pick), which the skipping stages use to pick squares out of their turned
    copies, against ``x[..., pick]``: indices (repeated and out of order) and bool masks (none,
    some, all), on a contiguous copy (its index_select path) and a permuted one (indexing);
    always a new tensor, ``x`` untouched."""
    g = torch.Generator().manual_seed(fresh_seed)
    x = torch.randn(6, 5, 11, generator=g, dtype=dtype)
    x[0, 0, 3] = math.nan
    before = x.clone()
    masks = [torch.zeros(11, dtype=torch.bool), torch.rand(11, generator=g) < 0.5, torch.ones(11, dtype=torch.bool)]
    indices = [torch.randint(0, 11, (7,), generator=g), torch.tensor([10, 0, 3, 3]), torch.arange(11)]
    for source in (x, x.permute(1, 0, 2)):
        for pick in masks + indices:
            got = S._last_of(source, pick)
            want = source[..., pick]
            assert got.shape == want.shape and got.dtype == dtype
            assert torch.equal(got.nan_to_num(nan=7.0), want.nan_to_num(nan=7.0))
            if got.numel():
                assert got.data_ptr() != source.data_ptr()
    assert torch.equal(x.nan_to_num(nan=7.0), before.nan_to_num(nan=7.0))


def test_block_test_is_its_definition(fresh_seed):
    """The block test's pixel bound against its definition, location by location over all 20 gather
    locations: a pixel passes exactly when fl(c - m) > accept for the least over the locations of
    m = max(min(main quad), min(twin quad)), or, where the two quads share their rows, of
    m = min(max(main row dy's minimum, twin row 1 - dy's), max(main row 1 - dy's, twin row dy's));
    at scales where locations read the same quads (256x256's) and where some share their rows
    (384x384's), with +-inf. Its first look, on every 4th row, passes exactly where
    fl(c - max(a, b)) > accept for some pair (a, b) of the first 2 locations, and only where the
    whole test passes."""
    g = torch.Generator().manual_seed(fresh_seed)
    accept = torch.tensor(0.00312)
    for scale, repeated, same_rows in (((0.25, 1 / 3), True, False), ((0.375, 0.5), False, True)):
        pairs = valley_pairs(4, scale)
        located = list(zip(pairs.main_quads, pairs.twin_quads))
        assert (len(set(located)) < len(located)) == repeated
        assert any(m[1] == t[1] for m, t in located) == same_rows
        reach, rows, cols, n = pairs.reach, 16, 12, 3
        aprons = 5 + 0.01 * torch.rand(rows + 2 * reach, cols + 2 * reach, n, generator=g)
        holes = torch.rand(aprons.shape, generator=g)
        aprons[holes < 0.01] = -math.inf
        aprons[holes > 0.99] = math.inf
        quad_min = S._quad_minima(aprons)

        def at(x, dx, dy, step=1):  # x's window at offset (dx, dy) from the centres
            return x[reach + dy : reach + dy + rows : step, reach + dx : reach + dx + cols]

        row_min = torch.minimum(aprons[:, :-1], aprons[:, 1:])  # each texel's with its right neighbour
        least = None
        for (mx, my), (tx, ty) in located:
            if my != ty:
                bound = torch.maximum(at(quad_min, mx, my), at(quad_min, tx, ty))
            else:
                bound = torch.minimum(torch.maximum(at(row_min, mx, my), at(row_min, tx, ty + 1)),
                                      torch.maximum(at(row_min, mx, my + 1), at(row_min, tx, ty)))
            least = bound if least is None else torch.minimum(least, bound)
        want = (at(aprons, 0, 0) - least) > accept
        assert want.any() and not want.all()
        whole = S._near_test(aprons, quad_min, pairs, reach, accept, (rows, cols))
        assert torch.equal(whole, want), scale
        first = torch.zeros(rows // 4, cols, n, dtype=torch.bool)
        for a, b, location in zip(pairs.main, pairs.twin, pairs.gather_index):
            if location < 2:
                first |= (at(aprons, 0, 0, 4) - torch.maximum(at(aprons, *a, 4), at(aprons, *b, 4))) > accept
        assert first.any() and not first.all()
        got = S._top_rows_pass([aprons], pairs, reach, accept, None, (rows, cols), 4)
        assert torch.equal(got, first), scale
        assert not (got & ~whole[::4]).any(), scale


@pytest.mark.parametrize("scene", ["spheres", "dome"])
@pytest.mark.parametrize("path", ["strips", "tiles"])
@pytest.mark.parametrize("with_normals", [False, True])
def test_pair_test_drops_convex_slopes(monkeypatch, fresh_seed, scene, path, with_normals):
    """Steep convex slopes, where the quads' minima pass: spheres in front of a wall (valleys only
    where two spheres or a sphere and the wall meet), or a dome towards the viewer with a groove
    in it (the block test runs its outer tiles whole, and the pair test turns them into the
    groove's blocks). The pair test computes fewer blocks (with random normals and the
    early-rejection test, no more), and the output is skip=False's bit for bit, with NaN holes, in
    float32 and float64."""
    g = torch.Generator().manual_seed(fresh_seed)
    h, w = 96, 128
    yy, xx = torch.arange(h, dtype=torch.float64)[:, None], torch.arange(w, dtype=torch.float64)[None, :]
    if scene == "spheres":
        z = torch.full((h, w), 10.0, dtype=torch.float64)
        for _ in range(6):
            cy, cx, r = (float(v) for v in torch.rand(3, generator=g, dtype=torch.float64))
            bulge = torch.sqrt((1 - ((yy - h * cy) ** 2 + (xx - w * cx) ** 2) / (10 + 30 * r) ** 2).clamp(min=0))
            z = torch.minimum(z, 10.0 - 2.0 * bulge)
    else:
        z = 8.0 + 3e-4 * (1 + torch.rand((), generator=g, dtype=torch.float64)) * ((yy - 48) ** 2 + (xx - 64) ** 2)
        z[10:20, 100] += 0.05
    z = z[None, None].clone()
    z[torch.rand(z.shape, generator=g) < 0.002] = math.nan
    normals = torch.nn.functional.normalize(torch.randn(1, 3, h, w, generator=g, dtype=torch.float64), dim=1)
    normals[..., : h // 2, :] = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)[:, None, None]
    monkeypatch.setattr(S, "_PIXELS_ALONE", 0)
    monkeypatch.setattr(S, "_WHOLE_AS_BLOCKS_VALUES", -1)  # the whole tiles run as tiles
    if path == "tiles":
        monkeypatch.setattr(S, "_DENSE_ROWS", 2.0)
    tested_sides = []
    pairs_pass = S._pairs_pass
    monkeypatch.setattr(S, "_pairs_pass", lambda copies, pairs, reach, accept, side, *a:
                        tested_sides.append(side) or pairs_pass(copies, pairs, reach, accept, side, *a))
    facing = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)[None, :, None, None].expand(1, 3, h, w)
    # (normals, options, whether the pair test must drop blocks). The random normals make the
    # normal-offset Z a noise that the pair test passes nearly everywhere, and the early-rejection
    # test rejects the half facing the camera: they leave it little to drop, on some seeds nothing
    # (20757281). Normals facing the camera without the rejection test make the offset Z the depth
    # moved towards the viewer, whose convex slopes the pair test drops as the depth's.
    cases = [(normals, {}, False), (facing, dict(normal_rejection=False), True)] if with_normals else [(None, {}, True)]
    for dtype in (torch.float32, torch.float64):
        for nrm, options, drops in cases:
            d, n = z.to(dtype), None if nrm is None else nrm.to(dtype)
            kw = dict(convention="linear", kernel_scale=(1.0, 1.0), **options)
            want = hdao(d, normals=n, skip=False, **kw)
            _, without = hdao(d, normals=n, return_stats=True, **kw)
            assert not tested_sides
            with monkeypatch.context() as m:
                _force_pair_test(m)
                ao, stats = hdao(d, normals=n, return_stats=True, **kw)
            assert torch.equal(ao, want)
            assert 0 < stats.blocks_computed <= without.blocks_computed
            assert stats.blocks_computed < without.blocks_computed or not drops
            assert (ao < 1).any()
            if scene == "dome":
                assert S.TILE_SIZE in tested_sides
            tested_sides.clear()


@pytest.mark.parametrize("deep", [False, True])
@pytest.mark.parametrize("wall, ridge", _WALL_RIDGE)
def test_apron_test_keeps_exactly_the_flat_tiles_that_can_hold_valleys(wall, ridge, deep):
    """Skipping's texel-by-texel stage on flat tiles: a 3x3-tile wall with two ridges in the side
    tile columns, within reach (scale 3: 22 texels) of the middle column's pixels on both sides.
    The middle column's flat tiles can hold a valley exactly when accept < wall - ridge < reject
    in float32 (then they do); the side tiles count when |wall - ridge| > accept. With ``deep``,
    strips far nearer than the wall (wall - 5) lie in the side tiles and the middle tiles'
    aprons: the bounds stage passes every tile, and the texel stage alone decides. The tile
    stage keeps those tiles, and the output is skip=False's bit for bit."""
    z = torch.full((1, 1, 96, 96), wall)
    z[..., :, 24:32] = ridge
    z[..., :, 64:72] = ridge
    if deep:
        z[..., :, 12:16] = wall - 5
        z[..., :, 80:84] = wall - 5
    kw = dict(convention="linear", kernel_scale=(3.0, 3.0))
    ao = hdao(z, **kw)
    gap = float(torch.tensor(wall) - torch.tensor(ridge))  # exact in float32 (Sterbenz)
    possible = _ACC32 < gap < _REJ32
    side_tiles = 6 if deep or abs(gap) > _ACC32 else 0  # not flat
    assert int(_tile_stage(z, (3.0, 3.0)).sum()) == side_tiles + 3 * possible
    assert torch.equal(ao, hdao(z, skip=False, **kw))
    assert bool((ao[..., 32:64, 32:64] < 1).any()) == possible


@pytest.mark.parametrize("wall, groove", [(10.0, 10.2), (10.0, 9.8), (10.0, 10.6)]
                         + [(_ACC32, g) for g in _ulps(2 * _ACC32, range(-2, 3))])
def test_block_stage_keeps_exactly_the_blocks_of_a_groove(wall, groove, block_test_path):
    """Skipping's block stage: a wall with one column deeper (a groove) or nearer (a ridge).
    Only the groove's pixels have texels nearer than themselves on both sides, so the 8x8 blocks
    computed are the groove's column of blocks exactly when fl(groove - wall) > accept in float32
    (a wall at the accept radius and grooves at twice it and a few ulps either side: the step is
    exact and meets the radius at 0 ulps), and none for a ridge. A second ridge in the same tiles
    makes the tile stage keep them. A groove deeper than the reject radius keeps its blocks (the
    test looks at the accept radius alone) and occludes nothing. Output: skip=False's bit for
    bit."""
    z = torch.full((1, 1, 64, 96), wall)
    z[..., :, 41] = groove  # in block column 5 of 12, tile column 1 of 3
    # A ridge in block column 7, beyond the reach (8 texels at scale 1) of column 41 and of block
    # column 5's pixels: its tiles are not flat, and it forms no valley.
    z[..., :, 60] = wall - 1
    kw = dict(convention="linear", kernel_scale=(1.0, 1.0))
    ao, stats = hdao(z, return_stats=True, **kw)
    step = float(torch.tensor(groove) - torch.tensor(wall))
    groove = step > _ACC32
    # The tile stage keeps the middle tile column whatever the groove (the ridge makes its tiles
    # not flat), and drops the right one (the ridge is nearer than the reject radius allows):
    # the block stage alone decides.
    tiles = torch.zeros(1, 2, 3, dtype=torch.bool)
    tiles[..., 1] = True
    assert torch.equal(_tile_stage(z, (1.0, 1.0)), tiles)
    assert stats.block_size == 8 and stats.blocks_computed == 8 * groove
    assert stats.tiles_computed == 2 * groove
    assert stats.computed_fraction == pytest.approx(8 * 64 * groove / (64 * 96))
    assert torch.equal(ao, hdao(z, skip=False, **kw))
    assert bool((ao[..., 41] < 1).all()) == (groove and step < _REJ32)
    assert torch.equal(ao[..., :41], torch.ones_like(ao[..., :41]))
    assert torch.equal(ao[..., 42:], torch.ones_like(ao[..., 42:]))


def test_tiles_with_most_blocks_active_run_whole(fresh_seed, block_test_path):
    """Camera-Z noise (valleys nearly everywhere) in two tiles of a wall, one with one 8x8 block
    left flat and one with two: at reach 8 (scale 1) a tile runs whole from 15 active blocks of
    16, so the first counts 16 blocks and the second its 14 (the pair test, tighter, may drop a
    noise block more). Output: skip=False's bit for bit."""
    g = torch.Generator().manual_seed(fresh_seed)
    z = torch.full((1, 1, 64, 96), 5.0)
    z[..., :32, :32] += 0.1 * torch.rand(32, 32, generator=g)
    z[..., 32:, 64:] += 0.1 * torch.rand(32, 32, generator=g)
    z[..., 8:16, 8:16] = 5.0  # flat, and deeper texels around it: no valley
    z[..., 40:48, 72:88] = 5.0
    kw = dict(convention="linear", kernel_scale=(1.0, 1.0))
    ao, stats = hdao(z, return_stats=True, **kw)
    assert stats.tiles_computed == 2
    if block_test_path.endswith("pair test"):
        assert 2 * 14 <= stats.blocks_computed <= 16 + 14
    else:
        assert stats.blocks_computed == 16 + 14
    assert torch.equal(ao, hdao(z, skip=False, **kw))
    assert torch.equal(ao[..., 8:16, 8:16], torch.ones(1, 1, 8, 8))


@pytest.mark.parametrize("slope", [0.01, -0.01, 0.3])
def test_block_stage_drops_slopes_where_quads_share_rows(slope, block_test_path):
    """At kernel scale 0.5 on y the pattern's y offset -1 is -0.5 texel, and four gather
    locations' main and twin quads share their rows (floor(o + 0.5) = floor(-o - 0.5)): their
    quads' minima would both lie in the row nearer the viewer and pass on a slope across the
    rows. A tilted plane (no valley anywhere) must still be dropped whole by the block stage, as
    at any other scale; output all 1, skip=False's bits."""
    pairs = valley_pairs(4, (0.375, 0.5))
    assert sum(m[1] == t[1] for m, t in zip(pairs.main_quads, pairs.twin_quads)) == 4
    y = torch.arange(64, dtype=torch.float32)[:, None]
    z = (10.0 + slope * y).expand(64, 96)[None, None].contiguous()
    kw = dict(convention="linear", kernel_scale=(0.375, 0.5))
    ao, stats = hdao(z, return_stats=True, **kw)
    assert stats.blocks_computed == 0 and stats.tiles_computed == 0
    assert torch.equal(ao, torch.ones_like(ao)) and torch.equal(ao, hdao(z, skip=False, **kw))


def test_block_stage_keeps_valleys_beside_nan(block_test_path):
    """A NaN texel next to a groove forms no valley in the pairs that read it, but the groove's
    other pairs still occlude: the block stage must not let the NaN hide them (a NaN-propagating
    quad minimum would). NaN and -inf centres form none. Output: skip=False's bit for bit, for
    both engines the skipping pass runs (which read the tiles' copies, NaN held as -inf)."""
    z = torch.full((1, 1, 64, 64), 10.0)
    z[..., :, 20] = 10.2
    z[..., 16:24, 21] = float("nan")
    z[..., 40:48, 52] = float("nan")  # a NaN hole in a flat area: no valley there
    z[..., 50:54, 52] = -float("inf")
    for engine in ENGINES:
        kw = dict(convention="linear", kernel_scale=(1.0, 1.0), engine=engine)
        ao, stats = hdao(z, return_stats=True, **kw)
        assert torch.equal(ao, hdao(z, skip=False, **kw)), engine
        assert bool((ao[..., 20] < 1).all())
        assert stats.blocks_computed < 64


@pytest.mark.parametrize("with_normals", [False, True])
def test_block_stage_on_random_patches_matches_skip_false(fresh_seed, with_normals, block_test_path):
    """Random patches of random depth (some with noise, NaN or infinities) on a wall, at a
    non-integer scale, depth only and with normals and early rejection: some blocks skipped, some
    computed, and the output is skip=False's bit for bit, in float32 and float64."""
    g = torch.Generator().manual_seed(fresh_seed)
    z = torch.full((2, 1, 120, 150), 6.0, dtype=torch.float64)
    for _ in range(14):
        b, y, x = (int(torch.randint(0, n, (1,), generator=g)) for n in (2, 110, 140))
        size = int(torch.randint(2, 20, (1,), generator=g))
        patch = z[b, 0, y : y + size, x : x + size]
        patch += torch.rand((), generator=g, dtype=torch.float64) - 0.5
        noisy = float(torch.rand((), generator=g) < 0.5)
        patch += noisy * 0.05 * torch.rand(patch.shape, generator=g, dtype=torch.float64)
    holes = torch.rand(z.shape, generator=g)
    z[holes < 0.002] = float("nan")
    z[(holes >= 0.002) & (holes < 0.003)] = float("inf")
    n = torch.nn.functional.normalize(torch.randn(2, 3, 120, 150, generator=g, dtype=torch.float64), dim=1)
    n[:, :, :60] = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)[:, None, None]  # equal: rejected
    normals = n if with_normals else None
    kw = dict(convention="linear", kernel_scale=(1.37, 0.81))
    for dtype in (torch.float32, torch.float64):
        nd = None if normals is None else normals.to(dtype)
        ao, stats = hdao(z.to(dtype), normals=nd, return_stats=True, **kw)
        assert torch.equal(ao, hdao(z.to(dtype), normals=nd, skip=False, **kw))
        assert 0 < stats.blocks_computed < stats.tiles_total * 16
        assert (ao < 1).any()


@pytest.mark.parametrize("scene", ["built-in", "built-in with normals", "noise tiles", "spheres"])
def test_gpu_tuning_on_cpu_equals_cpu_tuning(monkeypatch, fresh_seed, scene):
    """The branches the GPU takes (the valley test as comparisons, whole-image passes without the
    quad loop, the active tiles run whole without the block stage, the GPU's chunk sizes:
    ``hdao_engines._CPU_TUNING`` off), run on the CPU, where CI has no GPU: skip=True and
    skip=False give the CPU tuning's skip=False bits, on the built-in scene at 256x256 (depth
    only, and with its normals and early rejection), noise tiles and spheres, in float32; with
    chunks of three tiles too (several runs of the engine)."""
    from torch_hdao import bench
    from torch_hdao import hdao_engines as E

    seed = fresh_seed % 1000
    normals = None
    if scene.startswith("built-in"):
        s = scenes.render(256, 256, seed=seed)
        depth, normals = s.depth, (s.normals if scene.endswith("normals") else None)
    elif scene == "noise tiles":
        depth = bench.noise_tiles_depth(0.3, 256, 256, seed=seed).float()
    else:
        depth = bench.spheres_depth(0.07, 256, 256, seed=seed).float()
    want = hdao(depth, normals=normals, skip=False)
    assert (want < 1).any() and (want == 1).any()
    monkeypatch.setattr(E, "_CPU_TUNING", False)
    ao, stats = hdao(depth, normals=normals, return_stats=True)
    assert torch.equal(ao, want)
    assert 0 < stats.tiles_computed < stats.tiles_total
    assert stats.blocks_computed == stats.tiles_computed * 16  # whole tiles: no block stage
    assert torch.equal(hdao(depth, normals=normals, skip=False), want)
    monkeypatch.setattr(S, "_CHUNK_PIXELS_GPU", 3 * 60 * 60)  # a few tiles a chunk (their span is at most 60)
    assert torch.equal(hdao(depth, normals=normals), want)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_tile_stage_is_its_definition_texel_by_texel(monkeypatch, fresh_seed, dtype):
    """The tile stage against its definition, brute force: a tile counts exactly when a texel
    ``a`` of its apron (the tile grown by ``reach``, edges clamped) has ``fl(hi - a) > accept`` and
    ``fl(lo - a) < reject``, ``hi`` and ``lo`` its centres' bounds without NaN. The scene: a
    wall with patches nearer within the radii, nearer beyond them, behind it and noisy, and NaN,
    so that the block bounds drop some flat tiles, keep some and leave some to the texels."""
    g = torch.Generator().manual_seed(fresh_seed)
    z = torch.full((2, 200, 230), 10.0, dtype=dtype)
    for _ in range(24):
        b, y, x = (int(torch.randint(0, n, (1,), generator=g)) for n in (2, 196, 226))
        size = int(torch.randint(2, 12, (1,), generator=g))
        step = (-0.2, -3.0, 0.3, 0.0)[int(torch.randint(0, 4, (1,), generator=g))]
        z[b, y : y + size, x : x + size] += step + 0.01 * torch.rand(1, generator=g, dtype=dtype)
    z[torch.rand(z.shape, generator=g) < 0.001] = float("nan")
    reach, tile = 11, S.TILE_SIZE
    accept, reject = torch.tensor(0.00312, dtype=dtype), torch.tensor(0.43, dtype=dtype)
    flat_tiles, texel_tiles = [], []
    apron_test, texel_test = S._apron_test, S._texel_test
    monkeypatch.setattr(S, "_apron_test", lambda grid, flat, *a: flat_tiles.append(int(flat.sum()))
                        or apron_test(grid, flat, *a))
    monkeypatch.setattr(S, "_texel_test", lambda aprons, index, *a: texel_tiles.append(index[0].numel())
                        or texel_test(aprons, index, *a))
    active = S.active_tiles([z], reach, accept, reject, tile)

    grid = S.pad_to_tiles(z, reach, tile)
    hb, wb = active.shape[1:]
    core = grid[:, reach : reach + hb * tile, reach : reach + wb * tile].reshape(2, hb, tile, wb, tile)
    hi = core.nan_to_num(nan=-math.inf).amax((2, 4))[..., None, None]
    lo = core.nan_to_num(nan=math.inf).amin((2, 4))[..., None, None]
    aprons = S._tile_aprons(grid, reach, tile)  # (B, hb, wb, span, span)
    want = (((hi - aprons) > accept) & ((lo - aprons) < reject)).flatten(3).any(3)
    assert torch.equal(active, want)
    # Of the flat tiles the bounds stage left, some were decided texel by texel, some by the
    # block bounds.
    assert 0 < sum(texel_tiles) < sum(flat_tiles)


def test_apron_test_drops_tiles_beside_sky_and_nan():
    """Flat tiles beside a step larger than the reject radius (geometry in front of sky at the far
    plane) or beside NaN holes are not computed; the output is skip=False's bit for bit."""
    d = torch.ones(1, 1, 128, 128)  # NDC 1: the far plane
    d[..., 32:96, 32:96] = 0.99  # four tiles of camera Z ~9.9 in front of Z = 1000
    _, stats = hdao(d, return_stats=True, kernel_scale=(1.0, 1.0))
    assert stats.tiles_computed == 0
    assert torch.equal(hdao(d, kernel_scale=(1.0, 1.0)), hdao(d, skip=False, kernel_scale=(1.0, 1.0)))
    z = torch.full((1, 1, 96, 96), 10.0)
    z[..., :, 24:32] = float("nan")
    z[..., :, 64:72] = float("nan")
    ao, stats = hdao(z, return_stats=True, convention="linear", kernel_scale=(3.0, 3.0))
    assert stats.tiles_computed == 0 and torch.equal(ao, torch.ones_like(ao))


def _linear(z):
    return z[None, None].double()


@pytest.mark.parametrize("whole_image_above, bands", [(0.0, "tiles"), (1.0, "tiles"), (1.0, "bands"),
                                                      (1.0, "row bands")])
def test_rejection_factor_on_tiles_is_the_whole_images(monkeypatch, fresh_seed, whole_image_above, bands):
    """Skipping computes the early-rejection factor on the tiles that can hold a valley only:
    there it is the whole image's bit for bit (edges clamped as the image's, NaN normals
    included), elsewhere 1; above a fraction of active tiles it is the whole image's everywhere.
    Tile by tile, and in bands of rows of tiles computed as images (one band an image, or one a
    row of tiles), whose inactive tiles are 1 too."""
    from torch_hdao import hdao_engines as E

    monkeypatch.setattr(S, "_WHOLE_IMAGE_FACTOR", whole_image_above)
    monkeypatch.setattr(S, "_band_pays", lambda band, active: bands != "tiles")
    if bands == "row bands":
        monkeypatch.setattr(S, "_FACTOR_BAND_PIXELS", 1)
    g = torch.Generator().manual_seed(fresh_seed)
    n = torch.nn.functional.normalize(torch.randn(2, 3, 70, 100, generator=g), dim=1)
    n[:, :, 10:40, 20:60] = torch.tensor([0.0, 0.0, -1.0])[:, None, None]
    n[torch.rand(n.shape, generator=g) < 0.01] = float("nan")
    active = torch.rand(2, 3, 4, generator=g) < 0.5
    active[0, 0, 0] = active[1, 2, 3] = True  # the corners, which read clamped texels
    want = E.rejection_factor(n, torch.tensor(0.98))
    got = S.rejection_factor_on_tiles(n, active, torch.tensor(0.98))
    inside = active.repeat_interleave(32, 1).repeat_interleave(32, 2)[:, :70, :100]
    assert torch.equal(got[inside].nan_to_num(-1.0), want[inside].nan_to_num(-1.0))
    outside = want if whole_image_above == 0.0 else torch.ones_like(want)
    assert torch.equal(got[~inside].nan_to_num(-1.0), outside[~inside].nan_to_num(-1.0))
    assert torch.equal(S.accepted_tiles(got) & active, S.accepted_tiles(want) & active)
    # In whole tiles (as hdao takes it): the same, and 0.5 past the image.
    whole = S.rejection_factor_on_tiles(n, active, torch.tensor(0.98), beyond=0.5)
    assert torch.equal(whole.nan_to_num(-1.0), S.pad_to_whole_tiles(got, 32, 0.5).nan_to_num(-1.0))


def test_skipping_in_small_chunks_matches_skip_false(monkeypatch, fresh_seed):
    """Chunks of one tile (the apron test, the factor on tiles), of three tiles (the block test
    and whole tiles) and of three blocks (the blocks left), their copies made a tile or three
    blocks at a time, give skip=False's bits; on a GPU a chunk's apron copy stays within its
    bound whatever the reach."""
    monkeypatch.setattr(S, "_CHUNK_PIXELS", 200)
    monkeypatch.setattr(S, "_COPY_PIECE_VALUES", 2000)
    monkeypatch.setattr(S, "_TILE_CHUNK_PIXELS", 3 * S.TILE_SIZE**2)
    monkeypatch.setattr(S, "_WHOLE_IMAGE_FACTOR", 1.0)
    g = torch.Generator().manual_seed(fresh_seed)
    z = torch.full((2, 1, 90, 110), 4.0)
    z[:, :, 20:50, 10:70] += 0.2 * torch.rand(2, 1, 30, 60, generator=g)
    z[:, :, 60:, 80:] = 9.0  # a flat step beyond the reject radius: the apron test drops tiles
    n = torch.nn.functional.normalize(torch.randn(2, 3, 90, 110, generator=g), dim=1)
    kw = dict(convention="linear", kernel_scale=(1.1, 0.9))
    for normals in (None, n):
        ao, stats = hdao(z, normals=normals, return_stats=True, **kw)
        assert torch.equal(ao, hdao(z, normals=normals, skip=False, **kw))
        assert 3 < stats.blocks_computed < stats.tiles_total * 16
    for reach in (1, 14, 40):
        for side, channels in ((32, 1), (32, 3), (8, 1)):
            span = side + 2 * reach
            count = S._per_chunk(torch.device("cuda"), side, span, channels)
            assert count >= 1 and (count == 1 or count * channels * span * span <= S._CHUNK_PIXELS_GPU)


def test_flat_and_tilted_planes_are_unoccluded():
    """On any plane c - a and c - b cannot both be positive (z is linear, or convex where 1/z is
    linear), so AO = 1 - except within the pattern's reach of the border, where clamp-to-edge
    addressing (the spec's) folds the slope back and can form valleys."""
    h, w, reach = 64, 80, 8
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    flat = torch.full((h, w), 7.0, dtype=torch.float64)
    ramp = 3.0 + 0.05 * xs + 0.08 * ys  # linear camera Z
    inv = 1.0 / (0.2 + 0.001 * xs + 0.002 * ys)  # a real plane: 1/z linear in screen space
    for z in (flat, ramp, inv):
        for engine in ENGINES:
            ao = hdao(_linear(z), convention="linear", engine=engine, kernel_scale=(1.0, 1.0))
            inner = ao[..., reach:-reach, reach:-reach]
            assert torch.equal(inner, torch.ones_like(inner))
    ao = hdao(_linear(flat), convention="linear")
    assert torch.equal(ao, torch.ones_like(ao))  # a fronto-parallel plane: everywhere


def _crease_column_ao(e, k, acc=0.00312, rej=0.43, intensity=2.14):
    """By hand, from the table: a pixel e columns from the vertex of z = z0 - k |x - x0| has
    c - a = k (|e + dx| - |e|) for a texel dx columns away, and the twin sits at -dx (scale 1)."""
    comp_dx = {0: 0, 1: 1, 2: 1, 3: 0}  # x, y, z, w components: dx from the quad's top-left texel
    total = 0.0
    for g in range(20):
        for c in range(4):
            dx = PATTERN[g][0] + comp_dx[c]  # top-left texel floor(o + 0.5) = o at integer o
            to_main = k * (abs(e + dx) - abs(e))
            to_twin = k * (abs(e - dx) - abs(e))
            if acc < to_main < rej and acc < to_twin < rej:
                total += WEIGHTS[g][c]
    return 1 - min(1.0, intensity * total / (2 * TOTALS[3]))


@pytest.mark.parametrize("k", [0.04, 0.1])
def test_concave_crease_stated_occlusion(k):
    """A vertical concave crease (a room corner seen from inside): z = 5 - k |x - x0|."""
    h, w, x0 = 40, 60, 30
    xs = torch.arange(w, dtype=torch.float64).expand(h, w)
    z = 5.0 - k * (xs - x0).abs()
    cols = range(x0 - 12, x0 + 13)  # far enough from the border for clamping not to matter
    want = torch.tensor([_crease_column_ao(x - x0, k) for x in cols], dtype=torch.float64)
    assert want[12] < want[0] == 1.0  # the vertex is occluded, columns 12 away are not
    for engine in ENGINES:
        ao = hdao(_linear(z), convention="linear", engine=engine, kernel_scale=(1.0, 1.0))[0, 0]
        torch.testing.assert_close(ao[:, x0 - 12 : x0 + 13], want.expand(h, -1), rtol=0, atol=1e-12)


def test_single_step():
    """A step (two fronto-parallel planes): a valley needs both mirrored twins nearer than the
    centre, but across a straight edge one twin always lies on the centre's own level. So the
    depth test finds no valley anywhere: AO = 1 on both sides of the step."""
    h, w = 32, 48
    z = torch.full((h, w), 4.0, dtype=torch.float64)
    z[:, 24:] = 4.2
    for engine in ENGINES:
        ao = hdao(_linear(z), convention="linear", engine=engine, kernel_scale=(1.0, 1.0))
        assert torch.equal(ao, torch.ones_like(ao))


def test_groove_stated_occlusion():
    """A one-pixel groove 0.2 deeper: in it, every pair with dx != 0 is a valley (both twins on the
    rim, 0.2 nearer); pairs in the groove's own column are not."""
    h, w, x0 = 30, 41, 20
    z = torch.full((h, w), 4.0, dtype=torch.float64)
    z[:, x0] = 4.2
    comp_dx = {0: 0, 1: 1, 2: 1, 3: 0}
    total = sum(WEIGHTS[g][c] for g in range(20) for c in range(4) if PATTERN[g][0] + comp_dx[c] != 0)
    want = 1 - min(1.0, 2.14 * total / (2 * TOTALS[3]))
    for engine in ENGINES:
        ao = hdao(_linear(z), convention="linear", engine=engine, kernel_scale=(1.0, 1.0))[0, 0]
        torch.testing.assert_close(ao[:, x0], torch.full((h,), want, dtype=torch.float64), rtol=0, atol=1e-12)
        assert torch.equal(ao[:, x0 + 1 :], torch.ones_like(ao[:, x0 + 1 :]))


@pytest.mark.parametrize("strip_pixels", [1, 700, 1 << 40])
def test_rejection_factor_is_its_formula(monkeypatch, fresh_seed, strip_pixels):
    """The early-rejection factor in whole-image passes or in the CPU's strips of rows (down to
    one row a strip) against HDAO.md's formula in float64, loads clamped at the edges, NaN
    normals voting nothing: within float32 rounding (pixels with a dot within 1e-5 of the angle,
    where float32 may decide the other way, left out), and the strips the same bits as one
    pass."""
    from torch_hdao import hdao_engines as E
    from torch_hdao.pattern import REJECTION_OFFSETS

    g = torch.Generator().manual_seed(fresh_seed)
    n = torch.nn.functional.normalize(torch.randn(2, 3, 37, 53, generator=g), dim=1)
    n[:, :, 2:35, 5:48] = torch.tensor([0.0, 0.0, -1.0])[:, None, None]  # agreeing: f = 0.5 inside
    n[torch.rand(n.shape, generator=g) < 0.01] = float("nan")
    angle = torch.tensor(0.98)
    monkeypatch.setattr(E, "_FACTOR_STRIP_PIXELS", strip_pixels)
    got = E.rejection_factor(n, angle)
    monkeypatch.setattr(E, "_FACTOR_STRIP_PIXELS", 1 << 40)
    assert torch.equal(got, E.rejection_factor(n, angle))

    n64, h, w = n.double(), 37, 53
    ys, xs = torch.arange(h)[:, None], torch.arange(w)[None, :]

    def load(dx, dy):
        return n64[:, :, (ys + dy).clamp(0, h - 1), (xs + dx).clamp(0, w - 1)]

    s, near_angle = torch.zeros(2, h, w, dtype=torch.float64), torch.zeros(2, h, w, dtype=torch.bool)
    for px, py in REJECTION_OFFSETS:
        dot = (load(px, py) * load(-(px + 1), -(py + 1))).sum(1)
        s += torch.where(dot <= 0.98, 1 - dot.abs() / 4, 0.0)  # NaN compares false: no vote
        near_angle |= (dot - 0.98).abs() < 1e-5
    want = 0.5 + s / 4
    assert torch.allclose(got.double()[~near_angle], want[~near_angle], rtol=0, atol=1e-6)
    # The loads reach 9 texels.
    assert bool((got[:, 11:26, 14:39] == 0.5).all()) and bool((got > 0.5).any())


def test_early_rejection_skips_equal_normals():
    h, w, x0 = 64, 64, 20
    z = torch.full((h, w), 4.0, dtype=torch.float64)
    z[:, x0] = 4.2  # a groove that would occlude...
    n = torch.zeros(1, 3, h, w, dtype=torch.float64)
    n[:, 2] = -1.0  # ...but every normal is the same: the early-rejection test rejects every pixel
    ao, stats = hdao(_linear(z), normals=n, convention="linear", kernel_scale=(1.0, 1.0), return_stats=True)
    assert torch.equal(ao, torch.ones_like(ao))
    assert stats.tiles_computed == 0 and stats.tiles_total == 4
    # With the test off, the groove occludes.
    ao2 = hdao(_linear(z), normals=n, convention="linear", kernel_scale=(1.0, 1.0), normal_rejection=False)
    assert (ao2[0, 0, :, x0] < 1).all()


def test_early_rejection_factor_by_hand():
    """One pair of disagreeing normals: s = 1 - |dot| / 4, f = 0.5 + s / 4 scales the occlusion."""
    h, w = 40, 40
    y, x = 20, 20
    z = torch.full((h, w), 4.0, dtype=torch.float64)
    z[:, x] = 4.2
    n = torch.zeros(1, 3, h, w, dtype=torch.float64)
    n[:, 2] = -1.0
    # Tilt the normal read by pixel (x, y) at offset (1, 8): dot with its mirror's normal = -0.6.
    n[0, :, y + 8, x + 1] = torch.tensor([0.0, 0.8, -0.6], dtype=torch.float64)
    got = hdao(_linear(z), normals=n, convention="linear", kernel_scale=(1.0, 1.0), use_normals=False)
    s = 1 - 0.6 * 0.25
    f = 0.5 + s * 0.25
    comp_dx = {0: 0, 1: 1, 2: 1, 3: 0}
    total = sum(WEIGHTS[g][c] for g in range(20) for c in range(4) if PATTERN[g][0] + comp_dx[c] != 0)
    want = 1 - min(1.0, 2.14 * total * f / (2 * TOTALS[3]))
    assert got[0, 0, y, x].item() == pytest.approx(want, abs=1e-12)
    assert got[0, 0, y - 1, x].item() == 1.0  # this pixel's loads all agree: rejected


def test_batch_and_per_batch_planes():
    d0, n0, s = _noisy_scene(64, 96, seed=3)
    d1, n1, _ = _noisy_scene(64, 96, seed=4)
    depth = torch.cat([d0, d1])
    normals = torch.cat([n0, n1])
    near = torch.tensor([0.1, 0.2], dtype=torch.float64)
    far = torch.tensor([1000.0, 500.0], dtype=torch.float64)
    got = hdao(depth, normals=normals, near=near, far=far)
    for i in range(2):
        want = hdao_reference(depth[i : i + 1], normals[i : i + 1], near=near[i].item(), far=far[i].item())
        torch.testing.assert_close(got[i : i + 1], want, rtol=0, atol=1e-12)


def test_module_equals_functional_and_inputs_untouched():
    depth, normals, s = _noisy_scene(50, 70, seed=5)
    depth, normals = depth.float(), normals.float()
    d0, n0 = depth.clone(), normals.clone()
    m = HDAO(rings=3, near=s.near, far=s.far, intensity=3.0)
    assert torch.equal(m(depth, normals), hdao(depth, normals=normals, rings=3, near=s.near, far=s.far, intensity=3.0))
    assert torch.equal(depth, d0) and torch.equal(normals, n0)
    out = m(depth)
    assert out.shape == (1, 1, 50, 70) and out.dtype == torch.float32 and out.device == depth.device
    assert bool(((out >= 0) & (out <= 1)).all())


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_inputs_keep_dtype(dtype):
    depth, normals, s = _noisy_scene(40, 56, seed=6)
    out = hdao(depth.to(dtype), normals=normals.to(dtype), near=s.near, far=s.far)
    assert out.dtype == dtype
    want = hdao(depth.to(dtype).float(), normals=normals.to(dtype).float(), near=s.near, far=s.far)
    assert torch.equal(out, want.to(dtype))  # computed in float32 from the same values


def test_compile_fullgraph_shift():
    depth, normals, s = _noisy_scene(48, 64, seed=7)
    depth, normals = depth.float(), normals.float()
    # A fresh cache and static shapes: other tests compile hdao at other sizes in this process,
    # after which dynamo would retrace with symbolic shapes (slow to compile, same result).
    torch._dynamo.reset()
    compiled = torch.compile(hdao, fullgraph=True, dynamic=False)
    for nrm in (None, normals):  # rings=2 keeps the compile short; the code path is the same
        got = compiled(depth, normals=nrm, near=s.near, far=s.far, rings=2, engine="shift")
        want = hdao(depth, normals=nrm, near=s.near, far=s.far, rings=2, engine="shift")
        torch.testing.assert_close(got, want, rtol=0, atol=1e-6)


class _NoDataTensor(torch.Tensor):
    """A tensor whose data must not be touched: only metadata (shape, dtype, device) may be read."""

    _metadata = {"shape", "dtype", "device", "ndim", "dim", "size", "is_floating_point", "__get__"}

    @classmethod
    def __torch_function__(cls, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", "")
        if name not in cls._metadata:
            raise AssertionError(f"normals were read: {name}")
        with torch._C.DisableTorchFunctionSubclass():
            return func(*args, **(kwargs or {}))


def test_depth_only_never_reads_normals():
    depth = torch.rand(1, 1, 16, 16)
    normals = torch.rand(1, 3, 16, 16).as_subclass(_NoDataTensor)
    out = hdao(depth, normals=normals, use_normals=False, normal_rejection=False)
    assert torch.equal(out, hdao(depth))
    with pytest.raises(AssertionError, match="normals were read"):  # the trap works
        hdao(depth, normals=normals)


@pytest.mark.parametrize("call, exc, word", [
    (lambda d: hdao(d[:, :, :, :, None]), ValueError, "depth"),
    (lambda d: hdao(d.repeat(1, 2, 1, 1)), ValueError, "depth"),
    (lambda d: hdao(d.to(torch.int64)), TypeError, "depth"),
    (lambda d: hdao(d.bool()), TypeError, "depth"),
    (lambda d: hdao(d, normals=torch.rand(1, 2, 8, 8)), ValueError, "normals"),
    (lambda d: hdao(d, normals=torch.rand(2, 3, 8, 8)), ValueError, "normals"),
    (lambda d: hdao(d, normals=torch.rand(1, 3, 8, 9)), ValueError, "normals"),
    (lambda d: hdao(d, normals=torch.rand(1, 3, 8, 8, dtype=torch.float64)), TypeError, "normals"),
    (lambda d: hdao(d, rings=5), ValueError, "rings"),
    (lambda d: hdao(d, rings=0), ValueError, "rings"),
    (lambda d: hdao(d, rings=2.0), TypeError, "rings"),
    (lambda d: hdao(d, near=0.0), ValueError, "near"),
    (lambda d: hdao(d, near=2.0, far=1.0), ValueError, "far"),
    (lambda d: hdao(d, engine="cuda"), ValueError, "engine"),
    (lambda d: hdao(d, convention="gl"), ValueError, "convention"),
    (lambda d: hdao(d, kernel_scale=(1.0, 0.0)), ValueError, "kernel_scale"),
    (lambda d: hdao(d, kernel_scale=1.0), TypeError, "kernel_scale"),
    (lambda d: hdao(d, reject_radius=-1.0), ValueError, "reject_radius"),
    (lambda d: hdao(d, accept_radius=1.0, reject_radius=0.5), ValueError, "accept_radius"),
    (lambda d: hdao(d, use_normals=True), ValueError, "use_normals"),
    (lambda d: hdao(d, normal_rejection=True), ValueError, "normal_rejection"),
    (lambda d: hdao(d, skip=1), TypeError, "skip"),
    (lambda d: HDAO(rings=9), ValueError, "rings"),
    (lambda d: HDAO(engine="x"), ValueError, "engine"),
])
def test_bad_input(call, exc, word):
    with pytest.raises(exc, match=word):
        call(torch.rand(1, 1, 8, 8))
