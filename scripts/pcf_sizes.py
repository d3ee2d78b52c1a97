"""pcf_fused's time against the footprint's size on gpu_targets.py's PCF scene (1080p receivers, a
2048 x 2048 map; Gaussian N x N, skip on and off): what the kernel costs with next to no footprint
(N = 2) against N = 8 tells its fixed part (receivers' positions, the skip test, the reduction and
the store) from the footprint's (session 36).

    python scripts/pcf_sizes.py [--sizes 2,4,6,8]
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gpu_targets import PCF_TARGET, kernel_times, pcf_inputs  # noqa: E402
from torch_hdao import pcf, scenes  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="2,4,6,8")
    args = ap.parse_args()
    sm, uvz = pcf_inputs(scenes.render(1080, 1920, seed=0), "cuda")
    for size in (int(v) for v in args.sizes.split(",")):
        for skip in (True, False):
            opts = dict(PCF_TARGET, size=size, method="triton", skip=skip)  # the target's filter at N
            call = lambda: pcf(sm, uvz, **opts)  # noqa: E731
            _, stats = pcf(sm, uvz, **opts, return_stats=True)
            times = [kernel_times(call) for _ in range(3)]
            print({"size": size, "skip": skip, "filtered": stats.filtered, "kernels_us": times}, flush=True)


if __name__ == "__main__":
    main()
