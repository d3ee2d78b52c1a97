"""Where skipping's time goes on the CPU (session 28): each stage of
``hdao_skip.valley_units_skipping`` wrapped in a wall-clock timer (the timers nest: a stage's
time includes the stages it calls), per call, over a few calls of ``hdao`` with skip=True on one
of ``scripts/skip_ratio.py``'s scenes; ``--copies`` also lists each copy's squares and values.

    python scripts/skip_stages.py [--shape 1080x1920] [--scene sph2] [--calls 7] [--copies]
"""

import argparse
import collections
import functools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch_hdao.hdao_engines as E  # noqa: E402
import torch_hdao.hdao_skip as S  # noqa: E402
from skip_ratio import SCENES  # noqa: E402
from torch_hdao import hdao  # noqa: E402

STAGES = {S: ["valley_units_skipping", "active_tiles", "_blocks_test", "_pixels_pass", "_top_rows_pass", "_pairs_pass",
              "_copies", "_dense_strips", "valley_units_at"],
          E: ["_shift_sums"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shape", default="1080x1920")
    ap.add_argument("--scene", default="sph2", choices=sorted(SCENES))
    ap.add_argument("--calls", type=int, default=7)
    ap.add_argument("--copies", action="store_true")
    args = ap.parse_args()
    seconds, counts = collections.defaultdict(float), collections.Counter()
    copies = []

    def timed(module, name):
        fn = getattr(module, name)

        @functools.wraps(fn)
        def wrapper(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            seconds[name] += time.perf_counter() - t
            counts[name] += 1
            if name == "_copies":
                views, at = a[0], a[1]
                copies.append((at[0].numel(), views[0].shape[-1], len(views), time.perf_counter() - t))
            return out

        setattr(module, name, wrapper)

    for module, names in STAGES.items():
        for name in names:
            timed(module, name)
    h, w = map(int, args.shape.split("x"))
    d = SCENES[args.scene](h, w).float()
    for _ in range(2):
        hdao(d)
    seconds.clear(), counts.clear(), copies.clear()
    t = time.perf_counter()
    for _ in range(args.calls):
        hdao(d)
    total = (time.perf_counter() - t) / args.calls * 1e3
    print(f"{args.shape} {args.scene}: hdao skip=True {total:.1f} ms a call")
    for name, s in sorted(seconds.items(), key=lambda kv: -kv[1]):
        print(f"  {name:24s} {s / args.calls * 1e3:7.2f} ms  x{counts[name] / args.calls:.0f}")
    if args.copies:
        for n, span, planes, s in copies[-len(copies) // args.calls:]:
            values = n * span * span * planes / 1e6
            print(f"  copy: {n} squares of {span}x{span}, {planes} plane(s), {values:.2f} M values, {s * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
