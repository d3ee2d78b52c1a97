"""Numerical policy, edge shapes and property-based tests (hypothesis)."""

import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torch_hdao import camera_z, hdao, pcf, scenes, stress

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --- policy for non-finite and out-of-range values -------------------------------------------

@pytest.mark.parametrize("convention", ["d3d", "reversed", "opengl", "linear"])
def test_hdao_bad_values_stay_local_and_finite(convention):
    s = scenes.render(48, 64, seed=1, dtype=torch.float64)
    depth = {"d3d": s.depth, "reversed": 1 - s.depth, "opengl": 2 * s.depth - 1, "linear": s.camera_z}[convention]
    clean = hdao(depth, near=s.near, far=s.far, convention=convention, normals=s.normals)
    bad = depth.clone()
    spots = [(10, 10, math.nan), (20, 30, math.inf), (30, 50, -math.inf), (40, 12, 5.0), (5, 60, -3.0)]
    for y, x, v in spots:
        bad[0, 0, y, x] = v
    n_bad = s.normals.clone()
    n_bad[0, :, 25, 25] = math.nan
    out = hdao(bad, near=s.near, far=s.far, convention=convention, normals=n_bad)
    assert torch.isfinite(out).all() and ((out >= 0) & (out <= 1)).all()
    assert out[0, 0, 10, 10] == 1.0  # NaN depth: AO = 1
    # Far from every planted value (beyond the pattern's and the rejection loads' reach) nothing changed.
    far_mask = torch.ones(48, 64, dtype=torch.bool)
    for y, x, _ in spots + [(25, 25, 0)]:
        far_mask[max(0, y - 20) : y + 21, max(0, x - 20) : x + 21] = False
    assert torch.equal(out[0, 0][far_mask], clean[0, 0][far_mask])


def test_sky_and_near_plane_are_ordinary():
    d = torch.zeros(1, 1, 20, 20, dtype=torch.float64)
    d[..., 10:] = 1.0  # near plane left, far plane (sky) right
    out = hdao(d, near=0.1, far=1000.0)
    assert torch.equal(out, torch.ones_like(out))  # 999.9 apart: beyond the reject radius


def test_pcf_bad_values_stay_local_and_finite():
    g = torch.Generator().manual_seed(0)
    sm = torch.rand(1, 1, 32, 32, generator=g)
    uvz = torch.rand(1, 3, 16, 16, generator=g)
    clean = pcf(sm, uvz, size=4)
    bad_sm, bad_uvz = sm.clone(), uvz.clone()
    bad_sm[0, 0, 3, 3], bad_sm[0, 0, 30, 30] = math.nan, math.inf
    bad_uvz[0, :, 2, 2] = torch.tensor([math.nan, 0.5, 0.5])
    bad_uvz[0, :, 5, 5] = torch.tensor([math.inf, -math.inf, 0.5])
    bad_uvz[0, 2, 8, 8] = math.nan
    out = pcf(bad_sm, bad_uvz, size=4)
    assert torch.isfinite(out).all() and ((out >= 0) & (out <= 1)).all()
    assert out[0, 0, 2, 2] == 1.0 and out[0, 0, 8, 8] == 1.0  # NaN receivers: lit
    # +-inf coordinates clamp to the map's corner like any coordinate beyond the edge.
    corner = bad_uvz.clone()
    corner[0, :2, 5, 5] = torch.tensor([5.0, -5.0])
    assert out[0, 0, 5, 5] == pcf(bad_sm, corner, size=4)[0, 0, 5, 5]
    assert torch.equal(pcf(bad_sm, bad_uvz, size=4, skip=False), out)
    # Local: every other receiver whose footprint (texels within 2 of its sample point at size 4)
    # misses both bad texels, (3, 3) and (30, 30), is the clean map's answer.
    texel = uvz[0, :2] * 32 - 0.5  # (x, y) of each receiver's sample point
    far = torch.stack([(texel - c).abs().amax(0) > 4 for c in (3.0, 30.0)]).all(0)
    far[[2, 5, 8], [2, 5, 8]] = False
    assert far.sum() > 200 and (~far).sum() > 10
    assert torch.equal(out[0, 0][far], clean[0, 0][far])
    assert not torch.equal(out[0, 0], clean[0, 0])


# --- edge shapes -----------------------------------------------------------------------------

