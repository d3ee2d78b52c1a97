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

    def run(self, *args):  # the direct launcher's C launch: when it would start, noted
        LAUNCHED.append(time.perf_counter())


class Kernel:
    def __init__(self, real):
        self.name, self.arg_names, self.slow = real.__name__, real.arg_names, 0

    def __getitem__(self, grid):
        def launch(*args, **meta):
            self.slow += 1
            return Compiled(len(self.arg_names))
        return launch


LAUNCHED: list[float] = []


def per_call_us(fn, calls=2000, repeats=5):
    """Microseconds from a call's start to its first and second launch, and to its return: the
    fastest of ``repeats`` runs of ``calls`` calls (this shared 2-core machine's noise only ever
    adds time). The launches' times say how long the GPU would wait for the host: the second
    kernel cannot start before its launch, however fast the first ran."""
    for _ in range(5):
        fn()
    best = (float("inf"),) * 3
    for _ in range(repeats):
        first = second = total = 0.0
        for _ in range(calls):
            LAUNCHED.clear()
            t0 = time.perf_counter()
            fn()
            total += time.perf_counter() - t0
            first, second = first + LAUNCHED[0] - t0, second + LAUNCHED[1] - t0
        run = tuple(v / calls * 1e6 for v in (first, second, total))
        best = min(best, run, key=lambda r: r[2])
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
    line = "%-18s first launch %5.1f us, second %5.1f us, call %5.1f us"
    print(line % ("hdao depth only", *per_call_us(lambda: hdao_module.hdao(d, engine="triton", near=0.1, far=100.0))))
    # (With normals the scratch is over 32 MB: on the CPU such an allocation maps fresh pages, ~13
    # us more than the CUDA caching allocator's.)
    print(line % ("hdao with normals", *per_call_us(lambda: hdao_module.hdao(d, normals=n, engine="triton", near=0.1,
                                                                             far=100.0))))
    print(line % ("pcf 8x8 gaussian", *per_call_us(lambda: pcf_module.pcf(sm, uvz, size=8, kernel="gaussian",
                                                                            depth_bias=2e-4))))
    print("launches through kernel[grid]:", {k.name: k.slow for k in kernels})


if __name__ == "__main__":
    main()
