"""CUDA tests (marker ``gpu``; skipped without a GPU): the Triton engine and PCF method.

Run through the device tool: ``python -m pytest -m gpu tests/test_gpu.py``.
"""

import pytest
import torch

from reference import gaussian_taps, pcf_reference
from torch_hdao import hdao, pcf, scenes

pytestmark = pytest.mark.gpu


def _scene(h, w, seed, batch=1):
    s = scenes.render(h, w, seed=seed, batch=batch, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    z = s.camera_z * (1 + 1e-4 * torch.rand(s.camera_z.shape, generator=g, dtype=torch.float64))
    depth = (s.far / (s.far - s.near) * (1 - s.near / z)).clamp(0, 1)
    return depth.float().cuda(), s.normals.float().cuda(), s


@pytest.mark.parametrize("hw, batch", [((768, 1024), 1), ((1080, 1920), 1), ((389, 500), 3), ((700, 1300), 2)])
@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("rings", [1, 2, 3, 4])
def test_triton_equals_shift(hw, batch, with_normals, rings):
    depth, normals, s = _scene(*hw, seed=rings + 10 * batch, batch=batch)
    nrm = normals if with_normals else None
    want = hdao(depth, normals=nrm, near=s.near, far=s.far, rings=rings, engine="shift", skip=False)
    for skip in (True, False):
        got = hdao(depth, normals=nrm, near=s.near, far=s.far, rings=rings, engine="triton", skip=skip)
        assert torch.equal(got, want), f"skip={skip}"
    assert (want < 1).any()


def test_triton_kernel_scale_and_auto():
    depth, normals, s = _scene(300, 410, seed=3)
    for scale in [(0.7, 1.3), (2.5, 0.4)]:
        a = hdao(depth, normals=normals, near=s.near, far=s.far, kernel_scale=scale, engine="shift")
        b = hdao(depth, normals=normals, near=s.near, far=s.far, kernel_scale=scale, engine="triton")
        assert torch.equal(a, b)
    _, stats = hdao(depth, near=s.near, far=s.far, return_stats=True)
    assert stats.engine == "triton"
    assert hdao(depth.half(), near=s.near, far=s.far).dtype == torch.float16


@pytest.mark.parametrize("size", [2, 3, 5, 8, 11, 16])
@pytest.mark.parametrize("kind", ["uniform", "gaussian", "explicit"])
def test_pcf_triton_matches_reference(size, kind):
    g = torch.Generator().manual_seed(size)
    sm = torch.rand(2, 1, 70, 90, generator=g, dtype=torch.float64)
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
    for skip in (True, False):
        got = pcf(sm32.cuda(), uvz32.cuda(), size=size, depth_bias=0.003, method="triton", skip=skip, **opts)
        torch.testing.assert_close(got.cpu().double(), want, rtol=0, atol=1e-6)
    _, stats = pcf(sm32.cuda(), uvz32.cuda(), size=size, return_stats=True, **opts)
    assert stats.method == "triton"
