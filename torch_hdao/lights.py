"""Lights for shadow mapping: view-projection matrices and the light-space uvz of camera pixels.

Conventions: world points are columns ``X``; a light's ``view_proj`` (4 x 4) maps ``[X, 1]`` to
clip space, NDC is ``clip.xyz / clip.w`` with x right and y up in [-1, 1] and z in [0, 1]
(Direct3D). A shadow map's texture coordinates are ``u = (x + 1) / 2``, ``v = (1 - y) / 2`` (row 0
at the top), and its texels store NDC z, the same quantity ``light_space_uvz`` returns as z.
"""

from __future__ import annotations

import math

import torch
from kornia.geometry.depth import depth_to_3d_v2
from kornia.geometry.linalg import transform_points

from .check import check_image, check_positive
from .depth import camera_z as to_camera_z

__all__ = ["directional_light", "spot_light", "light_space_uvz", "look_at"]


def _vec(x, dtype=torch.float64) -> torch.Tensor:
    return torch.as_tensor(x, dtype=dtype)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> torch.Tensor:
    """World-to-light view matrix (4, 4), float64: x right, y up, z forward (towards ``target``)."""
    eye, target, up = _vec(eye), _vec(target), _vec(up)
    forward = target - eye
    forward = forward / forward.norm()
    if torch.cross(forward, up, dim=0).norm() < 1e-9:  # looking along the up hint: pick another
        up = _vec((0.0, 1.0, 0.0)) if abs(float(forward[1])) < 0.9 else _vec((1.0, 0.0, 0.0))
    right = torch.cross(forward, up, dim=0)
    right = right / right.norm()
    true_up = torch.cross(right, forward, dim=0)
    view = torch.eye(4, dtype=torch.float64)
    view[0, :3], view[1, :3], view[2, :3] = right, true_up, forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def directional_light(direction, centre, radius: float) -> torch.Tensor:
    """Orthographic view-projection (4, 4) of a directional light covering a sphere.

    Args:
        direction: unit vector from the scene towards the light, world space.
        centre: centre of the region to cover (world).
        radius: radius of that region; the map spans ``2 radius`` and depth ``[-radius, radius]``
            about ``centre`` along the light.
    """
    check_positive(radius, "radius")
    d = _vec(direction)
    d = d / d.norm()
    c = _vec(centre)
    view = look_at(c + d * (2 * radius), c)
    proj = torch.zeros(4, 4, dtype=torch.float64)
    proj[0, 0] = proj[1, 1] = 1.0 / radius
    znear, zfar = radius, 3 * radius  # distances from the eye, which sits 2 radius from centre
    proj[2, 2] = 1.0 / (zfar - znear)
    proj[2, 3] = -znear / (zfar - znear)
    proj[3, 3] = 1.0
    return proj @ view


def spot_light(position, target, fov_deg: float, near: float, far: float) -> torch.Tensor:
    """Perspective view-projection (4, 4) of a spot light with a square ``fov_deg`` cone."""
    check_positive(fov_deg, "fov_deg")
    if not 0 < near < far:
        raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
    view = look_at(position, target)
    t = math.tan(math.radians(fov_deg) / 2)
    q = far / (far - near)
    proj = torch.zeros(4, 4, dtype=torch.float64)
    proj[0, 0] = proj[1, 1] = 1.0 / t
    proj[2, 2] = q
    proj[2, 3] = -q * near
    proj[3, 2] = 1.0
    return proj @ view


def light_space_uvz(
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_world: torch.Tensor,
    light_view_proj: torch.Tensor,
    *,
    near: float | None = None,
    far: float | None = None,
    convention: str = "linear",
) -> torch.Tensor:
    r"""The shadow-map coordinates (u, v, z) of every camera pixel, ready for :func:`torch_hdao.pcf`.

    Each pixel is unprojected with kornia's pinhole geometry (pixel centres at integer coordinates,
    OpenCV camera axes), moved to world space by ``cam_to_world`` and projected by the light.

    Args:
        depth: (B, 1, H, W) camera Z (``convention="linear"``) or a depth buffer in another
            convention of :func:`torch_hdao.camera_z` with ``near`` and ``far``.
        intrinsics: (B, 3, 3) pinhole K in pixels.
        cam_to_world: (B, 4, 4) camera-to-world rigid transform.
        light_view_proj: (4, 4) or (B, 4, 4) world-to-clip matrix of the light
            (:func:`directional_light`, :func:`spot_light`).
        near, far, convention: how to read ``depth`` (only for non-linear conventions).

    Returns:
        (B, 3, H, W): u, v in texture space and z = the light's NDC depth; dtype and device of
        ``depth``. Points behind a spot light get NaN (which :func:`torch_hdao.pcf` answers as lit).

    Shape:
        - depth: :math:`(B, 1, H, W)`
        - output: :math:`(B, 3, H, W)`

    Example:
        >>> from torch_hdao import scenes
        >>> s = scenes.render(24, 32)
        >>> L = directional_light((0.3, -0.4, 0.85), (0.0, 6.0, 0.0), 10.0)
        >>> light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, L).shape
        torch.Size([1, 3, 24, 32])
    """
    check_image(depth, "depth", channels=1)
    b, _, h, w = depth.shape
    for name, t, shape in (("intrinsics", intrinsics, (3, 3)), ("cam_to_world", cam_to_world, (4, 4))):
        if not isinstance(t, torch.Tensor) or t.shape[-2:] != shape or t.ndim != 3 or t.shape[0] not in (1, b):
            raise ValueError(f"{name} must be a tensor of shape ({b}, {shape[0]}, {shape[1]}), got "
                             f"{tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__}")
    if not isinstance(light_view_proj, torch.Tensor) or light_view_proj.shape[-2:] != (4, 4) or light_view_proj.ndim not in (2, 3):
        raise ValueError("light_view_proj must be a tensor of shape (4, 4) or (B, 4, 4)")
    if convention == "linear":
        z = depth
    else:
        if near is None or far is None:
            raise ValueError(f"near and far are needed to read depth in the {convention!r} convention")
        z = to_camera_z(depth, near, far, convention)
    work = torch.float64 if depth.dtype == torch.float64 else torch.float32
    k = intrinsics.to(depth.device, work).expand(b, 3, 3)
    points = depth_to_3d_v2(z[:, 0].to(work), k)  # (B, H, W, 3), camera frame
    world = transform_points(cam_to_world.to(depth.device, work).expand(b, 4, 4), points.reshape(b, -1, 3))
    lvp = light_view_proj.to(depth.device, work).expand(b, 4, 4)
    clip = torch.cat([world, torch.ones_like(world[..., :1])], -1) @ lvp.transpose(1, 2)
    wc = clip[..., 3]
    ndc = clip[..., :3] / wc[..., None]
    ndc = torch.where((wc > 0)[..., None], ndc, torch.full_like(ndc, math.nan))
    uvz = torch.stack([(ndc[..., 0] + 1) * 0.5, (1 - ndc[..., 1]) * 0.5, ndc[..., 2]], 1)
    return uvz.view(b, 3, h, w).to(depth.dtype)
