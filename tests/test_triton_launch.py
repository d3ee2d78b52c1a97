"""The direct-launch path of the Triton kernels (``triton_kernels._launch``), with stand-ins for a
jitted kernel and its compiled form: no GPU needed. On CUDA every launch after a
specialisation's first goes this way (``tests/test_gpu.py`` calls each case twice for that). And
the launchers that ``hdao`` and ``pcf`` keep, under kernel settings switched between calls."""

import pytest
import torch

pytest.importorskip("triton", reason="Triton is in the dev extra")

from torch_hdao import triton_kernels as TK  # noqa: E402


class Compiled:
    """What kernel[grid](...) returns: a launcher that takes every parameter, constexprs included."""

    def __init__(self, names):
        self.src = type("Src", (), {"signature": dict.fromkeys(names)})()
        self.function, self.packed_metadata, self.runs = 7, "meta", []

    def run(self, *a):
        self.runs.append(a)


class Kernel:
    arg_names = ["x_ptr", "y_ptr", "n", "scale", "BLOCK", "FLAG"]

    def __init__(self):
        self.slow, self.compiled = [], Compiled(self.arg_names)

    def __getitem__(self, grid):
        def launch(*args, **meta):
            self.slow.append((grid, args, meta))
            return self.compiled
        return launch


@pytest.fixture
def kernel(monkeypatch):
    monkeypatch.setattr(torch._C, "_cuda_getCurrentRawStream", lambda device: 1234, raising=False)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.delenv("TRITON_INTERPRET", raising=False)
    TK._LAUNCHES.clear()
    yield Kernel()
    TK._LAUNCHES.clear()


def test_first_launch_binds_later_ones_go_direct(kernel):
    x, y = torch.zeros(8), torch.zeros(8)
    meta = dict(BLOCK=128, FLAG=True, num_warps=4)
    TK._launch(kernel, (3,), (x, y), (8, 0.5), meta, "config")
    assert len(kernel.slow) == 1 and kernel.compiled.runs == []
    TK._launch(kernel, (3,), (x, y), (8, 0.5), meta, "config")
    assert len(kernel.slow) == 1
    (run,) = kernel.compiled.runs
    # grid (padded to 3-D), stream, function, metadata, no hooks, then every parameter in order
    assert run[:9] == (3, 1, 1, 1234, 7, "meta", None, None, None)
    # the tensors as their addresses: Triton's launcher then skips data_ptr() and the driver query
    assert run[9:11] == (x.data_ptr(), y.data_ptr()) and run[11:] == (8, 0.5, 128, True)


def test_specialisation_changes_take_triton_path_once(kernel):
    x = torch.zeros(9)
    meta = dict(BLOCK=128, FLAG=True)
    TK._launch(kernel, (1,), (x, x), (9, 1.0), meta, "config")
    TK._launch(kernel, (1,), (x[1:], x), (9, 1.0), meta, "config")  # 4-byte offset: another specialisation
    TK._launch(kernel, (1,), (x, x), (16, 1.0), meta, "config")  # an integer Triton specialises on
    TK._launch(kernel, (1,), (x.half(), x), (9, 1.0), meta, "config")  # another dtype
    assert len(kernel.slow) == 4 and kernel.compiled.runs == []
    TK._launch(kernel, (1,), (x[1:], x), (9, 2.0), meta, "config")  # a float is not specialised on
    assert len(kernel.slow) == 4 and len(kernel.compiled.runs) == 1


def test_hooks_and_other_launchers_use_tritons_path(kernel, monkeypatch):
    x = torch.zeros(4)
    meta = dict(BLOCK=128, FLAG=False)
    TK._launch(kernel, (1,), (x, x), (4, 1.0), meta, "config")
    monkeypatch.setattr(TK, "_launch_hooks", lambda: True)  # a profiler's launch hook
    TK._launch(kernel, (1,), (x, x), (4, 1.0), meta, "config")
    assert len(kernel.slow) == 2 and kernel.compiled.runs == []
    monkeypatch.undo()
    kernel.compiled.src.signature = {"x_ptr": 0}  # a launcher that takes some other argument list
    TK._LAUNCHES.clear()
    for _ in range(2):
        TK._launch(kernel, (1,), (x, x), (4, 1.0), meta, "config")
    assert len(kernel.slow) == 4 and kernel.compiled.runs == []


class OnDevice:
    """Stands for a CUDA tensor on device ``index``: what the launch path reads of a tensor."""

    dtype = torch.float32

    def __init__(self, index, address):
        self.index, self.address = index, address

    def get_device(self):
        return self.index

    def data_ptr(self):
        return self.address


