"""How many tiles ``hdao_rows`` runs its pairs on with and without the quad-minima test
(HDAO_QUAD_MINIMA), on the CPU: the built-in scene and the benchmark's skipping scenes, ring 4,
depth only, the default kernel scale.

The kernel's two tests are written again here in torch: the bounds test on each tile's exact
apron (the kernel reads block bounds, a superset, so it keeps at least these tiles), then, per
pixel, ``fl(c - least) > accept`` with ``least`` the least over the gather locations of the larger
of the main and twin quads' least texels (NaN left out). "with a reject side" asks as well, at
the same location, that the smaller of the two quads' greatest texels pass ``fl(c - g) <
reject`` (not built: it keeps the same tiles). "holding a valley" counts the tiles with a pixel
whose pairs pass (the ones that must run).

    python scripts/quad_minima_tiles.py [--sizes 1080x1920,480x640]
"""

import argparse
import math
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import bench, scenes  # noqa: E402
from torch_hdao.depth import camera_z  # noqa: E402
from torch_hdao.hdao_engines import valley_units_shift  # noqa: E402
from torch_hdao.pattern import default_kernel_scale, valley_pairs  # noqa: E402

ACCEPT, REJECT, TILE = 0.00312, 0.43, 32


def tile_counts(z: torch.Tensor) -> tuple[int, int, int, int, int]:
    """(tiles, kept by the bounds, kept by bounds and quads, by bounds and quads with a reject
    side, holding a valley) for camera Z (H, W)."""
    h, w = z.shape
    pairs = valley_pairs(4, default_kernel_scale(h, w))
    r = pairs.reach
    hb, wb = -(-h // TILE), -(-w // TILE)
    hh, ww = hb * TILE, wb * TILE
    # Edge-padded to whole tiles plus the reach, and one texel more for the quads' right and bottom texels.
    zp = F.pad(z[None, None], (r, ww - w + r + 1, r, hh - h + r + 1), mode="replicate")[0, 0]
    c = zp[r:r + hh, r:r + ww]
    known = torch.where(zp == zp, zp, math.inf)
    quad = torch.minimum(torch.minimum(known[:-1, :-1], known[:-1, 1:]), torch.minimum(known[1:, :-1], known[1:, 1:]))
    known = torch.where(zp == zp, zp, -math.inf)
    quad_hi = torch.maximum(torch.maximum(known[:-1, :-1], known[:-1, 1:]), torch.maximum(known[1:, :-1], known[1:, 1:]))
    least = torch.full_like(c, math.inf)
    both = torch.zeros(c.shape, dtype=torch.bool)
    for (mx, my), (tx, ty) in zip(pairs.main_quads, pairs.twin_quads):
        def at(m, dx, dy):
            return m[r + dy:r + dy + hh, r + dx:r + dx + ww]
        lo = torch.maximum(at(quad, mx, my), at(quad, tx, ty))
        least = torch.minimum(least, lo)
        both |= ((c - lo) > ACCEPT) & ((c - torch.minimum(at(quad_hi, mx, my), at(quad_hi, tx, ty))) < REJECT)
    may = (c - least) > ACCEPT
    # The shift engine's sums on the same padded map (the tiles and their reach).
    accept, reject = (torch.tensor(v, dtype=z.dtype) for v in (ACCEPT, REJECT))
    valley = valley_units_shift([zp[None, :hh + 2 * r, :ww + 2 * r]], pairs, r, accept, reject)[0] > 0
    kept = torch.zeros(hb, wb, dtype=torch.bool)
    for ty in range(hb):
        for tx in range(wb):
            centre = c[ty * TILE:(ty + 1) * TILE, tx * TILE:(tx + 1) * TILE]
            apron = zp[ty * TILE:(ty + 1) * TILE + 2 * r, tx * TILE:(tx + 1) * TILE + 2 * r]
            cs, aps = centre[centre == centre], apron[apron == apron]
            if cs.numel() and aps.numel():
                kept[ty, tx] = bool((cs.max() - aps.min() > ACCEPT) & (cs.min() - aps.max() < REJECT))

    def tiles(mask: torch.Tensor) -> torch.Tensor:
        return mask.view(hb, TILE, wb, TILE).any(3).any(1)

    return (hb * wb, int(kept.sum()), int((kept & tiles(may)).sum()), int((kept & tiles(both)).sum()),
            int((kept & tiles(valley)).sum()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1080x1920,480x640")
    args = ap.parse_args()
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.split("x"))
        s = scenes.render(h, w, seed=0)
        depths = [("built-in scene", s.depth), ("columns 0.3", bench.active_fraction_depth(0.3, h, w)),
                  ("scattered tiles", bench.scattered_tiles_depth(0.3, h, w)),
                  ("noise tiles", bench.noise_tiles_depth(0.3, h, w)), ("spheres", bench.spheres_depth(0.07, h, w))]
        for name, depth in depths:
            z = camera_z(depth.float(), s.near, s.far)[0, 0]
            n, bounds, quads, with_reject, exact = tile_counts(z)
            print(f"{w}x{h} {name:16s} tiles {n}: bounds {bounds / n:.3f}, bounds and quads {quads / n:.3f} "
                  f"(with a reject side {with_reject / n:.3f}), holding a valley {exact / n:.3f}", flush=True)


if __name__ == "__main__":
    main()
