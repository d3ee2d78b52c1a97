import math

import pytest
import torch

from reference import camera_z_spec
from torch_hdao import camera_z


def _ndc(z, near, far, convention):
    """NDC depth of camera Z per convention, float64, from the textbook projections."""
    q = far / (far - near)
    d3d = q * (1 - near / z)
    if convention == "d3d":
        return d3d
    if convention == "reversed":
        return 1 - d3d
    if convention == "opengl":
        return (far + near) / (far - near) - 2 * far * near / ((far - near) * z)
    return z


@pytest.mark.parametrize("convention", ["d3d", "reversed", "opengl", "linear"])
def test_round_trip_float64(convention, fresh_seed):
    g = torch.Generator().manual_seed(fresh_seed)
    near, far = 0.1, 1000.0
    z = near + (far - near) * torch.rand(2, 1, 17, 23, generator=g, dtype=torch.float64)
    d = _ndc(z, near, far, convention)
    got = camera_z(d, near, far, convention)
    assert got.dtype == torch.float64
    # d carries a rounding of relative size 1e-16, amplified by dz/dd * d / z <= far / near.
    torch.testing.assert_close(got, z, rtol=1e-16 * far / near * 8, atol=0)


def test_planes_and_spec_formula():
    d = torch.tensor([0.0, 0.25, 0.5, 0.999, 1.0], dtype=torch.float64).view(1, 1, 1, 5)
    for near, far in [(0.1, 1000.0), (1.0, 2.0), (0.01, 1e6)]:
        got = camera_z(d, near, far)
        assert got[..., 0].item() == pytest.approx(near, rel=1e-15)
        assert got[..., -1].item() == pytest.approx(far, rel=1e-15)
        torch.testing.assert_close(got, camera_z_spec(d, near, far), rtol=1e-9 * far / near, atol=0)
    rev = camera_z(1 - d, 0.1, 1000.0, "reversed")
    torch.testing.assert_close(rev, camera_z(d, 0.1, 1000.0), rtol=1e-12, atol=0)
    gl = camera_z(2 * d - 1, 0.1, 1000.0, "opengl")
    torch.testing.assert_close(gl, camera_z(d, 0.1, 1000.0), rtol=1e-12, atol=0)


def test_per_batch_near_far():
    d = torch.rand(3, 1, 4, 5, dtype=torch.float64)
    near = torch.tensor([0.1, 0.5, 2.0])
    far = torch.tensor([10.0, 100.0, 1000.0])
    got = camera_z(d, near, far)
    for i in range(3):
        want = camera_z_spec(d[i : i + 1], near[i].item(), far[i].item())
        torch.testing.assert_close(got[i : i + 1], want, rtol=1e-10, atol=0)
    # A float for one plane and a tensor for the other broadcast too.
    torch.testing.assert_close(camera_z(d, 0.1, far), torch.cat(
        [camera_z_spec(d[i : i + 1], 0.1, far[i].item()) for i in range(3)]), rtol=1e-10, atol=0)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32])
def test_dtype_kept_and_float32_accuracy(dtype):
    d = torch.linspace(0, 1, 1001).view(1, 1, 1, -1).to(dtype)
    got = camera_z(d, 0.1, 1000.0)
    assert got.dtype == dtype
    want = camera_z_spec(d.double(), 0.1, 1000.0)
    rel = ((camera_z(d, 0.1, 1000.0, dtype=torch.float32).double() - want) / want).abs().max().item()
    assert rel < 4 * 2.0**-24  # a few float32 ulps at every depth


def test_input_untouched_and_not_aliased():
    d = torch.rand(1, 1, 3, 3)
    before = d.clone()
    out = camera_z(d, 0.1, 10.0, "linear")
    out += 1
    assert torch.equal(d, before)


@pytest.mark.parametrize("kwargs, exc, word", [
    (dict(near=0.0, far=1.0), ValueError, "near"),
    (dict(near=-1.0, far=1.0), ValueError, "near"),
    (dict(near=1.0, far=1.0), ValueError, "far"),
    (dict(near=1.0, far=math.inf), ValueError, "far"),
    (dict(near=0.1, far=10.0, convention="vulkan"), ValueError, "convention"),
    (dict(near=torch.tensor([0.1, 0.2]), far=10.0), ValueError, "near"),
    (dict(near="0.1", far=10.0), TypeError, "near"),
])
def test_bad_arguments(kwargs, exc, word):
    with pytest.raises(exc, match=word):
        camera_z(torch.rand(3, 1, 2, 2), **kwargs)


def test_bad_depth():
    with pytest.raises(TypeError, match="depth"):
        camera_z(torch.ones(1, 1, 2, 2, dtype=torch.int32), 0.1, 1.0)
    with pytest.raises(ValueError, match="depth"):
        camera_z(torch.ones(2, 2), 0.1, 1.0)
