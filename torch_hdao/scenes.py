"""A procedural test scene, ray-cast from analytic primitives: no files, no downloads.

The world is right-handed with Z up; the ground is the plane ``z = 0``. Boxes (axis-aligned) and
spheres rest on it, some touching each other (creases, a sphere against a box), a long low box
makes a step, and the sky beyond every primitive and past the far plane reads as the far plane.
The camera is a pinhole with OpenCV axes (x right, y down, z forward) looking slightly down.

Everything is computed in float64 and deterministic for a given seed and resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

__all__ = ["Sphere", "Box", "Scene", "make_primitives", "render", "cast_rays", "look_camera"]


@dataclass(frozen=True)
class Sphere:
    centre: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class Box:
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


@dataclass
class Scene:
    """One rendered view of the procedural scene (batch of 1 per seed, stacked).

    Attributes:
        depth: NDC depth, Direct3D convention (0 near, 1 far), (B, 1, H, W).
        camera_z: camera-space Z (far for the sky), (B, 1, H, W).
        normals: camera-space unit normals in HDAO's left-handed view space (+x right, +y up,
            +z away; facing the camera means n.z < 0), (B, 3, H, W); (0, 0, -1) for the sky.
        albedo: RGB in [0, 1], (B, 3, H, W).
        hit: True where a primitive was hit within the far plane, (B, 1, H, W).
        intrinsics: pinhole K in pixels, (B, 3, 3), kornia's layout and convention (pixel centres
            at integer coordinates: ``kornia.geometry.depth.depth_to_3d_v2(camera_z[:, 0], K)``
            gives the camera-frame points).
        cam_to_world: camera-to-world rigid transform, (B, 4, 4).
        near, far: the clip planes used for ``depth``.
        primitives: per batch element, the list of primitives (ground first, as None).
    """

    depth: torch.Tensor
    camera_z: torch.Tensor
    normals: torch.Tensor
    albedo: torch.Tensor
    hit: torch.Tensor
    intrinsics: torch.Tensor
    cam_to_world: torch.Tensor
    near: float
    far: float
    primitives: list[list[Sphere | Box]] = field(default_factory=list)

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> "Scene":
        """The same scene with its image tensors in ``dtype`` on ``device``."""
        conv = dict(dtype=dtype, device=device)
        return Scene(self.depth.to(**conv), self.camera_z.to(**conv), self.normals.to(**conv),
                     self.albedo.to(**conv), self.hit.to(device=device), self.intrinsics.to(**conv),
                     self.cam_to_world.to(**conv), self.near, self.far, self.primitives)


def make_primitives(seed: int) -> list[Sphere | Box]:
    """The scene's boxes and spheres for ``seed``: a fixed layout with seeded sizes and positions.

    Touching pairs are built to touch exactly (shared faces, a sphere tangent to a box side).
    """
    g = torch.Generator().manual_seed(seed)

    def u(lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(torch.rand((), generator=g, dtype=torch.float64))

    prims: list[Sphere | Box] = []
    # A step: a long low platform across the back of the view.
    step_y = u(9.0, 11.0)
    prims.append(Box((-30.0, step_y, 0.0), (30.0, step_y + 40.0, u(0.2, 0.35))))
    # Box A on the ground, box B against its right face (a crease between them and the ground).
    ax, ay = u(-1.5, -0.5), u(4.5, 5.5)
    a_w, a_d, a_h = u(0.8, 1.2), u(0.8, 1.2), u(0.8, 1.4)
    prims.append(Box((ax, ay, 0.0), (ax + a_w, ay + a_d, a_h)))
    b_w, b_h = u(0.6, 1.0), u(0.4, 0.7)
    prims.append(Box((ax + a_w, ay + u(-0.2, 0.2), 0.0), (ax + a_w + b_w, ay + a_d, b_h)))
    # A sphere resting on the ground, tangent to box A's left face.
    r = u(0.35, 0.55)
    prims.append(Sphere((ax - r, ay + a_d * u(0.3, 0.7), r), r))
    # A second sphere resting on the ground, touching the first.
    r2 = u(0.2, 0.35)
    first = prims[-1]
    # Place it behind-left so that the centres are r + r2 apart (both rest on z = 0).
    dz = r - r2
    horiz = math.sqrt((r + r2) ** 2 - dz**2)
    ang = u(2.2, 2.8)
    prims.append(Sphere((first.centre[0] + horiz * math.cos(ang), first.centre[1] + horiz * math.sin(ang), r2), r2))
    # A few more, placed without overlap.
    for _ in range(4):
        for _attempt in range(20):
            cx, cy = u(-4.0, 4.0), u(3.0, 8.5)
            if all(_clear(p, cx, cy, 0.9) for p in prims[1:]):
                break
        if u(0.0, 1.0) < 0.5:
            rr = u(0.25, 0.6)
            prims.append(Sphere((cx, cy, rr), rr))
        else:
            s, hgt = u(0.3, 0.7), u(0.3, 1.2)
            prims.append(Box((cx - s, cy - s, 0.0), (cx + s, cy + s, hgt)))
    return prims


def _clear(p: Sphere | Box, x: float, y: float, margin: float) -> bool:
    if isinstance(p, Sphere):
        return math.hypot(p.centre[0] - x, p.centre[1] - y) > p.radius + margin
    return not (p.lo[0] - margin < x < p.hi[0] + margin and p.lo[1] - margin < y < p.hi[1] + margin)


def look_camera(height: int, width: int, *, eye_height: float = 1.6, pitch_deg: float = 12.0,
                fov_x_deg: float = 70.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Pinhole intrinsics (3, 3) and camera-to-world (4, 4) of the scene's camera, float64."""
    fx = 0.5 * width / math.tan(math.radians(fov_x_deg) / 2)
    # Kornia's convention: pixel (u, v) has its centre at integer coordinates.
    k = torch.tensor([[fx, 0.0, (width - 1) / 2], [0.0, fx, (height - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    t = math.radians(pitch_deg)
    right = (1.0, 0.0, 0.0)
    down = (0.0, -math.sin(t), -math.cos(t))
    forward = (0.0, math.cos(t), -math.sin(t))
    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = torch.tensor(right), torch.tensor(down), torch.tensor(forward)
    pose[:3, 3] = torch.tensor((0.0, 0.0, eye_height))
    return k, pose


def cast_rays(origins: torch.Tensor, dirs: torch.Tensor, prims: list[Sphere | Box],
              ground: bool = True) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Nearest hit of rays against the ground plane z = 0 and the primitives.

    Args:
        origins: (..., 3) ray origins, float64.
        dirs: (..., 3) ray directions (any length; ``t`` is in units of it).
        prims: spheres and boxes.
        ground: include the ground plane.

    Returns:
        ``(t, normal, index)``: hit parameter (inf where nothing is hit), world-space unit normal,
        and the index of the hit primitive (-1 ground, -2 nothing, else position in ``prims``).
    """
    shape = origins.shape[:-1]
    inf = torch.full(shape, math.inf, dtype=origins.dtype, device=origins.device)
    t_best = inf.clone()
    n_best = torch.zeros(*shape, 3, dtype=origins.dtype, device=origins.device)
    idx = torch.full(shape, -2, dtype=torch.long, device=origins.device)
    eps = 1e-9
    if ground:
        tg = torch.where(dirs[..., 2] < 0, -origins[..., 2] / dirs[..., 2].clamp(max=-1e-300), inf)
        tg = torch.where(tg > eps, tg, inf)
        better = tg < t_best
        t_best = torch.where(better, tg, t_best)
        n_best[better] = torch.tensor([0.0, 0.0, 1.0], dtype=origins.dtype, device=origins.device)
        idx[better] = -1
    for i, p in enumerate(prims):
        if isinstance(p, Sphere):
            c = torch.tensor(p.centre, dtype=origins.dtype, device=origins.device)
            oc = origins - c
            a = (dirs * dirs).sum(-1)
            bh = (oc * dirs).sum(-1)
            cc = (oc * oc).sum(-1) - p.radius**2
            disc = bh * bh - a * cc
            sq = disc.clamp(min=0).sqrt()
            t0 = (-bh - sq) / a
            t1 = (-bh + sq) / a
            t = torch.where(t0 > eps, t0, t1)
            t = torch.where((disc >= 0) & (t > eps), t, inf)
            better = t < t_best
            hitp = origins + t[..., None] * dirs
            normal = (hitp - c) / p.radius
        else:
            lo = torch.tensor(p.lo, dtype=origins.dtype, device=origins.device)
            hi = torch.tensor(p.hi, dtype=origins.dtype, device=origins.device)
            with torch.no_grad():
                inv = 1.0 / torch.where(dirs.abs() < 1e-300, torch.full_like(dirs, 1e-300), dirs)
            ta, tb = (lo - origins) * inv, (hi - origins) * inv
            tmin = torch.minimum(ta, tb)
            tmax = torch.maximum(ta, tb)
            t_enter, axis = tmin.max(-1)
            t_exit = tmax.min(-1).values
            ok = (t_enter <= t_exit) & (t_exit > eps)
            t = torch.where(t_enter > eps, t_enter, inf)  # rays starting inside a box see no face
            t = torch.where(ok, t, inf)
            better = t < t_best
            sign = -torch.sign(dirs.gather(-1, axis[..., None]))[..., 0]
            normal = torch.zeros_like(dirs)
            normal.scatter_(-1, axis[..., None], sign[..., None])
        t_best = torch.where(better, t, t_best)
        n_best = torch.where(better[..., None], normal, n_best)
        idx = torch.where(better, torch.full_like(idx, i), idx)
    return t_best, n_best, idx


_PALETTE = torch.tensor([[0.85, 0.35, 0.30], [0.30, 0.55, 0.85], [0.90, 0.75, 0.30],
                         [0.45, 0.75, 0.40], [0.70, 0.45, 0.80], [0.80, 0.80, 0.80]], dtype=torch.float64)


def render(height: int = 768, width: int = 1024, *, seed: int = 0, batch: int = 1,
           near: float = 0.1, far: float = 1000.0, dtype: torch.dtype = torch.float32,
           device: torch.device | str | None = None) -> Scene:
    """Ray-cast the procedural scene at any resolution.

    Args:
        height, width: image size in pixels.
        seed: layout seed; batch element ``i`` uses ``seed + i``.
        batch: number of views.
        near, far: clip planes for the NDC depth (the sample's 0.1 and 1000 by default).
        dtype, device: of the returned image tensors (computed in float64 on the CPU).

    Returns:
        A :class:`Scene`.

    Example:
        >>> s = render(48, 64, seed=3)
        >>> s.depth.shape, s.normals.shape, s.albedo.shape
        (torch.Size([1, 1, 48, 64]), torch.Size([1, 3, 48, 64]), torch.Size([1, 3, 48, 64]))
    """
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be >= 1, got {height}x{width}")
    if not 0 < near < far:
        raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
    k, pose = look_camera(height, width)
    ys, xs = torch.meshgrid(torch.arange(height, dtype=torch.float64),
                            torch.arange(width, dtype=torch.float64), indexing="ij")
    # Ray directions in camera coordinates with z = 1, so the hit parameter t is camera Z.
    d_cam = torch.stack([(xs - k[0, 2]) / k[0, 0], (ys - k[1, 2]) / k[1, 1], torch.ones_like(xs)], -1)
    d_world = d_cam @ pose[:3, :3].T
    origin = pose[:3, 3].expand_as(d_world)
    out = {key: [] for key in ("depth", "z", "normals", "albedo", "hit")}
    prims_all = []
    for i in range(batch):
        prims = make_primitives(seed + i)
        prims_all.append(prims)
        t, n_world, idx = cast_rays(origin, d_world, prims)
        hit = torch.isfinite(t) & (t <= far)
        z = torch.where(hit, t, torch.full_like(t, far))
        q = far / (far - near)
        depth = torch.where(hit, q * (1.0 - near / z), torch.ones_like(z)).clamp(0.0, 1.0)
        n_cam = n_world @ pose[:3, :3]  # world -> OpenCV camera (rotation transpose)
        n_hdao = torch.stack([n_cam[..., 0], -n_cam[..., 1], n_cam[..., 2]], -1)  # y up
        n_hdao = torch.where(hit[..., None], n_hdao, torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))
        hitp = origin + t.clamp(max=far)[..., None] * d_world
        checker = ((hitp[..., 0].floor() + hitp[..., 1].floor()) % 2 == 0).to(torch.float64)
        ground_col = (0.55 + 0.15 * checker)[..., None] * torch.tensor([1.0, 0.97, 0.9], dtype=torch.float64)
        obj_col = _PALETTE[idx.clamp(min=0) % len(_PALETTE)]
        sky = torch.tensor([0.55, 0.7, 0.95], dtype=torch.float64).expand_as(obj_col)
        albedo = torch.where((idx == -1)[..., None], ground_col, obj_col)
        albedo = torch.where(hit[..., None], albedo, sky)
        out["depth"].append(depth[None])
        out["z"].append(z[None])
        out["normals"].append(n_hdao.permute(2, 0, 1))
        out["albedo"].append(albedo.permute(2, 0, 1))
        out["hit"].append(hit[None])
    conv = dict(dtype=dtype, device=device)
    return Scene(
        depth=torch.stack(out["depth"]).to(**conv),
        camera_z=torch.stack(out["z"]).to(**conv),
        normals=torch.stack(out["normals"]).to(**conv),
        albedo=torch.stack(out["albedo"]).to(**conv),
        hit=torch.stack(out["hit"]).to(device=device),
        intrinsics=k.expand(batch, 3, 3).to(**conv),
        cam_to_world=pose.expand(batch, 4, 4).to(**conv),
        near=near, far=far, primitives=prims_all,
    )


def default_light_view_proj(direction: tuple[float, float, float] = (-0.62, -0.45, 0.64)) -> torch.Tensor:
    """The scene's sun: a directional light from ``direction`` (towards the light) covering the
    objects in front of the camera, (4, 4) float64."""
    from .lights import directional_light

    return directional_light(direction, centre=(0.0, 6.5, 0.5), radius=7.5)


def render_shadow_map(scene: Scene, light_view_proj: torch.Tensor | None = None, size: int = 1024,
                      dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Ray-cast the scene's primitives from the light: a (B, 1, size, size) shadow map of NDC z.

    Texel (i, j) casts the ray through its centre's NDC ``((i + 0.5) / size * 2 - 1,
    1 - (j + 0.5) / size * 2)`` from the light's z = 0 plane to its z = 1 plane; it stores the light
    NDC z of the nearest hit, or 1 where nothing lies within the light's depth range. Same
    conventions as :func:`torch_hdao.lights.light_space_uvz`.
    """
    lvp = default_light_view_proj() if light_view_proj is None else light_view_proj.to(torch.float64)
    inv = torch.linalg.inv(lvp)
    c = (torch.arange(size, dtype=torch.float64) + 0.5) / size * 2 - 1
    y, x = torch.meshgrid(-c, c, indexing="ij")  # row 0 at the top: NDC y = +1

    def unproject(zn: float) -> torch.Tensor:
        pts = torch.stack([x, y, torch.full_like(x, zn), torch.ones_like(x)], -1) @ inv.T
        return pts[..., :3] / pts[..., 3:]

    p0, p1 = unproject(0.0), unproject(1.0)
    maps = []
    for prims in scene.primitives:
        t, _, _ = cast_rays(p0, p1 - p0, prims)
        hitp = p0 + t.clamp(max=1.0)[..., None] * (p1 - p0)
        clip = torch.cat([hitp, torch.ones_like(hitp[..., :1])], -1) @ lvp.T
        zn = clip[..., 2] / clip[..., 3]
        maps.append(torch.where(t <= 1.0, zn, torch.ones_like(zn))[None])
    return torch.stack(maps).to(dtype=dtype, device=scene.depth.device)
