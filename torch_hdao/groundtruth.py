"""Ray-traced ambient occlusion of the built-in scene: the ground truth the benchmark scores against.

Cosine-weighted hemisphere rays from each visible surface point against the scene's analytic
primitives (Monte Carlo). AO = 1 - the fraction of rays that hit within ``max_distance``, which
under cosine weighting is the occluded share of the irradiance from a uniform sky.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import torch

from .scenes import Box, Scene, Sphere, cast_rays

__all__ = ["cosine_directions", "ao_at_points", "scene_ground_truth", "monte_carlo_rmse"]


def cosine_directions(count: int, seed: int = 0) -> torch.Tensor:
    """``count`` cosine-distributed unit directions about +z, stratified (float64, (count, 3))."""
    g = torch.Generator().manual_seed(seed)
    side = max(1, int(math.sqrt(count)))
    n = side * side
    i = torch.arange(n, dtype=torch.float64)
    u1 = ((i % side) + torch.rand(n, generator=g, dtype=torch.float64)) / side
    u2 = ((i // side) + torch.rand(n, generator=g, dtype=torch.float64)) / side
    r, phi = torch.sqrt(u1), 2 * math.pi * u2
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), torch.sqrt((1 - u1).clamp(min=0))], 1)


def _frame(normal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two tangents completing an orthonormal frame about each normal (N, 3)."""
    helper = torch.where((normal[:, 2].abs() < 0.9)[:, None], torch.tensor([0.0, 0.0, 1.0], dtype=normal.dtype),
                         torch.tensor([1.0, 0.0, 0.0], dtype=normal.dtype))
    t1 = torch.nn.functional.normalize(torch.cross(helper, normal, dim=1), dim=1)
    return t1, torch.cross(normal, t1, dim=1)


