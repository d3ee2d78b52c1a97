"""The demo: HDAO (and PCF shadows) on the built-in scene, PNGs and timings.

    python -m torch_hdao.demo --out out/demo
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from . import scenes
from .hdao import hdao
from .lights import light_space_uvz
from .pcf import pcf


def save_png(path: Path, image: torch.Tensor) -> None:
    """Write a (3, H, W) or (1, H, W) image in [0, 1] as PNG (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arr = image.detach().float().clamp(0, 1).cpu()
    if arr.shape[0] == 1:
        plt.imsave(path, arr[0].numpy(), cmap="gray", vmin=0.0, vmax=1.0)
    else:
        plt.imsave(path, arr.permute(1, 2, 0).contiguous().numpy())


def timed(fn, repeats: int = 3) -> tuple[torch.Tensor, float]:
    """Result of ``fn()`` and its median wall time in ms after one warm-up call."""
    out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return out, sorted(times)[len(times) // 2]


def shade(scene: scenes.Scene, ao: torch.Tensor | None = None, visibility: torch.Tensor | None = None) -> torch.Tensor:
    """A simple shading of the scene: ambient * AO + sun * visibility * n.l, on the albedo."""
    light = torch.tensor([0.4, 0.8, -0.45], dtype=scene.normals.dtype)
    light = light / light.norm()
    ndl = (scene.normals * light.view(1, 3, 1, 1)).sum(1, keepdim=True).clamp(min=0)
    ambient = 0.55 * (ao if ao is not None else 1.0)
    direct = 0.6 * ndl * (visibility if visibility is not None else 1.0)
    lit = scene.albedo * (ambient + direct)
    return torch.where(scene.hit, lit, scene.albedo)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torch_hdao.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder for the PNGs")
    parser.add_argument("--height", type=int, default=768)
    parser.add_argument("--width", type=int, default=1024)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--shadow-map-size", type=int, default=1024)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    scene = scenes.render(args.height, args.width, seed=args.seed)
    print(f"scene {args.width}x{args.height} (seed {args.seed}) ray-cast in {time.perf_counter() - t0:.2f} s")
    save_png(args.out / "albedo.png", scene.albedo[0])
    save_png(args.out / "depth.png", scene.camera_z[0].clamp(max=20) / 20)
    save_png(args.out / "shaded_no_ao.png", shade(scene)[0])

    print(f"{'variant':28s} {'time (ms)':>10s} {'mean AO':>8s} {'tiles':>6s}")
    for normals in (False, True):
        for rings in (1, 2, 3, 4):
            def run():
                return hdao(scene.depth, normals=scene.normals if normals else None, rings=rings,
                            near=scene.near, far=scene.far, return_stats=True)

            (ao, stats), ms = timed(run)
            name = f"hdao_rings{rings}_{'normals' if normals else 'depth'}"
            save_png(args.out / f"{name}.png", ao[0])
            save_png(args.out / f"shaded_{name}.png", shade(scene, ao=ao)[0])
            print(f"{name:28s} {ms:10.1f} {float(ao.mean()):8.4f} {stats.active_fraction:6.0%}")

    # Shadows: the sun's shadow map ray-cast from the light, receivers from the camera's depth.
    light = scenes.default_light_view_proj()
    shadow_map = scenes.render_shadow_map(scene, light, size=args.shadow_map_size)
    uvz = light_space_uvz(scene.camera_z, scene.intrinsics, scene.cam_to_world, light)
    covered = ((uvz >= 0) & (uvz <= 1)).all(1, keepdim=True) & scene.hit  # inside the light's frustum
    ao, _ = timed(lambda: hdao(scene.depth, normals=scene.normals, near=scene.near, far=scene.far))
    print(f"{'shadow filter':28s} {'time (ms)':>10s} {'lit':>8s} {'filtered':>8s}")
    for name, opts in [("pcf_2x2_hard", dict(size=2)),
                       ("pcf_8x8_uniform", dict(size=8, kernel="uniform")),
                       ("pcf_8x8_gaussian", dict(size=8, kernel="gaussian"))]:
        def run():
            return pcf(shadow_map, uvz, depth_bias=2e-4, receiver_plane_bias=True, return_stats=True, **opts)

        (vis, stats), ms = timed(run)
        vis = torch.where(covered, vis, torch.ones_like(vis))  # outside the map: unshadowed
        save_png(args.out / f"{name}.png", vis[0])
        save_png(args.out / f"shaded_{name}.png", shade(scene, ao=ao, visibility=vis)[0])
        print(f"{name:28s} {ms:10.1f} {float(vis.mean()):8.4f} {stats.filtered / stats.receivers:8.0%}")
    print(f"wrote PNGs to {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
