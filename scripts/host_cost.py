"""Host time of one Triton-engine call without a GPU: the kernels and CUDA calls are replaced by
stand-ins (the first launch of each kernel goes through a fake ``kernel[grid]``, later ones
through the direct launcher), so what is timed is the Python around the two launches.

    python scripts/host_cost.py
"""

import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import triton_jit as J  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402

hdao_module = sys.modules["torch_hdao.hdao"]
pcf_module = sys.modules["torch_hdao.pcf"]


class Compiled:
    def __init__(self, n):
        self.src = type("Src", (), {"signature": dict.fromkeys(range(n))})()
        self.function, self.packed_metadata = 0, None

    def run(self, *args):
        pass


class Kernel:
    def __init__(self, real):
        self.name, self.arg_names, self.slow = real.__name__, real.arg_names, 0

    def __getitem__(self, grid):
        def launch(*args, **meta):
            self.slow += 1
            return Compiled(len(self.arg_names))
        return launch


def per_call_us(fn, calls=2000, repeats=5):
    """The fastest of ``repeats`` runs of ``calls`` calls: this shared 2-core machine's noise only
    ever adds time."""
    for _ in range(5):
        fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls * 1e6)
    return best


def main():
    kernels = tuple(Kernel(k) for k in (J.hdao_sources, J.hdao_ao, J.pcf_bounds, J.pcf_fused, J.hdao_rows))
    TK._kernels = lambda: kernels
    TK.usable = lambda device: True
    torch._C._cuda_getCurrentRawStream = lambda device: 0
    torch.cuda.current_device = lambda: 0
    pcf_module._resolve_method = lambda *a, **k: "triton"
    d, n = torch.rand(1, 1, 1080, 1920), torch.randn(1, 3, 1080, 1920)
    sm, uvz = torch.rand(1, 1, 1024, 1024), torch.rand(1, 3, 1080, 1920)
    print("hdao depth only   %.1f us" % per_call_us(lambda: hdao_module.hdao(d, engine="triton", near=0.1, far=100.0)))
    print("hdao with normals %.1f us" % per_call_us(lambda: hdao_module.hdao(d, normals=n, engine="triton", near=0.1,
                                                                              far=100.0)))
    print("pcf 8x8 gaussian  %.1f us" % per_call_us(lambda: pcf_module.pcf(sm, uvz, size=8, kernel="gaussian",
                                                                             depth_bias=2e-4)))
    print("launches through kernel[grid]:", {k.name: k.slow for k in kernels})


if __name__ == "__main__":
    main()
