"""hdao_sources' register cap (``HDAO_SOURCES_MAXNREG``) and, with ``--late``, the factors
computed late (``HDAO_FACTORS = "late"``, no cap) on CUDA, in rounds that alternate the variants
in one process: each one's output against the shift engine, its kernel times (torch.profiler),
the call pipelined and as a CUDA graph; 1920x1080 ring 4 with normals, skip=True (the built-in
scene). Cap 0 is no cap.

    python scripts/normals_variants.py [--caps 0,48,40,32] [--late] [--rounds 2]
"""

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gpu_targets import graph_time, kernel_times, pipelined_time  # noqa: E402
from torch_hdao import hdao, scenes  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--caps", default="0,48,40,32")
    ap.add_argument("--late", action="store_true", help='also HDAO_FACTORS = "late" (no cap)')
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    variants = [(True, int(c)) for c in args.caps.split(",")] + ([("late", 0)] if args.late else [])

    def use(variant):
        TK.HDAO_FACTORS, cap = variant
        TK.HDAO_SOURCES_MAXNREG = cap or None

    dev = torch.device("cuda")
    s = scenes.render(1080, 1920, seed=0)
    depth, normals = s.depth.to(dev), s.normals.to(dev)
    kw = dict(normals=normals, near=s.near, far=s.far)
    want = hdao(depth, engine="shift", skip=False, **kw)
    for variant in variants:
        use(variant)
        got = hdao(depth, engine="triton", **kw)
        assert torch.equal(got, want), f"{variant}: not the shift engine's output"
        print(f"equal to shift: factors, cap {variant}", flush=True)  # compiles dominate this stage
    for round_ in range(args.rounds):
        for variant in variants:
            use(variant)
            fn = lambda: hdao(depth, engine="triton", **kw)  # noqa: E731
            row = {"round": round_, "factors": variant[0], "cap": variant[1],
                   "pipelined_us": round(pipelined_time(fn), 1), "graph_us": graph_time(fn), "kernels_us": {k: v for k, v in kernel_times(fn).items()
                                                              if k.startswith("hdao_")}}
            if row["graph_us"] is not None:
                row["graph_us"] = round(row["graph_us"], 1)
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
