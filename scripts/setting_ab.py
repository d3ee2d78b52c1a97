"""Programmatic dependent launch (HDAO_PDL, PCF_PDL) off and on, alternated in one process on the
H100 (session 36, v20): each setting's output equal to the shift engine's (HDAO) or to the
launches without PDL (PCF) first, then per round and setting the pipelined, CUDA-graph and
synchronised times of issue 7's target cases (1920x1080, ring 4; batch 8; with normals; PCF 8x8
Gaussian), and the kernels' own times, which PDL should leave as they are.

    python scripts/pdl_ab.py [--rounds 2]
"""

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gpu_targets import PCF_TARGET, graph_time, kernel_times, pcf_inputs, pipelined_time, timed  # noqa: E402
from torch_hdao import hdao, pcf, scenes  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    s = scenes.render(1080, 1920, seed=0)
    d1, n1 = s.depth.cuda(), s.normals.cuda()
    d8 = d1.expand(8, -1, -1, -1).contiguous()
    kw = dict(near=s.near, far=s.far)
    sm, uvz = pcf_inputs(s, "cuda")
    TK.HDAO_PDL = TK.PCF_PDL = False  # PCF's reference: the same kernels without PDL
    pcf_call = lambda: pcf(sm, uvz, method="triton", **PCF_TARGET)  # noqa: E731
    cases = {
        "depth b1": (lambda: hdao(d1, engine="triton", **kw), hdao(d1, engine="shift", skip=False, **kw)),
        "depth b8": (lambda: hdao(d8, engine="triton", **kw), hdao(d8, engine="shift", skip=False, **kw)),
        "normals b1": (lambda: hdao(d1, normals=n1, engine="triton", **kw),
                       hdao(d1, normals=n1, engine="shift", skip=False, **kw)),
        "pcf 8x8": (pcf_call, pcf_call()),
    }
    for pdl in (False, True):
        TK.HDAO_PDL = TK.PCF_PDL = pdl
        for name, (call, want) in cases.items():
            for _ in range(2):  # the second call takes the direct launch path
                got = call()
                assert torch.equal(got, want), (name, pdl)
        print({"pdl": pdl, "equal": True}, flush=True)
    for r in range(args.rounds):
        for pdl in (False, True):
            TK.HDAO_PDL = TK.PCF_PDL = pdl
            for name, (call, _) in cases.items():
                row = {"round": r, "pdl": pdl, "case": name, "pipelined_us": round(pipelined_time(call), 1),
                       "graph_us": graph_time(call), "call_us": round(timed(call), 1)}
                if row["graph_us"] is not None:
                    row["graph_us"] = round(row["graph_us"], 1)
                if r == 0:
                    row["kernels_us"] = kernel_times(call)
                print(row, flush=True)


if __name__ == "__main__":
    main()
