"""skip=True against skip=False on the CPU, calls alternated in one process (session 28): the
bench's skipping scenes and denser ones, which the bench does not sweep (scattered tiles of the
built-in scene drawn with probability 0.6 and 0.9, spheres at 0.2 a tile; `scene`, the built-in
scene itself, on request), with the active and computed fractions. The outputs are checked equal
first. ``--device cuda --engine shift``: the torch engines' skipping on a GPU (each call
synchronised). ``--whole-from 0,8``: skip=True under each setting of the active blocks that make a
tile run whole (``hdao_skip._whole_tile_from``; 0 is the module's cost model), the settings
alternated call by call, each against the same skip=False calls. ``--ab _TOO_NEAR=0,1``: the same
for settings of one of ``hdao_skip``'s constants (``hdao_engines.NAME``: one of that module's).

    python scripts/skip_ratio.py [--shapes 1080x1920,768x1024] [--scenes s3,s6,s9,noise,sph,sph2] [--calls 9]
        [--device cpu] [--engine auto] [--whole-from 0,8 | --ab NAME=V1,V2]
"""

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch_hdao.hdao_engines as E  # noqa: E402
import torch_hdao.hdao_skip as S  # noqa: E402
from torch_hdao import hdao, scenes  # noqa: E402
from torch_hdao.bench import noise_tiles_depth, scattered_tiles_depth, spheres_depth  # noqa: E402

SCENES = {
    "s3": lambda h, w: scattered_tiles_depth(0.3, h, w),
    "s6": lambda h, w: scattered_tiles_depth(0.6, h, w),
    "s9": lambda h, w: scattered_tiles_depth(0.9, h, w),
    "noise": lambda h, w: noise_tiles_depth(0.3, h, w),
    "sph": lambda h, w: spheres_depth(0.07, h, w),
    "sph2": lambda h, w: spheres_depth(0.2, h, w),
    "scene": lambda h, w: scenes.render(h, w, seed=0).depth,
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shapes", default="1080x1920")
    ap.add_argument("--scenes", default="s3,s6,s9,noise,sph,sph2")
    ap.add_argument("--calls", type=int, default=9)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--whole-from", default="0", help="comma-separated settings of _whole_tile_from (0: the model)")
    ap.add_argument("--ab", default="", help="NAME=V1,V2,...: settings of the hdao_skip constant NAME (numbers; "
                                             "hdao_engines.NAME for one of that module's), alternated as "
                                             "--whole-from's (which it replaces)")
    args = ap.parse_args()
    # Either way one module constant is set to each setting's value in turn, then given back.
    module = S
    if args.ab:
        constant, values = args.ab.split("=")
        if constant.startswith("hdao_engines."):
            module, constant = E, constant.removeprefix("hdao_engines.")
        original = getattr(module, constant)
        settings = [type(original)(float(v)) for v in values.split(",")]
        value_of = (lambda setting: setting)
        label_of = (lambda setting: f" {constant}={setting}")
    else:
        constant, original = "_whole_tile_from", S._whole_tile_from
        settings = [int(v) for v in args.whole_from.split(",")]
        value_of = (lambda setting: original if setting == 0 else (lambda reach, tile, block: setting))
        label_of = (lambda setting: "" if settings == [0] else f" whole from {setting or 'model'}")

    def apply(setting):
        setattr(module, constant, value_of(setting))

    def restore():
        setattr(module, constant, original)

    n = args.calls
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    def timed(fn):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        return time.perf_counter() - t

    for shape in args.shapes.split(","):
        h, w = map(int, shape.split("x"))
        for name in args.scenes.split(","):
            d = SCENES[name](h, w).float().to(device)
            want = hdao(d, engine=args.engine, skip=False)
            stats = {}
            for setting in settings:
                apply(setting)
                got, stats[setting] = hdao(d, engine=args.engine, return_stats=True)
                assert torch.equal(got, want)
            on, off = {setting: [] for setting in settings}, []
            for i in range(n):
                # Each round starts at the next setting, so that none always runs right after
                # skip=False's call: in an A/A run on the 2-core CPU (session 40, two settings of
                # the same effect, 12 rounds, twice) the one that did came out 2-3% faster.
                for setting in settings[i % len(settings):] + settings[:i % len(settings)]:
                    apply(setting)
                    on[setting].append(timed(lambda: hdao(d, engine=args.engine)))
                off.append(timed(lambda: hdao(d, engine=args.engine, skip=False)))
            restore()
            b = sorted(off)[n // 2] * 1e3
            for setting in settings:
                a, st = sorted(on[setting])[n // 2] * 1e3, stats[setting]
                label = label_of(setting)
                print(f"{shape} {args.engine} {name:6s}{label} active {st.active_fraction:.2f} computed "
                      f"{st.computed_fraction:.3f} skip=True {a:7.2f} ms  skip=False {b:7.2f} ms  ratio {a / b:.3f}",
                      flush=True)


if __name__ == "__main__":
    main()
