"""Two trees' Triton HDAO in one process on CUDA (session 29): this tree's ``torch_hdao`` against an
older one copied under another name, in rounds that alternate them: exactness against the shift
engine, each kernel's time (torch.profiler), the call (synchronised), back-to-back calls and the
call as a CUDA graph, at 1920x1080 ring 4; since session 38 PCF's 8x8 Gaussian target too (each
tree's output against the gather method within 1e-6, and the two trees' bit for bit).

    git archive REV torch_hdao | tar -x -C DIR && mv DIR/torch_hdao DIR/torch_hdao_old
    python scripts/tree_ab.py --old DIR [--rounds 2] [--only normals | --only pcf | --only "noise,depth b1"]
"""

import argparse
import importlib
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gpu_targets import PCF_TARGET, graph_time, kernel_times, pcf_inputs, pipelined_time, timed  # noqa: E402
from torch_hdao import hdao, pcf, scenes  # noqa: E402
from torch_hdao.bench import noise_tiles_depth  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--old", required=True, help="the folder holding torch_hdao_old")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--only", default="", help="only the cases whose name holds this text (e.g. normals), or one "
                                               "of these comma-separated texts")
    args = ap.parse_args()
    texts = args.only.split(",")

    def chosen(name: str) -> bool:
        return any(text in name for text in texts)

    sys.path.insert(0, args.old)
    old_module = importlib.import_module("torch_hdao_old")
    old, old_pcf = old_module.hdao, old_module.pcf
    dev = torch.device("cuda")
    s = scenes.render(1080, 1920, seed=0)
    d1, n1 = s.depth.to(dev), s.normals.to(dev)
    d8 = d1.expand(8, -1, -1, -1).contiguous()
    noise = noise_tiles_depth(0.3, 1080, 1920).float().to(dev)
    kw = dict(near=s.near, far=s.far, engine="triton")
    cases = [("depth b1 skip=True", d1, None, True), ("depth b1 skip=False", d1, None, False),
             ("normals b1 skip=True", d1, n1, True), ("normals b1 skip=False", d1, n1, False),
             ("noise tiles b1 skip=True", noise, None, True), ("noise tiles b1 skip=False", noise, None, False),
             ("depth b8 skip=True", d8, None, True)]
    # Each case: (name, repetitions, {tree: the call}); HDAO's first, then PCF's.
    calls = []
    for name, d, n, skip in cases:
        if chosen(name):
            want = hdao(d, normals=n, near=s.near, far=s.far, engine="shift", skip=False)
            tree_calls = {tree: (lambda op=op, d=d, n=n, skip=skip: op(d, normals=n, skip=skip, **kw))
                          for tree, op in (("new", hdao), ("old", old))}
            for tree, fn in tree_calls.items():
                assert torch.equal(fn(), want), (tree, name)
            print(f"equal to shift, both trees: {name}", flush=True)  # compiles dominate this stage
            calls.append((name, 20 if d.shape[0] > 1 else 50, tree_calls))
    pcf_names = [f"pcf 8x8 gaussian skip={skip}" for skip in (True, False)]
    if any(chosen(name) for name in pcf_names):
        sm, uvz = pcf_inputs(s, dev)
        want_pcf = pcf(sm, uvz, method="gather", skip=False, **PCF_TARGET)
    for skip, name in zip((True, False), pcf_names):
        if chosen(name):
            tree_calls = {tree: (lambda op=op, skip=skip: op(sm, uvz, method="triton", skip=skip, **PCF_TARGET))
                          for tree, op in (("new", pcf), ("old", old_pcf))}
            got = {tree: fn() for tree, fn in tree_calls.items()}
            assert torch.equal(got["new"], got["old"]) and float((got["new"] - want_pcf).abs().max()) < 1e-6, name
            print(f"both trees equal, within 1e-6 of gather: {name}", flush=True)
            calls.append((name, 50, tree_calls))
    rows = []
    for round_ in range(args.rounds):
        for name, reps, tree_calls in calls:
            # The trees' order turns each round: a fixed order favours a place in it (an A/A run
            # of skip_ratio.py, session 40, put whichever setting came right after the baseline's
            # call 2-3% ahead).
            for tree, fn in list(tree_calls.items())[:: 1 if round_ % 2 == 0 else -1]:
                row = {"round": round_, "case": name, "tree": tree, "call_us": round(timed(fn, reps), 1),
                       "pipelined_us": round(pipelined_time(fn), 1), "graph_us": graph_time(fn, reps),
                       "kernels_us": {k: v for k, v in kernel_times(fn).items() if k.startswith(("hdao_", "pcf_"))}}
                if row["graph_us"] is not None:
                    row["graph_us"] = round(row["graph_us"], 1)
                rows.append(row)
                print(json.dumps(row), flush=True)
    print(json.dumps({"device": torch.cuda.get_device_name(), "rows": rows}))


if __name__ == "__main__":
    main()