def test_each_device_gets_its_own_launcher_and_stream(kernel, monkeypatch):
    monkeypatch.setattr(torch._C, "_cuda_getCurrentRawStream", lambda device: 1000 + device, raising=False)
    meta = dict(BLOCK=128, FLAG=True)
    on0, on1 = (OnDevice(0, 4096), OnDevice(0, 8192)), (OnDevice(1, 4096), OnDevice(1, 8192))
    for _ in range(2):
        TK._launch(kernel, (1,), on0, (4, 1.0), meta, "config")
    # Triton compiles and loads a kernel per device: device 1's first launch is its own specialisation
    TK._launch(kernel, (1,), on1, (4, 1.0), meta, "config")
    assert len(kernel.slow) == 2 and len(kernel.compiled.runs) == 1
    TK._launch(kernel, (1,), on1, (4, 1.0), meta, "config")
    assert len(kernel.slow) == 2
    # each direct launch goes to its tensors' device's current stream
    assert [run[3] for run in kernel.compiled.runs] == [1000, 1001]


@pytest.fixture
def captured(monkeypatch):
    """hdao and pcf on CPU tensors down their Triton path, each launch recorded as (kernel name,
    compile-time constants) instead of run; the launchers prepared are counted."""
    import importlib

    hdao_module, pcf_module = importlib.import_module("torch_hdao.hdao"), importlib.import_module("torch_hdao.pcf")
    launches, prepared = [], []
    monkeypatch.setattr(TK, "usable", lambda device: True)
    monkeypatch.setattr(TK, "_launch_prepared", lambda p, tensors: launches.append((p[0].__name__, p[3])))
    for name in ("hdao_launcher", "pcf_launcher"):
        real = getattr(TK, name)
        monkeypatch.setattr(TK, name, lambda *a, real=real, name=name, **k: (prepared.append(name), real(*a, **k))[1])
    for cache in (hdao_module._TRITON_CALLS, pcf_module._TRITON_CALLS, TK._PCF_LAUNCHERS):
        cache.clear()
    yield hdao_module, pcf_module, launches, prepared
    for cache in (hdao_module._TRITON_CALLS, pcf_module._TRITON_CALLS, TK._PCF_LAUNCHERS):
        cache.clear()


def test_settings_switched_back_and_forth_prepare_once_each(captured, monkeypatch):
    hdao_module, pcf_module, launches, prepared = captured
    depth = torch.rand(1, 1, 40, 70)
    sm, uvz = torch.rand(1, 1, 16, 16), torch.rand(1, 3, 5, 7)
    for quads, tile_x in [(True, 0), (True, 0), (False, 8), (False, 8), (True, 0), (False, 8)]:
        monkeypatch.setattr(TK, "HDAO_QUAD_MINIMA", quads)
        monkeypatch.setattr(TK, "PCF_TILE_X", tile_x)
        launches.clear()
        hdao_module.hdao(depth, engine="triton")
        pcf_module.pcf(sm, uvz, size=4, method="triton")
        # Each call launched under the settings of its time: hdao's two kernels, pcf's two.
        (sources, s_meta), (rows, r_meta), (bounds, _), (fused, f_meta) = launches
        assert (sources, rows, bounds, fused) == ("hdao_sources", "hdao_rows", "pcf_bounds", "pcf_fused")
        assert s_meta["QUAD_MINIMA"] is quads and bool(r_meta["QUADS"]) is quads and f_meta["TX"] == tile_x
    # One launcher each for the first settings and one for the second, however often they alternate.
    assert prepared.count("hdao_launcher") == 2 and prepared.count("pcf_launcher") == 2


@pytest.mark.parametrize("pdl", [False, True])
def test_every_launch_names_each_constexpr(captured, monkeypatch, pdl):
    """Each kernel's meta names every compile-time parameter, those with defaults too (PDL, ...):
    the direct launcher appends them after the run-time arguments and falls back to Triton's slow
    path where one is missing (session 36: a PDL left to its default took ~80 us a call more on
    the H100). With programmatic dependent launch on (a capable device) both PDL and launch_pdl."""
    hdao_module, pcf_module, launches, _ = captured
    monkeypatch.setattr(TK, "_pdl_capable", lambda: pdl)
    for recipe in (TK._hdao_recipe, TK._pcf_recipe):  # they read the (patched) capability once
        recipe.cache_clear()
    hdao_module.hdao(torch.rand(1, 1, 40, 70), normals=torch.randn(1, 3, 40, 70), engine="triton")
    pcf_module.pcf(torch.rand(1, 1, 16, 16), torch.rand(1, 3, 5, 7), size=4, method="triton")
    kernels = {k.__name__: k for k in TK._kernels()}
    assert [name for name, _ in launches] == ["hdao_sources", "hdao_rows", "pcf_bounds", "pcf_fused"]
    for name, meta in launches:
        constexprs = [p.name for p in kernels[name].params if p.is_constexpr]
        assert [n for n in constexprs if n not in meta] == [], name
        assert meta["PDL"] is pdl and meta.get("launch_pdl", False) is pdl, name
    for recipe in (TK._hdao_recipe, TK._pcf_recipe):
        recipe.cache_clear()
