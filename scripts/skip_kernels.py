"""Where the Triton engine's skipping time goes on CUDA (session 28): each kernel's time with
``skip=True`` and ``skip=False`` at 1920x1080, ring 4, depth only, on a wall (no tile active),
the bench's columns, scattered and noise tiles and the built-in scene, with the tiles computed.
Then (``--ncu``) four skip=True calls on the wall, for Nsight Compute to profile one ``hdao_rows``
launch where every program skips: the fixed cost of a program that computes nothing.

    python scripts/skip_kernels.py [--json OUT.json] [--ncu]
"""

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gpu_targets import kernel_times  # noqa: E402

from torch_hdao import hdao  # noqa: E402
from torch_hdao.bench import active_fraction_depth, noise_tiles_depth, scattered_tiles_depth, _scene  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    ap.add_argument("--ncu", action="store_true")
    args = ap.parse_args()
    h, w = 1080, 1920
    wall = active_fraction_depth(0.0, h, w).float().cuda()
    if args.ncu:
        for _ in range(4):
            hdao(wall, engine="triton")
        torch.cuda.synchronize()
        return
    scenes_ = [("wall", wall), ("columns 0.3", active_fraction_depth(0.3, h, w)),
               ("scattered 0.3", scattered_tiles_depth(0.3, h, w)), ("noise 0.3", noise_tiles_depth(0.3, h, w)),
               ("built-in scene", _scene(h, w, 0).depth)]
    rows = []
    for name, depth in scenes_:
        d = depth.float().cuda()
        assert torch.equal(hdao(d, engine="triton"), hdao(d, engine="shift", skip=False))
        _, st = hdao(d, engine="triton", return_stats=True)
        _, st_torch = hdao(d, engine="shift", return_stats=True)
        row = {"scene": name, "tiles_computed": st.tiles_computed, "tiles_total": st.tiles_total,
               "torch_active_fraction": round(st_torch.active_fraction, 3),
               "kernels_skip_us": kernel_times(lambda: hdao(d, engine="triton")),
               "kernels_full_us": kernel_times(lambda: hdao(d, engine="triton", skip=False))}
        rows.append(row)
        print(row, flush=True)
    out = {"device": torch.cuda.get_device_name(), "torch": torch.__version__, "rows": rows}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