@pytest.mark.parametrize("hw", [(1, 1), (1, 17), (17, 1), (3, 5), (40, 2)])
def test_tiny_images(hw):
    h, w = hw
    d = torch.rand(2, 1, h, w) * 0.01 + 0.99
    n = torch.nn.functional.normalize(torch.randn(2, 3, h, w), dim=1)
    outs = [hdao(d, normals=n, engine=e, skip=k) for e in ("shift", "unfold", "index") for k in (True, False)]
    for o in outs:
        assert o.shape == (2, 1, h, w) and torch.equal(o, outs[0])
    v = pcf(torch.rand(2, 1, h, w), torch.rand(2, 3, h, w), size=5)
    assert v.shape == (2, 1, h, w)


def test_empty_batch():
    assert hdao(torch.rand(0, 1, 8, 8)).shape == (0, 1, 8, 8)
    for engine in ("shift", "unfold", "index"):
        assert hdao(torch.rand(0, 1, 8, 8), engine=engine, skip=False).shape == (0, 1, 8, 8), engine
    assert hdao(torch.rand(0, 1, 8, 8), normals=torch.rand(0, 3, 8, 8)).shape == (0, 1, 8, 8)
    assert pcf(torch.rand(0, 1, 8, 8), torch.rand(0, 3, 4, 4)).shape == (0, 1, 4, 4)
    # No rows or no columns: an empty AO too (and stats of no tiles), depth's dtype kept.
    for shape in ((2, 1, 0, 8), (2, 1, 8, 0)):
        for engine in ("shift", "unfold", "index"):
            for skip in (True, False):
                ao, stats = hdao(torch.rand(shape, dtype=torch.float64), engine=engine, skip=skip, return_stats=True)
                assert ao.shape == shape and ao.dtype == torch.float64, (shape, engine, skip)
                assert stats.tiles_total == 0 and stats.active_fraction == 1.0
        normals = torch.rand(shape[0], 3, *shape[2:])
        assert hdao(torch.rand(shape), normals=normals).shape == shape


def test_non_contiguous_and_channels_last():
    s = scenes.render(40, 52, seed=3)
    want = hdao(s.depth, normals=s.normals, near=s.near, far=s.far)
    wide = torch.cat([s.depth, s.depth], -1)[..., ::2]  # a strided view
    assert not wide.is_contiguous()
    cl_n = s.normals.contiguous(memory_format=torch.channels_last)
    got = hdao(s.depth.contiguous(memory_format=torch.channels_last), normals=cl_n, near=s.near, far=s.far)
    assert torch.equal(got, want)
    assert torch.equal(hdao(wide, near=s.near, far=s.far), hdao(wide.contiguous(), near=s.near, far=s.far))
    sm = torch.rand(1, 1, 20, 20)
    uvz = torch.rand(1, 3, 10, 10)
    assert torch.equal(pcf(sm.contiguous(memory_format=torch.channels_last), uvz.contiguous(memory_format=torch.channels_last)),
                       pcf(sm, uvz))


# --- bad arguments ---------------------------------------------------------------------------

@pytest.mark.parametrize("call, exc, word", [
    (lambda: hdao(torch.rand(1, 1, 4, 4), near=torch.tensor([0.1, 0.2])), ValueError, "near"),
    (lambda: hdao(torch.rand(2, 1, 4, 4), far=torch.tensor([1.0, 0.05]), near=0.1), ValueError, "far"),
    (lambda: hdao(torch.rand(1, 1, 4, 4), intensity=-1.0), ValueError, "intensity"),
    (lambda: hdao(torch.rand(1, 1, 4, 4), normal_scale="a"), TypeError, "normal_scale"),
    (lambda: hdao(torch.rand(1, 1, 4, 4), rings=True), TypeError, "rings"),
    (lambda: hdao([[0.5]]), TypeError, "depth"),
    (lambda: camera_z(torch.rand(1, 1, 2, 2), 0.1, 1.0, dtype=torch.int32), TypeError, "dtype"),
    (lambda: pcf(torch.rand(1, 1, 4, 4), torch.rand(1, 3, 4, 4).half()), TypeError, "dtype"),
    (lambda: pcf(torch.rand(1, 1, 4, 4), torch.rand(1, 3, 4, 4), size=3, weights=torch.ones(3, 3)), ValueError, "weights"),
    (lambda: pcf(torch.rand(1, 1, 0, 4), torch.rand(1, 3, 4, 4)), ValueError, "shadow_map"),
])
def test_bad_arguments_name_the_argument(call, exc, word):
    with pytest.raises(exc, match=word):
        call()


# --- the stress tool -------------------------------------------------------------------------

