"""Settings of ``triton_kernels`` off and on (or any values), alternated in one process on the
device (session 36's programmatic dependent launch, v20: ``--settings HDAO_PDL,PCF_PDL``; session
37's unclamped rejection texels, v21: ``--settings HDAO_FACTORS_INSIDE --cases normals-b1,depth-b1``):
each value's output equal to the shift engine's (HDAO) or to PCF's launches at the first value
first, then per round and value the pipelined, CUDA-graph and synchronised times of issue 7's
target cases (1920x1080, ring 4; batch 8; with normals; PCF 8x8 Gaussian) and, in the first
round, the kernels' own times.

    python scripts/setting_ab.py [--settings HDAO_PDL,PCF_PDL] [--values 0,1 [--ints]]
        [--cases depth-b1,depth-b8,normals-b1,pcf] [--rounds 2]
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
    ap.add_argument("--settings", default="HDAO_PDL,PCF_PDL", help="triton_kernels names, all set to each value")
    ap.add_argument("--values", default="0,1", help="integers, each set as a bool (as an integer with --ints)")
    ap.add_argument("--ints", action="store_true", help="set the values as integers (PCF_INSIDE, PCF_TILE_X)")
    ap.add_argument("--cases", default="depth-b1,depth-b8,normals-b1,pcf")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    names = args.settings.split(",")
    values = [int(v) if args.ints else bool(int(v)) for v in args.values.split(",")]

    def apply(value):
        for name in names:
            assert hasattr(TK, name), name
            setattr(TK, name, value)

    s = scenes.render(1080, 1920, seed=0)
    d1, n1 = s.depth.cuda(), s.normals.cuda()
    kw = dict(near=s.near, far=s.far)
    calls = {
        "depth-b1": lambda: (lambda: hdao(d1, engine="triton", **kw), hdao(d1, engine="shift", skip=False, **kw)),
        "normals-b1": lambda: (lambda: hdao(d1, normals=n1, engine="triton", **kw),
                               hdao(d1, normals=n1, engine="shift", skip=False, **kw)),
    }

    def depth_b8():
        d8 = d1.expand(8, -1, -1, -1).contiguous()
        return lambda: hdao(d8, engine="triton", **kw), hdao(d8, engine="shift", skip=False, **kw)

    def pcf_case():
        sm, uvz = pcf_inputs(s, "cuda")
        apply(values[0])  # PCF's reference: its launches at the first value
        call = lambda: pcf(sm, uvz, method="triton", **PCF_TARGET)  # noqa: E731
        return call, call()

    calls |= {"depth-b8": depth_b8, "pcf": pcf_case}
    cases = {name: calls[name]() for name in args.cases.split(",")}
    for value in values:
        apply(value)
        for name, (call, want) in cases.items():
            for _ in range(2):  # the second call takes the direct launch path
                got = call()
                assert torch.equal(got, want), (name, value)
        print({"settings": names, "value": value, "equal": True}, flush=True)
    for r in range(args.rounds):
        for value in values:
            apply(value)
            for name, (call, _) in cases.items():
                row = {"round": r, "value": value, "case": name, "pipelined_us": round(pipelined_time(call), 1),
                       "graph_us": graph_time(call), "call_us": round(timed(call), 1)}
                if row["graph_us"] is not None:
                    row["graph_us"] = round(row["graph_us"], 1)
                if r == 0:
                    row["kernels_us"] = kernel_times(call)
                print(row, flush=True)


if __name__ == "__main__":
    main()
