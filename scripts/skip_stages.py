"""Where skipping's time goes on the CPU (session 28): each stage of
``hdao_skip.valley_units_skipping`` wrapped in a wall-clock timer (the timers nest: a stage's
time includes the stages it calls), per call, over a few calls of ``hdao`` with skip=True on one
of ``scripts/skip_ratio.py``'s scenes; ``--copies`` also lists each copy's squares and values;
``--bounds`` first prints how much of the image passes the block test's and the pair test's bounds
and how much occludes (session 32).

    python scripts/skip_stages.py [--shape 1080x1920] [--scene sph2] [--calls 7] [--copies] [--bounds]
"""

import argparse
import collections
import functools
import inspect
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402

import torch_hdao.hdao_engines as E  # noqa: E402
import torch_hdao.hdao_skip as S  # noqa: E402
from skip_ratio import SCENES  # noqa: E402
from torch_hdao import hdao  # noqa: E402
from torch_hdao.depth import camera_z  # noqa: E402
from torch_hdao.pattern import default_kernel_scale, distinct_pairs, valley_pairs  # noqa: E402

STAGES = {S: ["valley_units_skipping", "active_tiles", "_blocks_test", "_pixels_pass", "_top_rows_pass", "_pairs_pass",
              "_copies", "_dense_strips", "valley_units_at", "_too_near_as_inf"],
          E: ["_shift_sums"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shape", default="1080x1920")
    ap.add_argument("--scene", default="sph2", choices=sorted(SCENES))
    ap.add_argument("--calls", type=int, default=7)
    ap.add_argument("--copies", action="store_true")
    ap.add_argument("--bounds", action="store_true",
                    help="first, the image's fractions of pixels that pass the block test's bound (the quads' "
                         "minima), the pair test's, and that occlude (valley sums > 0), on the whole image")
    args = ap.parse_args()
    if args.bounds:
        bounds(args)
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


def bounds(args):
    """The block test's and the pair test's bounds (``hdao_skip._near_test``, ``_least_of_maxima``
    over the distinct pairs) on the whole image's camera Z against the valley sums, depth only."""
    h, w = map(int, args.shape.split("x"))
    defaults = {k: p.default for k, p in inspect.signature(hdao).parameters.items()}  # hdao's own
    pairs = valley_pairs(defaults["rings"], default_kernel_scale(h, w))
    reach, accept, reject = pairs.reach, torch.tensor(defaults["accept_radius"]), torch.tensor(defaults["reject_radius"])
    z = camera_z(SCENES[args.scene](h, w).float(), defaults["near"], defaults["far"])[0, 0]
    texels = E.pad_edge(z[None], reach, reach, reach, reach)[0][..., None]  # (H + 2 reach, W + 2 reach, 1)
    centre = texels[reach : reach + h, reach : reach + w]
    quads = S._near_test(texels, S._quad_minima(texels), pairs, reach, accept, (h, w))
    least = S._least_of_maxima(texels, texels[0:h, 0:w], reach, distinct_pairs(pairs)[0])
    sums = E.valley_units_shift([texels[..., 0][None]], pairs, reach, accept, reject)
    print(f"{args.shape} {args.scene}: pass the quads' bound {float(quads.float().mean()):.3f}, the pair bound "
          f"{float(((centre - least) > accept).float().mean()):.3f}, occlude {float((sums > 0).float().mean()):.3f}")


if __name__ == "__main__":
    main()