def test_stress_tool_small(tmp_path):
    records = stress.run(height=24, width=32)
    assert len(records) == len(stress.RATIOS) * 4 * 4
    table = stress.write(records, tmp_path, "python -m torch_hdao.stress")
    assert (tmp_path / "stress.json").exists() and "valley flips" in table
    for r in records:
        assert not r["non_finite"]
        assert r["pcf_flip_rate"] == 0.0  # the compare threshold is rounded exactly
        if r["dtype"] != "float64" and r["convention"] != "linear":
            assert r["camera_z_rel_err"] < 4 * 2**-24  # a few float32 ulps at every ratio
        if r["far_over_near"] == 1e4 and r["dtype"] == "float32":
            assert r["valley_flip_rate"] <= 1e-4


# --- properties (hypothesis) -----------------------------------------------------------------

grid_depth = st.lists(st.integers(0, 4096), min_size=12 * 14, max_size=12 * 14)


def _grid(values, base=4.0):
    """Depths on a 2**-10 grid: differences and shifts are exact in float64."""
    return (base + torch.tensor(values, dtype=torch.float64).view(1, 1, 12, 14) / 1024.0)


@SETTINGS
@given(grid_depth, st.integers(-2048, 2048), st.sampled_from([1, 2, 3, 4]))
def test_constant_offset_changes_nothing(values, shift, rings):
    z = _grid(values)
    a = hdao(z, convention="linear", rings=rings, kernel_scale=(1.0, 1.0))
    b = hdao(z + shift / 1024.0, convention="linear", rings=rings, kernel_scale=(1.0, 1.0))
    assert torch.equal(a, b)


@SETTINGS
@given(grid_depth, st.floats(0.0, 5.0), st.floats(0.0, 5.0))
def test_range_and_intensity_monotone(values, i1, i2):
    z = _grid(values)
    lo, hi = sorted((i1, i2))
    a = hdao(z, convention="linear", intensity=lo)
    b = hdao(z, convention="linear", intensity=hi)
    assert ((a >= 0) & (a <= 1)).all() and (b <= a).all()


@SETTINGS
@given(st.floats(1.0, 50.0), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.sampled_from([1, 4]))
def test_planes_unoccluded_away_from_border(z0, gx, gy, rings):
    h, w, reach = 30, 34, 8
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    z = (z0 + gx * xs + gy * ys).clamp(min=0.5)[None, None]
    if not bool((z > 0.5).all()):
        return
    out = hdao(z, convention="linear", rings=rings, kernel_scale=(1.0, 1.0))
    inner = out[..., reach:-reach, reach:-reach]
    assert torch.equal(inner, torch.ones_like(inner))


@SETTINGS
@given(st.integers(0, 2**31 - 1), st.sampled_from([1, 3, 4]), st.booleans())
def test_engines_agree_on_drawn_inputs(seed, rings, with_normals):
    g = torch.Generator().manual_seed(seed)
    z = 3 + 0.05 * torch.rand(1, 1, 19, 23, generator=g, dtype=torch.float64)
    n = torch.nn.functional.normalize(torch.randn(1, 3, 19, 23, generator=g, dtype=torch.float64), dim=1) if with_normals else None
    outs = [hdao(z.float(), normals=None if n is None else n.float(), convention="linear", rings=rings, engine=e, skip=k)
            for e in ("shift", "unfold", "index") for k in (True, False)]
    assert all(torch.equal(o, outs[0]) for o in outs)


@SETTINGS
@given(st.integers(0, 2**31 - 1), st.integers(2, 9), st.sampled_from(["uniform", "gaussian"]))
def test_pcf_methods_agree_and_bounds(seed, size, kernel):
    g = torch.Generator().manual_seed(seed)
    sm = 0.2 + 0.6 * torch.rand(1, 1, 13, 11, generator=g, dtype=torch.float64)
    uv = torch.rand(1, 2, 5, 7, generator=g, dtype=torch.float64) * 1.4 - 0.2
    z = torch.rand(1, 1, 5, 7, generator=g, dtype=torch.float64)
    uvz = torch.cat([uv, z], 1)
    outs = [pcf(sm, uvz, size=size, kernel=kernel, method=m, skip=k)
            for m in ("reference", "decomposed", "gather", "fused") for k in (True, False)]
    for o in outs:
        torch.testing.assert_close(o, outs[0], rtol=0, atol=1e-12)
    front = torch.cat([uv, torch.full_like(z, 0.1)], 1)
    behind = torch.cat([uv, torch.full_like(z, 0.9)], 1)
    torch.testing.assert_close(pcf(sm, front, size=size, kernel=kernel), torch.ones(1, 1, 5, 7, dtype=torch.float64), rtol=0, atol=1e-12)
    assert torch.equal(pcf(sm, behind, size=size, kernel=kernel), torch.zeros(1, 1, 5, 7, dtype=torch.float64))
