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