def ao_at_points(points: torch.Tensor, normals: torch.Tensor, prims: list[Sphere | Box], *, rays: int = 1024,
                 max_distance: float = math.inf, ground: bool = True, seed: int = 0,
                 chunk: int = 1 << 20) -> torch.Tensor:
    """Cosine-weighted AO (1 = unoccluded) at world points with unit normals, both (N, 3) float64.

    Every point uses the same stratified direction set rotated into its frame (``rays`` rounded
    down to a square). Rays start 1e-6 off the surface along the normal.
    """
    dirs = cosine_directions(rays, seed)
    t1, t2 = _frame(normals)
    per = max(1, chunk // dirs.shape[0])
    occluded = torch.empty(points.shape[0], dtype=torch.float64)
    # Chunks of nearby points (sorted along a coarse grid) test only the primitives within reach.
    order = torch.argsort(torch.floor(points[:, 0] / 2) * 1e6 + torch.floor(points[:, 1] / 2) * 1e3 + points[:, 2])
    for start in range(0, points.shape[0], per):
        sl = order[start : start + per]
        lo, hi = points[sl].min(0).values, points[sl].max(0).values
        nearby = [p for p in prims if _box_gap(p, lo, hi) <= max_distance]
        world = (dirs[None, :, 0:1] * t1[sl, None] + dirs[None, :, 1:2] * t2[sl, None]
                 + dirs[None, :, 2:3] * normals[sl, None])
        origin = (points[sl] + 1e-6 * normals[sl])[:, None].expand_as(world)
        t, _, _ = cast_rays(origin, world, nearby, ground=ground)
        occluded[sl] = (torch.isfinite(t) & (t <= max_distance)).double().mean(1)
    return 1.0 - occluded


def _box_gap(p: Sphere | Box, lo: torch.Tensor, hi: torch.Tensor) -> float:
    """Distance between a primitive's bounding box and the box [lo, hi]."""
    if isinstance(p, Sphere):
        c, r = torch.tensor(p.centre, dtype=torch.float64), p.radius
        plo, phi = c - r, c + r
    else:
        plo, phi = torch.tensor(p.lo, dtype=torch.float64), torch.tensor(p.hi, dtype=torch.float64)
    return float(torch.maximum(plo - hi, lo - phi).clamp(min=0).norm())


def monte_carlo_rmse(ao: torch.Tensor, rays: int) -> float:
    """The estimator's own RMSE over an image: sqrt(mean(p (1 - p) / rays)), p the occluded share."""
    p = 1.0 - ao.double()
    return float(torch.sqrt((p * (1 - p) / rays).mean()))


def _needs_rays(points: torch.Tensor, normals: torch.Tensor, on: torch.Tensor, prims: list[Sphere | Box],
                reach: float) -> torch.Tensor:
    """Points that some primitive could occlude within ``reach``. A point is never occluded by the
    convex primitive it lies on, nor by the ground (``on`` is the index from ``cast_rays``):
    its hemisphere looks away from them."""
    near = torch.zeros(points.shape[0], dtype=torch.bool)
    for i, p in enumerate(prims):
        if isinstance(p, Sphere):
            c = torch.tensor(p.centre, dtype=torch.float64)
            near |= ((points - c).norm(dim=1) < p.radius + reach) & (on != i)
        else:
            lo, hi = torch.tensor(p.lo, dtype=torch.float64), torch.tensor(p.hi, dtype=torch.float64)
            gap = torch.maximum(lo - points, points - hi).clamp(min=0).norm(dim=1)
            near |= (gap < reach) & (on != i)
    # Points on a primitive, near the ground and not facing straight up, see the ground.
    near |= (on >= 0) & (points[:, 2] < reach) & (normals[:, 2] < 1 - 1e-9)
    return near


def scene_ground_truth(scene: Scene, *, rays: int = 1024, max_distance: float = 1.0, seed: int = 0,
                       cache_dir: str | Path | None = None) -> tuple[torch.Tensor, float]:
    """Ray-traced AO of every pixel of ``scene`` (batch element 0), cached on disk.

    Args:
        scene: a rendered scene.
        rays: cosine-weighted rays per pixel.
        max_distance: occluders farther than this along the ray do not count (world units).
        seed: direction seed.
        cache_dir: where to cache (a ``.pt`` per scene, size and settings); None disables caching.

    Returns:
        ``(ao, own_rmse)``: AO (1, 1, H, W) float64 (1 for the sky) and the estimator's RMSE.
    """
    h, w = scene.depth.shape[-2:]
    prims = scene.primitives[0]
    key = hashlib.sha1(repr((h, w, prims, rays, max_distance, seed, scene.near, scene.far,
                             scene.intrinsics[0].tolist(), scene.cam_to_world[0].tolist())).encode()).hexdigest()[:16]
    path = Path(cache_dir) / f"gt_ao_{h}x{w}_{key}.pt" if cache_dir is not None else None
    if path is not None and path.exists():
        data = torch.load(path)
        return data["ao"], float(data["rmse"])
    k, pose = scene.intrinsics[0].double(), scene.cam_to_world[0].double()
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    d_cam = torch.stack([(xs - k[0, 2]) / k[0, 0], (ys - k[1, 2]) / k[1, 1], torch.ones_like(xs)], -1)
    z = scene.camera_z[0, 0].double().cpu()
    points = (pose[:3, 3] + (d_cam * z[..., None]) @ pose[:3, :3].T).reshape(-1, 3)
    n_hdao = scene.normals[0].double().cpu().permute(1, 2, 0).reshape(-1, 3)
    n_world = torch.stack([n_hdao[:, 0], -n_hdao[:, 1], n_hdao[:, 2]], 1) @ pose[:3, :3].T  # HDAO -> OpenCV -> world
    origin = pose[:3, 3].expand(h * w, 3)
    _, _, on = cast_rays(origin, d_cam.reshape(-1, 3) @ pose[:3, :3].T, prims)  # which primitive each pixel shows
    ao = torch.ones(h * w, dtype=torch.float64)
    todo = scene.hit[0, 0].reshape(-1).cpu() & _needs_rays(points, n_world, on, prims, max_distance)
    if todo.any():
        ao[todo] = ao_at_points(points[todo], n_world[todo], prims, rays=rays, max_distance=max_distance,
                                ground=True, seed=seed)
    ao = ao.view(1, 1, h, w)
    rmse = monte_carlo_rmse(ao, int(math.isqrt(rays)) ** 2)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"ao": ao, "rmse": rmse}, path)
    return ao, rmse
