"""How many of ``pcf_fused``'s programs take the clamped footprint path (PCF_INSIDE): those with a
filtered receiver whose footprint crosses the map's edge. On the CPU, for gpu_targets.py's PCF
scene (1080p receivers, a 2048 x 2048 map, 8 x 8), programs of 128 receivers in raster order.

The kernel filters the receivers its block bounds cannot answer (pcf_bounds' 8 x 8 blocks, NaN
as -inf, over the blocks that hold the clamped footprint), written again here in torch; the
receivers that the exact footprint test (``pcf``'s own) cannot answer are a subset of them.

    python scripts/pcf_crossings.py [--size 8] [--block 128]
"""

import argparse
import importlib
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import lights, scenes  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402

pcf_module = importlib.import_module("torch_hdao.pcf")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=8)
    ap.add_argument("--block", type=int, default=128)
    args = ap.parse_args()
    s = scenes.render(1080, 1920, seed=0)
    light = scenes.default_light_view_proj()
    shadow_map = scenes.render_shadow_map(s, light, size=2048)
    uvz = lights.light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, light)
    n, (hs, ws) = args.size, shadow_map.shape[-2:]
    u, v, z = uvz[:, 0].double(), uvz[:, 1].double(), uvz[:, 2]
    valid = ~(u.isnan() | v.isnan() | z.isnan())

    # The footprints' first texels, as pcf() and the kernel form them.
    (bx, _), (by, _) = (pcf_module._footprint_base(t, torch.tensor(float(e), dtype=torch.float64), n, torch.float32)
                        for t, e in ((u, ws), (v, hs)))
    crossing = valid & ((bx < 0) | (bx > ws - n) | (by < 0) | (by > hs - n))
    zc = pcf_module._compare_depth(z, 2e-4)
    lit, dark = pcf_module._footprint_bounds(shadow_map, bx, by, zc, zc, n)
    exact_todo = valid & ~lit & ~dark
    # The kernel's test: block bounds over the blocks of the clamped footprint.
    sb = TK.PCF_SKIP_BLOCK
    texels = torch.nan_to_num(shadow_map[:, 0], nan=-float("inf"))
    block_hi = F.max_pool2d(texels, sb, sb, ceil_mode=True)
    block_lo = -F.max_pool2d(-texels, sb, sb, ceil_mode=True)
    x0, x1 = (bx.clamp(0, ws - 1) // sb), ((bx + n - 1).clamp(0, ws - 1) // sb)
    y0, y1 = (by.clamp(0, hs - 1) // sb), ((by + n - 1).clamp(0, hs - 1) // sb)
    lo = torch.full_like(zc, float("inf"))
    hi = torch.full_like(zc, -float("inf"))
    span = -(-(n - 1) // sb) + 1
    for j in range(span):
        for k in range(span):
            cy, cx = torch.minimum(y0 + j, y1), torch.minimum(x0 + k, x1)
            lo = torch.minimum(lo, block_lo[0][cy, cx])
            hi = torch.maximum(hi, block_hi[0][cy, cx])
    todo = valid & ~((zc <= lo) & (zc > -float("inf"))) & ~(zc > hi)
    assert bool((todo | ~exact_todo).all()), "the block test answered a receiver the exact test cannot"

    def programs(mask):
        flat = mask.reshape(-1).float()
        return F.pad(flat, (0, (-flat.numel()) % args.block)).view(-1, args.block).amax(1) > 0

    total = programs(torch.ones_like(valid)).numel()
    filtering, clamped = int(programs(todo).sum()), int(programs(todo & crossing).sum())
    print(f"{n}x{n}, {uvz.shape[-2]}x{uvz.shape[-1]} receivers, {hs}x{ws} map, {args.block} a program: {total} programs")
    print(f"receivers: {int(valid.sum())} valid, {int(crossing.sum())} crossing the edge, {int(todo.sum())} filtered "
          f"(the exact footprint test: {int(exact_todo.sum())}), {int((todo & crossing).sum())} of them crossing")
    print(f"programs that filter: {filtering}; of them on the clamped path: {clamped} "
          f"({100 * clamped / max(filtering, 1):.1f}%), with one to {args.block - 1} crossing lanes: "
          f"{int((programs(todo & crossing) & programs(todo & ~crossing)).sum())}")


if __name__ == "__main__":
    main()
