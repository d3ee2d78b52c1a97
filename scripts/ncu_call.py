"""Four calls of one Triton operator at 1920x1080 on CUDA, for Nsight Compute to profile one of
them (``ncu --kernel-name regex:NAME --launch-skip 2 --launch-count 1 python3 scripts/ncu_call.py WHAT``).

    python scripts/ncu_call.py depth|normals|pcf|columns|noise [--skip]

``depth`` and ``normals``: ``hdao`` ring 4 on the built-in scene (``skip=False`` unless
``--skip``); ``columns`` and ``noise``: depth only on the skip sweep's columns at 0.1 (0.02 of the
tiles active) and noise tiles (0.30), where skipping's fixed cost shows; ``pcf``: the 8x8
Gaussian filter of ``scripts/gpu_targets.py`` (``skip=True`` with ``--skip``).
"""

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import hdao, lights, pcf, scenes  # noqa: E402
from torch_hdao.bench import active_fraction_depth, noise_tiles_depth  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=("depth", "normals", "pcf", "columns", "noise"))
    ap.add_argument("--skip", action="store_true")
    args = ap.parse_args()
    s = scenes.render(1080, 1920, seed=0)
    if args.what == "pcf":
        light = scenes.default_light_view_proj()
        sm = scenes.render_shadow_map(s, light, size=2048).cuda()
        uvz = lights.light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, light).cuda()
        call = lambda: pcf(sm, uvz, size=8, kernel="gaussian", depth_bias=2e-4, method="triton",  # noqa: E731
                           skip=args.skip)
    else:
        # The sweep's scenes as gpu_targets.py's skip part calls them: the default near and far.
        sweep = {"columns": lambda: active_fraction_depth(0.1, 1080, 1920), "noise": lambda: noise_tiles_depth(0.3, 1080, 1920)}
        d = sweep[args.what]().float().cuda() if args.what in sweep else s.depth.cuda()
        kw = {} if args.what in sweep else dict(near=s.near, far=s.far)
        n = s.normals.cuda() if args.what == "normals" else None
        call = lambda: hdao(d, normals=n, engine="triton", skip=args.skip, **kw)  # noqa: E731
    for _ in range(4):
        call()
    torch.cuda.synchronize()


if __name__ == "__main__":
    main()
