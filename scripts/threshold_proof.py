"""How often ``hdao_rows`` takes its threshold search (``_search``, ~3400 SASS instructions): where
the float32 proof of a pixel's candidate thresholds fails (``_thresholds`` in triton_jit.py, its
arithmetic written again here in torch). A warp runs the search when one of its 32 threads needs
it; a thread holds a column of 4 pixels, and a warp (this script assumes Triton's layout) 4 rows
of 32 columns of a tile. On the CPU, for the benchmark's 1080p scene, both sources: camera Z, and
``z + n.z * normal_scale`` (the normal test's, which runs the same code a second time).

    python scripts/threshold_proof.py [--size 1080x1920]
"""

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import reduced, scenes  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402
from torch_hdao.depth import camera_z  # noqa: E402


def key(x: torch.Tensor) -> torch.Tensor:
    """torch_hdao.reduced's order keys as int32, so that ``key - 1`` wraps as the kernel's does."""
    return reduced._key(x).to(torch.int32)


def proof_holds(c: torch.Tensor, accept: float, reject: float) -> torch.Tensor:
    """The kernel's ``ok | nan`` for float32 centres ``c``."""
    accept_hi, accept_lo, reject_hi, reject_lo = TK._radius_midpoints(accept, reject)
    c64 = c.double()
    ka = key((c64 - (accept_hi + accept_lo)).float())
    kr = key((c64 - (reject_hi + reject_lo)).float())
    acc, rej = torch.tensor(accept, dtype=torch.float32), torch.tensor(reject, dtype=torch.float32)
    ok = ((c - reduced._unkey(ka - 1)) > acc) & ~((c - reduced._unkey(ka + 1)) > acc) \
        & ~((c - reduced._unkey(kr - 1)) < rej) & ((c - reduced._unkey(kr + 1)) < rej)
    return ok | (c != c)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="1080x1920")
    args = ap.parse_args()
    h, w = map(int, args.size.split("x"))
    s = scenes.render(h, w, seed=0)
    accept, reject, normal_scale = TK.f32s(0.00312, 0.43, 0.3)
    z = camera_z(s.depth, near=s.near, far=s.far).float()[:, 0]
    offset = z + s.normals[:, 2].float() * torch.tensor(normal_scale, dtype=torch.float32)
    for name, c in (("camera Z", z), ("offset Z", offset)):
        fails = ~proof_holds(c[0], accept, reject)
        hp, wp = h // 4 * 4, w // 32 * 32
        warps = fails[:hp, :wp].reshape(hp // 4, 4, wp // 32, 32).any(3).any(1)
        print(f"{name}: {int(fails.sum())} of {fails.numel()} pixels fail the proof; "
              f"{int(warps.sum())} of {warps.numel()} warps (4 x 32 pixels) would take the search")


if __name__ == "__main__":
    main()
