"""A model of the PCF kernels' L1 requests, no GPU needed (session 31): on gpu_targets' PCF scene
(1920x1080 receivers of the built-in scene, its 2048 x 2048 shadow map, 8x8 Gaussian with a depth
bias of 2e-4), the warp loads of ``pcf_fused`` (one a texel of each filtering receiver's footprint)
and of ``pcf_window`` (one a texel of each lane's window, then the footprints of the receivers too
far from its corner), and the 128-byte lines (or 32-byte sectors) each touches, summed over the
warps with a filtering lane. The filtering receivers are those the kernels' coarse test leaves
(min and max over the 8 x 8 blocks that hold the clamped footprint). A warp is 32 lanes of a
program's tile, TX lanes wide: TX * R receivers of 32 / TX rows.

    python scripts/pcf_loads.py [--layouts 16:1:0,8:2:1,4:4:2] [--bytes 128]
"""

import argparse
import math
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import lights, scenes  # noqa: E402

SIZE, MAP, BLOCK = 8, 2048, 8


def receivers():
    """Footprint corners (bx, by) and the filtering mask of gpu_targets' PCF scene."""
    s = scenes.render(1080, 1920, seed=0)
    light = scenes.default_light_view_proj()
    sm = scenes.render_shadow_map(s, light, size=MAP)[0, 0].float()
    uvz = lights.light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, light)[0].float()
    bx = torch.floor(uvz[0].double() * MAP - 0.5 - (SIZE - 2) * 0.5).long()
    by = torch.floor(uvz[1].double() * MAP - 0.5 - (SIZE - 2) * 0.5).long()
    zc = (uvz[2].double() - 2e-4).float()  # (the kernels round the threshold up; a model needs no more)
    tex = torch.where(sm.isnan(), -math.inf, sm)
    lo_b = -F.max_pool2d(-tex[None, None], BLOCK)[0, 0]
    hi_b = F.max_pool2d(tex[None, None], BLOCK)[0, 0]
    nb = MAP // BLOCK
    x0, x1 = bx.clamp(0, MAP - 1) // BLOCK, (bx + SIZE - 1).clamp(0, MAP - 1) // BLOCK
    y0, y1 = by.clamp(0, MAP - 1) // BLOCK, (by + SIZE - 1).clamp(0, MAP - 1) // BLOCK
    lo = torch.full_like(zc, math.inf)
    hi = torch.full_like(zc, -math.inf)
    for j in range(2):
        for k in range(2):
            cell = torch.minimum(y0 + j, y1) * nb + torch.minimum(x0 + k, x1)
            lo = torch.minimum(lo, lo_b.reshape(-1)[cell])
            hi = torch.maximum(hi, hi_b.reshape(-1)[cell])
    nan = uvz.isnan().any(0)
    todo = ~nan & ~((zc <= lo) & (zc > -math.inf)) & ~(zc > hi)
    return bx, by, todo


def distinct(addresses: torch.Tensor, live: torch.Tensor, unit: int) -> int:
    """Distinct units of each row's live addresses (texel indices), summed over rows."""
    a = torch.where(live, addresses // unit, -1).sort(-1).values
    return int((((a[:, 1:] != a[:, :-1]) & (a[:, 1:] >= 0)).sum(-1) + (a[:, 0] >= 0).long()).sum())


def footprints(bx, by, live, side, unit):
    """Warp loads and units touched reading a side x side square at (bx, by) in lanes `live`."""
    warps = live.any(-1)
    bx, by, live = bx[warps], by[warps], live[warps]
    units = sum(distinct((by + j).clamp(0, MAP - 1) * MAP + (bx + i).clamp(0, MAP - 1), live, unit)
                for j in range(side) for i in range(side))
    return side * side * int(warps.sum()), units


def model(bx, by, todo, tile_x, receivers, spread, unit):
    h, w = bx.shape
    rows = 32 // tile_x
    wide = tile_x * receivers
    hp, wp = math.ceil(h / rows) * rows, math.ceil(w / wide) * wide

    def lanes(t, fill):  # (warps, 32, receivers)
        out = torch.full((hp, wp), fill, dtype=t.dtype)
        out[:h, :w] = t
        return out.reshape(hp // rows, rows, wp // wide, tile_x, receivers).permute(0, 2, 1, 3, 4).reshape(-1, 32,
                                                                                                          receivers)
    bx, by, todo = lanes(bx, 0), lanes(by, 0), lanes(todo, False)
    big = 1 << 40
    ox = torch.where(todo, bx, big).amin(-1)
    oy = torch.where(todo, by, big).amin(-1)
    near = todo & (bx - ox[..., None] <= spread) & (by - oy[..., None] <= spread)
    if receivers == 1:  # pcf_fused: every filtering receiver reads its own footprint
        near = torch.zeros_like(todo)
    reads = near.any(-1)
    loads, units = footprints(torch.where(reads, ox, 0), torch.where(reads, oy, 0), reads, SIZE + spread, unit) \
        if receivers > 1 else (0, 0)
    alone = todo & ~near
    for k in range(receivers):
        more = footprints(bx[..., k], by[..., k], alone[..., k], SIZE, unit)
        loads, units = loads + more[0], units + more[1]
    return loads, units, float(alone.sum()) / max(1, int(todo.sum()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--layouts", default="16:1:0,8:1:0,32:1:0,8:2:1,16:2:1,4:4:2,8:4:2",
                    help="TX:RECEIVERS:SPREAD (receivers 1: pcf_fused)")
    ap.add_argument("--bytes", type=int, default=128, help="the unit counted: 128 (lines) or 32 (sectors)")
    args = ap.parse_args()
    bx, by, todo = receivers()
    print(f"receivers filtered: {float(todo.double().mean()):.3f} of {todo.numel()}")
    for layout in args.layouts.split(","):
        tile_x, r, spread = map(int, layout.split(":"))
        loads, units, alone = model(bx, by, todo, tile_x, r, spread, args.bytes // 4)
        kernel = "pcf_window" if r > 1 else "pcf_fused "
        print(f"{kernel} tiles {tile_x:2d} lanes wide, {r} a lane, spread {spread}: {loads / 1e6:.3f} M warp loads, "
              f"{units / 1e6:.2f} M {args.bytes}-byte units ({units / loads:.2f} a load); alone {alone:.4f}",
              flush=True)


if __name__ == "__main__":
    main()
