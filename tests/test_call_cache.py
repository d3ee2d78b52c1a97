"""The Triton path's call cache in ``hdao``: a repeated call skips the checks and the engine choice,
and nothing that differs from a call that passed them does. The kernels are replaced by a
stand-in that records its arguments (no GPU, no Triton needed); ``test_triton_interpret.py`` and
``test_gpu.py`` run the real kernels through the same path."""

import importlib

import pytest
import torch

from torch_hdao import triton_kernels as TK

# The module, not the function that torch_hdao exports under the same name.
hdao_module = importlib.import_module("torch_hdao.hdao")


@pytest.fixture
def kernels(monkeypatch):
    """hdao's Triton path with a stand-in for the kernels: AO = 0.5 everywhere, every tile computed."""
    calls = []

    def hdao_launcher(depth, normals, planes, rings, scale, **kw):
        def launch(depth, normals):
            calls.append(dict(depth=depth, normals=normals, planes=planes, rings=rings, scale=scale, **kw))
            b, _, h, w = depth.shape
            tiles = b * -(-h // kw["tile"]) * -(-w // kw["tile"])
            return torch.full_like(depth, 0.5), torch.ones(tiles, dtype=torch.int8)
        return launch

    monkeypatch.setattr(TK, "usable", lambda device: True)
    monkeypatch.setattr(TK, "hdao_launcher", hdao_launcher)
    checks = []
    real_check = hdao_module._check_hdao_args
    monkeypatch.setattr(hdao_module, "_check_hdao_args", lambda *a: (checks.append(a), real_check(*a)))
    hdao_module._TRITON_CALLS.clear()
    yield calls, checks
    hdao_module._TRITON_CALLS.clear()


def test_repeated_call_skips_the_checks_with_the_same_result(kernels):
    calls, checks = kernels
    depth = torch.rand(2, 1, 40, 70)
    first = hdao_module.hdao(depth, engine="triton", near=0.2, far=50.0, rings=3)
    second = hdao_module.hdao(torch.rand(2, 1, 40, 70), engine="triton", near=0.2, far=50.0, rings=3)
    assert len(checks) == 1 and len(calls) == 2
    assert torch.equal(first, second) and first.shape == depth.shape
    # The second call's kernel arguments are the first's (bar the tensor), planes and thresholds included.
    a, b = ({k: v for k, v in c.items() if k != "depth"} for c in calls)
    assert a == b and a["rings"] == 3 and a["accept"] == TK.f32(0.00312)
    ao, stats = hdao_module.hdao(depth, engine="triton", near=0.2, far=50.0, rings=3, return_stats=True)
    ao, stats = hdao_module.hdao(depth, engine="triton", near=0.2, far=50.0, rings=3, return_stats=True)
    assert stats.tiles_total == stats.tiles_computed == 2 * 2 * 3 and stats.engine == "triton"


@pytest.mark.parametrize("change, error", [
    (dict(rings=5), ValueError),
    (dict(rings=4.0), TypeError),  # equal to 4, but not an int
    (dict(skip=1), TypeError),  # equal to True
    (dict(near=60.0), ValueError),  # near > far
    (dict(engine="triton2"), ValueError),
    (dict(use_normals=True), ValueError),  # no normals passed
])
def test_a_call_differing_from_a_passed_one_is_checked(kernels, change, error):
    calls, checks = kernels
    depth = torch.rand(1, 1, 33, 33)
    options = dict(engine="triton", near=0.2, far=50.0, rings=4, skip=True)
    hdao_module.hdao(depth, **options)
    hdao_module.hdao(depth, **options)
    with pytest.raises(error):
        hdao_module.hdao(depth, **(options | change))


def test_tensor_shapes_and_dtypes_are_part_of_the_key(kernels):
    calls, checks = kernels
    hdao_module.hdao(torch.rand(1, 1, 33, 33), engine="triton")
    with pytest.raises(ValueError, match="depth"):
        hdao_module.hdao(torch.rand(1, 2, 33, 33), engine="triton")  # two channels
    with pytest.raises(ValueError, match="normals"):
        hdao_module.hdao(torch.rand(1, 1, 33, 33), normals=torch.rand(1, 3, 32, 33), engine="triton")
    hdao_module.hdao(torch.rand(1, 1, 33, 33).half(), engine="triton")
    hdao_module.hdao(torch.rand(1, 1, 33, 66)[..., ::2], engine="triton")  # another stride
    assert len(checks) == 5 and len(calls) == 3


def test_tensor_planes_and_list_options_are_never_cached(kernels):
    calls, checks = kernels
    depth = torch.rand(2, 1, 33, 33)
    for _ in range(2):
        hdao_module.hdao(depth, engine="triton", near=torch.tensor([0.1, 0.2]), far=torch.tensor([9.0, 8.0]))
        hdao_module.hdao(depth, engine="triton", kernel_scale=[1.0, 1.0])
    assert len(checks) == 4 and len(calls) == 4 and not hdao_module._TRITON_CALLS
    # No key at all: a tensor's == is elementwise, so it is never compared with a cached key.
    assert hdao_module._triton_call_key(depth, None, (torch.tensor([0.1, 0.2]), 1000.0, 4)) is None
    assert hdao_module._triton_call_key(depth, None, (0.1, 1000.0, torch.tensor(4))) is None


pcf_module = importlib.import_module("torch_hdao.pcf")


@pytest.fixture
def pcf_kernels(monkeypatch):
    """pcf's Triton path with a stand-in for the kernels: visibility 0.25, every receiver filtered."""
    calls = []

    def pcf_launcher(shadow_map, uvz, W, depth_bias, skip, factors):
        def launch(shadow_map, uvz):
            calls.append(dict(shadow_map=shadow_map, uvz=uvz, W=W, depth_bias=depth_bias, skip=skip, factors=factors))
            b, _, h, w = uvz.shape
            return torch.full((b, 1, h, w), 0.25, dtype=uvz.dtype), torch.ones(b * h * w, dtype=torch.int32)
        return launch

    monkeypatch.setattr(TK, "usable", lambda device: True)
    monkeypatch.setattr(TK, "pcf_launcher", pcf_launcher)
    checks = []
    real_check = pcf_module._check_pcf_options
    monkeypatch.setattr(pcf_module, "_check_pcf_options", lambda *a: (checks.append(a), real_check(*a)))
    pcf_module._TRITON_CALLS.clear()
    yield calls, checks
    pcf_module._TRITON_CALLS.clear()


def test_pcf_repeated_call_skips_the_checks_with_the_same_result(pcf_kernels):
    calls, checks = pcf_kernels
    sm, uvz = torch.rand(2, 1, 16, 16), torch.rand(2, 3, 9, 7)
    options = dict(size=6, kernel="gaussian", depth_bias=1e-3, method="triton")
    first = pcf_module.pcf(sm, uvz, **options)
    second = pcf_module.pcf(torch.rand(2, 1, 16, 16), torch.rand(2, 3, 9, 7), **options)
    assert len(checks) == 1 and len(calls) == 2
    assert torch.equal(first, second) and first.shape == (2, 1, 9, 7)
    # The second call's filter is the first's: the Gaussian's 5 x 5 taps and their factors.
    a, b = ({k: v for k, v in c.items() if k not in ("shadow_map", "uvz")} for c in calls)
    assert a == b and len(a["W"]) == 5 and a["factors"] is not None and a["depth_bias"] == 1e-3
    for _ in range(2):
        out, stats = pcf_module.pcf(sm, uvz, **options, return_stats=True)
        assert stats.receivers == stats.filtered == 2 * 9 * 7 and stats.method == "triton"


@pytest.mark.parametrize("change, error", [
    (dict(size=1), ValueError),
    (dict(size=6.0), TypeError),  # equal to 6, but not an int
    (dict(skip=1), TypeError),  # equal to True
    (dict(kernel="box"), ValueError),
    (dict(sigma=-1.0), ValueError),
    (dict(receiver_plane_bias=True), ValueError),  # the Triton path refuses it
])
def test_pcf_call_differing_from_a_passed_one_is_checked(pcf_kernels, change, error):
    calls, checks = pcf_kernels
    sm, uvz = torch.rand(1, 1, 16, 16), torch.rand(1, 3, 5, 5)
    options = dict(size=6, kernel="gaussian", method="triton")
    pcf_module.pcf(sm, uvz, **options)
    pcf_module.pcf(sm, uvz, **options)
    with pytest.raises(error):
        pcf_module.pcf(sm, uvz, **(options | change))


def test_pcf_tensor_shapes_and_dtypes_are_part_of_the_key(pcf_kernels):
    calls, checks = pcf_kernels
    pcf_module.pcf(torch.rand(1, 1, 16, 16), torch.rand(1, 3, 5, 5), method="triton")
    with pytest.raises(ValueError, match="uvz"):
        pcf_module.pcf(torch.rand(1, 1, 16, 16), torch.rand(1, 2, 5, 5), method="triton")  # two channels
    with pytest.raises(ValueError, match="batch"):
        pcf_module.pcf(torch.rand(2, 1, 16, 16), torch.rand(1, 3, 5, 5), method="triton")
    with pytest.raises(ValueError, match="texel"):
        pcf_module.pcf(torch.rand(1, 1, 0, 16), torch.rand(1, 3, 5, 5), method="triton")
    pcf_module.pcf(torch.rand(1, 1, 16, 16).half(), torch.rand(1, 3, 5, 5).half(), method="triton")
    pcf_module.pcf(torch.rand(1, 1, 16, 16), torch.rand(1, 3, 5, 10)[..., ::2], method="triton")  # another stride
    # Each call that passed had a key of its own and was checked; the three refused never reached
    # the option checks (the tensors' come first).
    assert len(checks) == 3 and len(calls) == 3 and len(pcf_module._TRITON_CALLS) == 3


def test_pcf_explicit_weights_are_never_cached(pcf_kernels):
    calls, checks = pcf_kernels
    sm, uvz = torch.rand(1, 1, 16, 16), torch.rand(1, 3, 5, 5)
    for _ in range(2):
        pcf_module.pcf(sm, uvz, size=3, weights=torch.ones(2, 2), method="triton")
        pcf_module.pcf(sm, uvz, size=3, weights=[[1.0, 2.0], [3.0, 4.0]], method="triton")
    assert len(checks) == 4 and len(calls) == 4 and not pcf_module._TRITON_CALLS
    assert [c["W"] for c in calls[:2]] == [[[1.0, 1.0], [1.0, 1.0]], [[1.0, 2.0], [3.0, 4.0]]]
    assert pcf_module._triton_call_key(sm, uvz, (3, "uniform", None, torch.ones(2, 2))) is None
    assert pcf_module._triton_call_key(sm, uvz, (3, "uniform", torch.tensor(1.0), None)) is None
