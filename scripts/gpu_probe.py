"""One quick measurement of Triton HDAO build variants on CUDA: compile time, exactness against the
shift engine, per-kernel GPU time (profiler), the call (CUDA events, synchronised per call, as
the benchmark times it) and the host's time per call without synchronising.

    python scripts/gpu_probe.py --rings 4 --variants rows:8,rows:4,tile:8 [--normals] [--no-factors] [--no-addmax] [--skip]

Each variant is LAYOUT:WARPS[:MAXNREG[:VECTOR[:keys]]] (``triton_kernels.HDAO_LAYOUT``, the row
kernel's warps, its register cap, the number of shifted camera-Z copies, ``keys`` or ``floats`` for
the valley test on order keys or on floats, ``HDAO_KEYS``, whose default uses keys without normals
only; ``rows:8::1`` leaves the cap out, ``rows:8:::keys`` both). Session 5 ran
``rows:8,rows:8:::keys,rows:8`` (then still meaning floats) and, with ``--normals``, ``rows:8:::keys,rows:8``.
Sessions 3 and 4 ran it for the figures in TRITON_NOTES.md (session 4 through
``scripts/gpu_check.sh``).
"""

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gpu_targets import host_time, kernel_times, set_variant, timed  # noqa: E402
from torch_hdao import hdao, scenes  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rings", type=int, default=4)
    ap.add_argument("--variants", default="tile:8,rows:8")
    ap.add_argument("--normals", action="store_true")
    ap.add_argument("--skip", action="store_true", help="skip=True (the default of hdao); without it skip=False")
    ap.add_argument("--no-factors", action="store_true",
                    help="hdao_rows computes the early-rejection factors itself (HDAO_FACTORS = False)")
    ap.add_argument("--no-addmax", action="store_true",
                    help="the key test's twin subtraction as IMAD, not fused with the max (HDAO_ADDMAX = False)")
    ap.add_argument("--profile-host", action="store_true",
                    help="also print cProfile's top functions of 500 calls of the first variant")
    args = ap.parse_args()
    TK.HDAO_FACTORS = not args.no_factors
    TK.HDAO_ADDMAX = not args.no_addmax
    s = scenes.render(1080, 1920, seed=0)
    d = s.depth.cuda()
    kw = dict(near=s.near, far=s.far, rings=args.rings, skip=args.skip,
              normals=s.normals.cuda() if args.normals else None)
    want = hdao(d, engine="shift", **kw)
    default_vectors = {"rows": TK.HDAO_ROWS_VECTOR, "tile": TK.VECTOR}
    default_warps = {"rows": TK.HDAO_ROWS_WARPS, "tile": TK.HDAO_WARPS}
    for variant in args.variants.split(","):
        layout, warps, *rest = variant.split(":") + ["", "", ""]
        warps = {**default_warps, layout: int(warps)}
        set_variant((layout, int(rest[1]) if rest[1] else default_vectors[layout], warps["tile"], TK.HDAO_FENCE,
                     TK.HDAO_ASM, warps["rows"], int(rest[0]) if rest[0] else None,
                     {"keys": True, "floats": False}.get(rest[2], TK.HDAO_KEYS)))
        t0 = time.time()
        got = hdao(d, engine="triton", **kw)
        torch.cuda.synchronize()
        compile_s = time.time() - t0
        kernels = kernel_times(lambda: hdao(d, engine="triton", **kw))
        call = timed(lambda: hdao(d, engine="triton", **kw))
        host = host_time(lambda: hdao(d, engine="triton", **kw))
        launchers = sorted({getattr(f, "__name__", "?") for d in TK._LAUNCHES.values() for f in d.values()})
        print(dict(variant=variant, rings=args.rings, normals=args.normals, factors=TK.HDAO_FACTORS, addmax=TK.HDAO_ADDMAX,
                   exact=torch.equal(got, want),
                   compile_s=round(compile_s, 1), kernels=kernels, call_us=round(call, 1), host_us=round(host, 1),
                   launchers=launchers), flush=True)
        if args.profile_host and variant == args.variants.split(",")[0]:
            profile_host(lambda: hdao(d, engine="triton", **kw))


def profile_host(fn, calls=500):
    """Where the host's time per call goes (cProfile adds its own overhead per Python call)."""
    import cProfile
    import pstats

    torch.cuda.synchronize()
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    torch.cuda.synchronize()
    pstats.Stats(prof).sort_stats("tottime").print_stats(14)


if __name__ == "__main__":
    main()
