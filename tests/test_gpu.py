"""CUDA tests (marker ``gpu``; skipped without a GPU): the Triton engine and PCF method.

Run through the device tool: ``python -m pytest -m gpu tests/test_gpu.py``.
"""

import pytest
import torch

from reduced_reference import hdao_reduced_reference
from reference import gaussian_taps, pcf_reference
from torch_hdao import hdao, pcf, scenes
from torch_hdao import triton_kernels as TK

pytestmark = pytest.mark.gpu


def _scene(h, w, seed, batch=1):
    s = scenes.render(h, w, seed=seed, batch=batch, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    z = s.camera_z * (1 + 1e-4 * torch.rand(s.camera_z.shape, generator=g, dtype=torch.float64))
    depth = (s.far / (s.far - s.near) * (1 - s.near / z)).clamp(0, 1)
    return depth.float().cuda(), s.normals.float().cuda(), s


# Each (shape, rings, normals, skip) is a kernel compile (about 5 s on the H100's host): the matrix
# covers every branch of the kernel (rings 1 and 4, depth only and normals, partial tiles, batches)
# and the whole file fits one device call.
@pytest.mark.parametrize("hw, batch", [((1080, 1920), 1), ((389, 500), 3)])
@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("rings", [1, 4])
def test_triton_equals_shift(hw, batch, with_normals, rings):
    depth, normals, s = _scene(*hw, seed=rings + 10 * batch, batch=batch)
    nrm = normals if with_normals else None
    want = hdao(depth, normals=nrm, near=s.near, far=s.far, rings=rings, engine="shift", skip=False)
    for skip in (True, False):
        for call in range(2):  # the second call takes the direct launch path
            got = hdao(depth, normals=nrm, near=s.near, far=s.far, rings=rings, engine="triton", skip=skip)
            assert torch.equal(got, want), f"skip={skip}, call {call}"
    assert (want < 1).any()


@pytest.mark.parametrize("hw, batch, with_normals", [((1080, 1920), 1, False), ((389, 500), 3, True)])
def test_reduced_precision_equals_its_definition(hw, batch, with_normals):
    """precision="reduced": the packed kernel (inline asm on sm_90) against the reduced test's
    definition on the CPU (tests/reduced_reference.py), bit for bit, with and without skipping;
    only valleys are added to the exact output."""
    depth, normals, s = _scene(*hw, seed=7 + batch, batch=batch)
    nrm = normals if with_normals else None
    want = hdao_reduced_reference(depth, nrm, near=s.near, far=s.far)
    exact = hdao(depth, normals=nrm, near=s.near, far=s.far, engine="triton")
    for skip in (True, False):
        got = hdao(depth, normals=nrm, near=s.near, far=s.far, engine="triton", skip=skip, precision="reduced")
        assert torch.equal(got.cpu(), want), f"skip={skip}"
    assert bool((want <= exact.cpu()).all()) and (want < 1).any()


@pytest.mark.parametrize("tiles_a_chunk", [None, 3])
def test_torch_engines_skip_on_cuda_equals_skip_false(monkeypatch, tiles_a_chunk):
    """The torch engines with skipping on CUDA (the tile test, then the active tiles run whole
    from their copies, in one chunk or in chunks of three tiles): skip=False's bits, depth only
    and with normals."""
    from torch_hdao import hdao_skip as S

    if tiles_a_chunk:
        monkeypatch.setattr(S, "_CHUNK_PIXELS_GPU", tiles_a_chunk * 60 * 60)  # (a tile's span is at most 60 here)
    depth, normals, s = _scene(300, 410, seed=3, batch=2)
    for engine in ("shift", "unfold"):
        for nrm in (None, normals):
            kw = dict(near=s.near, far=s.far, engine=engine)
            want = hdao(depth, normals=nrm, skip=False, **kw)
            assert torch.equal(hdao(depth, normals=nrm, **kw), want), (engine, nrm is None)
            assert (want < 1).any()


def test_triton_equals_shift_on_noise_and_odd_inputs():
    g = torch.Generator().manual_seed(5)
    # Uniform noise in camera Z: valleys everywhere, every pair's comparison exercised.
    z = (1.0 + 0.2 * torch.rand(2, 1, 203, 317, generator=g)).cuda()
    nrm = torch.nn.functional.normalize(torch.randn(2, 3, 203, 317, generator=g), dim=1).cuda()
    for opts in [dict(), dict(normals=nrm), dict(normals=nrm, use_normals=False), dict(rings=3, kernel_scale=(1.3, 2.2))]:
        want = hdao(z, convention="linear", engine="shift", **opts)
        got = hdao(z, convention="linear", engine="triton", **opts)
        assert torch.equal(got, want), opts
        assert (want < 1).float().mean() > 0.2
    # Non-contiguous (a strided view) and NaN / inf depth.
    view = z.transpose(2, 3).contiguous().transpose(2, 3)
    bad = z.clone()
    bad[0, 0, 10:20, 10:20] = float("nan")
    bad[1, 0, 50:60, 40:50] = float("inf")
    for zz in (view, bad):
        assert torch.equal(hdao(zz, convention="linear", engine="triton"), hdao(zz, convention="linear", engine="shift"))


def test_triton_kernel_scale_and_auto():
    depth, normals, s = _scene(300, 410, seed=3)
    # Each scale is a compile (its offsets are compile-time constants): with normals about a
    # minute on the H100's host, so one scale with normals and one without. (Both with normals,
    # this test had not finished within 215-300 s under 8 xdist workers in sessions 4 and 5.)
    for scale, nrm in [((0.7, 1.3), normals), ((2.5, 0.4), None)]:
        a = hdao(depth, normals=nrm, near=s.near, far=s.far, kernel_scale=scale, engine="shift")
        b = hdao(depth, normals=nrm, near=s.near, far=s.far, kernel_scale=scale, engine="triton")
        assert torch.equal(a, b)
    _, stats = hdao(depth, near=s.near, far=s.far, return_stats=True)
    assert stats.engine == "triton"
    half = hdao(depth.half(), near=s.near, far=s.far)
    assert half.dtype == torch.float16
    assert torch.equal(half, hdao(depth.half(), near=s.near, far=s.far, engine="shift"))


def test_augmentations_on_cuda():
    from torch_hdao.augment import RandomAmbientOcclusion, RandomCastShadow

    s = scenes.render(90, 120, seed=4, batch=2)
    ao = RandomAmbientOcclusion(p=1.0, intensity=(2.0, 2.0), reject_radius=(0.4, 0.4), rings=(4, 4))
    cs = RandomCastShadow(p=1.0, elevation=(40.0, 40.0), azimuth=(30.0, 30.0), size=(3, 3), strength=(0.5, 0.5))
    for aug, kw in [(ao, {}), (cs, dict(camera_matrix=s.intrinsics))]:
        cpu = aug(s.albedo, depth=s.camera_z, **kw)
        gpu = aug(s.albedo.cuda(), depth=s.camera_z.cuda(), **{k: v.cuda() for k, v in kw.items()})
        assert gpu.device.type == "cuda" and gpu.dtype == cpu.dtype
        torch.testing.assert_close(gpu.cpu(), cpu, rtol=0, atol=1e-4)
        assert (cpu < s.albedo).any()


def test_back_to_back_calls_with_dependent_launch():
    """HDAO_PDL / PCF_PDL (on by default on Hopper): calls issued back to back on other inputs,
    with no synchronisation between them, give each its own result. A kernel launched early must
    wait for the one before it (griddepcontrol.wait) before it reads or writes: each call's scratch
    is freed at once and the next call's allocation may reuse it."""
    depth, normals, s = _scene(270, 480, seed=3, batch=2)
    inputs = [(depth, normals), (depth.flip(-1).contiguous(), normals.flip(-1).contiguous()),
              (depth.flip(-2).contiguous(), None), (depth[:1].contiguous(), normals[:1].contiguous())]
    want = [hdao(d, normals=n, near=s.near, far=s.far, engine="shift", skip=False) for d, n in inputs]
    g = torch.Generator().manual_seed(3)
    maps = [torch.rand(2, 1, 128, 128, generator=g).cuda() for _ in range(3)]
    uvz = torch.rand(2, 3, 60, 80, generator=g).cuda()
    want_pcf = [pcf(m, uvz, size=8, kernel="gaussian", method="gather") for m in maps]
    assert TK.HDAO_PDL and TK.PCF_PDL
    for _ in range(3):
        torch.cuda.synchronize()
        got = [hdao(d, normals=n, near=s.near, far=s.far, engine="triton") for d, n in inputs]
        got_pcf = [pcf(m, uvz, size=8, kernel="gaussian", method="triton") for m in maps]
        torch.cuda.synchronize()
        assert all(torch.equal(a, b) for a, b in zip(got, want))
        assert max(float((a - b).abs().max()) for a, b in zip(got_pcf, want_pcf)) < 1e-6


@pytest.mark.parametrize("size", [2, 5, 8, 16])
@pytest.mark.parametrize("kind", ["uniform", "gaussian", "explicit"])
def test_pcf_triton_matches_reference(size, kind):
    g = torch.Generator().manual_seed(size)
    sm = torch.rand(2, 1, 70, 92, generator=g, dtype=torch.float64)
    uvz = torch.cat([torch.rand(2, 2, 33, 47, generator=g, dtype=torch.float64) * 1.4 - 0.2,
                     torch.rand(2, 1, 33, 47, generator=g, dtype=torch.float64)], 1)
    if kind == "explicit":
        w = torch.rand(size - 1, size - 1, generator=g, dtype=torch.float64)
        opts = dict(weights=w)
    elif kind == "gaussian":
        w, opts = gaussian_taps(size), dict(kernel="gaussian")
    else:
        w, opts = torch.ones(size - 1, size - 1, dtype=torch.float64), dict(kernel="uniform")
    sm32, uvz32 = sm.float(), uvz.float()
    want = pcf_reference(sm32.double(), uvz32.double(), size, w, 0.003)
    default_tile_x = TK.PCF_TILE_X
    # Receivers in tiles 16 wide (PCF_TILE_X, the default) and 8 wide and in raster order; at
    # N = 16, whose unrolled footprint compiles for ~50 s a configuration on the H100's host, the
    # default and raster.
    layouts = [(True, 16), (False, 0)]
    if size < 16:
        layouts += [(True, 0), (True, 8), (False, 16)]
    try:
        for skip, tile_x in layouts:
            TK.PCF_TILE_X = tile_x
            got = pcf(sm32.cuda(), uvz32.cuda(), size=size, depth_bias=0.003, method="triton", skip=skip, **opts)
            torch.testing.assert_close(got.cpu().double(), want, rtol=0, atol=1e-6)
    finally:
        TK.PCF_TILE_X = default_tile_x
    # Every receiver's footprint inside the map (u, v in [0.3, 0.7]), so the programs take the
    # unclamped footprint (PCF_INSIDE): bit for bit the clamped path's sums, and the reference's.
    # Not at N = 16, which PCF_INSIDE leaves clamped (two unrolled footprints compile ~3x longer).
    if size <= 8:
        inner = uvz32.clone()
        inner[:, :2] = 0.3 + 0.4 * torch.rand(2, 2, 33, 47, generator=g)
        want_inner = pcf_reference(sm32.double(), inner.double(), size, w, 0.003)
        default_inside = TK.PCF_INSIDE
        try:
            for skip in (True, False):
                TK.PCF_INSIDE = size
                got = pcf(sm32.cuda(), inner.cuda(), size=size, depth_bias=0.003, method="triton", skip=skip, **opts)
                TK.PCF_INSIDE = 0
                clamped = pcf(sm32.cuda(), inner.cuda(), size=size, depth_bias=0.003, method="triton", skip=skip,
                              **opts)
                assert torch.equal(got, clamped)
                torch.testing.assert_close(got.cpu().double(), want_inner, rtol=0, atol=1e-6)
        finally:
            TK.PCF_INSIDE = default_inside
    # The torch methods' fused form on CUDA (its GPU chunk size).
    got = pcf(sm32.cuda(), uvz32.cuda(), size=size, depth_bias=0.003, method="fused", **opts)
    torch.testing.assert_close(got.cpu().double(), want, rtol=0, atol=1e-5)
    _, stats = pcf(sm32.cuda(), uvz32.cuda(), size=size, return_stats=True, **opts)
    assert stats.method == "triton"
