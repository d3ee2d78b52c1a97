#!/usr/bin/env python3
"""Augment RGB-D data with ambient occlusion and cast shadows, and write a grid of samples.

    python examples/augment_rgbd.py --out out/augment_grid.png                 # the built-in scene
    python examples/augment_rgbd.py --image rgb.png --depth depth.png --depth-scale 0.001 \\
        --fx 525 --fy 525 --out out/grid.png                                      # your RGB-D pair
    python examples/augment_rgbd.py --image rgb.png --depth depth.npy --fx 600 --out out/grid.png

A 16-bit depth PNG holds depth / scale (e.g. millimetres with --depth-scale 0.001); a .npy holds
metres. Without --cx/--cy the principal point is the image centre.
"""

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import kornia.augmentation as K  # noqa: E402
from tqdm import tqdm  # noqa: E402

from torch_hdao import scenes  # noqa: E402
from torch_hdao.augment import RandomAmbientOcclusion, RandomCastShadow  # noqa: E402


def load_pair(args):
    import matplotlib.image as mpimg
    import numpy as np

    rgb = mpimg.imread(args.image)
    rgb = rgb.astype(np.float32) / (255.0 if rgb.dtype == np.uint8 else 1.0)
    image = torch.from_numpy(np.ascontiguousarray(rgb[..., :3])).permute(2, 0, 1)[None]
    if args.depth.endswith(".npy"):
        depth = torch.from_numpy(np.load(args.depth).astype(np.float32))
    else:
        from PIL import Image  # matplotlib's own dependency; reads 16-bit PNGs losslessly

        depth = torch.from_numpy(np.asarray(Image.open(args.depth)).astype(np.float32)) * args.depth_scale
    depth = depth[None, None]
    h, w = depth.shape[-2:]
    fy = args.fy or args.fx
    k = torch.tensor([[args.fx, 0, args.cx if args.cx is not None else (w - 1) / 2],
                      [0, fy, args.cy if args.cy is not None else (h - 1) / 2], [0, 0, 1]], dtype=torch.float32)[None]
    return image, depth, k


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--image")
    p.add_argument("--depth")
    p.add_argument("--depth-scale", type=float, default=0.001, help="metres per unit of a 16-bit depth PNG")
    p.add_argument("--fx", type=float)
    p.add_argument("--fy", type=float)
    p.add_argument("--cx", type=float)
    p.add_argument("--cy", type=float)
    p.add_argument("--batches", type=int, default=3)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("out/augment_grid.png"))
    args = p.parse_args()
    torch.manual_seed(args.seed)
    if args.image:
        if not (args.depth and args.fx):
            p.error("--image needs --depth and --fx")
        image, depth, k = load_pair(args)
    else:
        s = scenes.render(240, 320, seed=args.seed)
        image, depth, k = s.albedo, s.camera_z, s.intrinsics
    pipeline = K.AugmentationSequential(RandomCastShadow(p=0.8, camera_matrix=k), K.RandomHorizontalFlip(p=0.5),
                                        RandomAmbientOcclusion(p=0.8))
    rows = []
    for _ in tqdm(range(args.batches), desc="batches"):
        rgbd = torch.cat([image, depth], 1).expand(args.batch_size, -1, -1, -1)
        rows.append(pipeline(rgbd)[:, :3])
    grid = torch.cat([torch.cat(list(r), 2) for r in rows], 1)  # rows of samples
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args.out.parent.mkdir(parents=True, exist_ok=True)
    plt.imsave(args.out, grid.clamp(0, 1).permute(1, 2, 0).numpy())
    print(f"wrote {args.out} ({args.batches} batches x {args.batch_size})")


if __name__ == "__main__":
    main()
