"""Kornia augmentations that add ambient occlusion or cast shadows to RGB-D training data.

Depth reaches the augmentation in one of two ways:

- **Standalone**: ``aug(image, depth=depth)`` with ``image`` (B, 3, H, W) and ``depth``
  (B, 1, H, W). ``depth`` is a kornia *flag* of the call, so replaying with ``params=aug._params``
  works as for any kornia augmentation.
- **Inside** ``kornia.augmentation.AugmentationSequential``: pass an RGB-D tensor (B, 4, H, W)
  (``torch.cat([image, depth], 1)``). Kornia's geometric augmentations warp all four channels with
  the same transform, so depth stays aligned with the image; these augmentations read channel 3 as
  depth, darken channels 0-2 and pass the depth channel through. Kornia's colour augmentations
  expect 3 channels: run them after dropping the depth channel (``out[:, :3]``), or before
  concatenating it. Geometric warps interpolate depth bilinearly, which blends depths across
  silhouettes; for exact edges warp the depth separately with ``data_keys=["input", "mask"]`` and
  call the augmentation standalone.

Both work on CPU and CUDA tensors, keep dtype and device, never modify their input, let gradients
flow to the image, use only torch's RNG (seed it, or the DataLoader's worker seeding, for
reproducibility) and pickle for DataLoader workers.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from kornia.augmentation import IntensityAugmentationBase2D
from kornia.geometry.depth import depth_to_3d_v2, depth_to_normals

from .depth import camera_z
from .hdao import hdao
from .pcf import pcf

__all__ = ["RandomAmbientOcclusion", "RandomCastShadow", "cast_shadow_visibility"]


def _range(value: tuple[float, float], name: str, lo: float = -math.inf, hi: float = math.inf) -> tuple[float, float]:
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise TypeError(f"{name} must be a (low, high) pair, got {value!r}")
    a, b = float(value[0]), float(value[1])
    if not (lo <= a <= b <= hi):
        raise ValueError(f"{name} must satisfy {lo} <= low <= high <= {hi}, got {value!r}")
    return a, b


def _uniform(batch: int, bounds: tuple[float, float], same_on_batch: bool, device=None) -> torch.Tensor:
    n = 1 if same_on_batch else batch
    v = bounds[0] + (bounds[1] - bounds[0]) * torch.rand(n, dtype=torch.float64)
    return v.expand(batch).clone().to(device=device) if same_on_batch else v.to(device=device)


def _randint(batch: int, bounds: tuple[int, int], same_on_batch: bool) -> torch.Tensor:
    n = 1 if same_on_batch else batch
    v = torch.randint(int(bounds[0]), int(bounds[1]) + 1, (n,))
    return v.expand(batch).clone() if same_on_batch else v


class _DepthAugmentation(IntensityAugmentationBase2D):
    """Common plumbing: depth from the ``depth`` flag or from channel 3 of an RGB-D input."""

    def __init__(self, p: float, same_on_batch: bool, keepdim: bool, depth_mode: str,
                 near: float | None, far: float | None) -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        if depth_mode not in ("metric", "ndc"):
            raise ValueError(f"depth_mode must be 'metric' (camera Z) or 'ndc' (Direct3D NDC depth with near/far), got {depth_mode!r}")
        if depth_mode == "ndc" and (near is None or far is None or not 0 < near < far):
            raise ValueError(f"depth_mode='ndc' needs 0 < near < far, got near={near}, far={far}")
        self.depth_mode, self.near, self.far = depth_mode, near, far
        self.flags = {"depth": None}

    def _split(self, input: torch.Tensor, flags: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """(rgb, camera Z) of the call, both in the input's dtype."""
        depth = flags.get("depth")
        if input.shape[1] == 4 and depth is None:
            rgb, depth = input[:, :3], input[:, 3:]
        elif input.shape[1] == 3 and depth is not None:
            rgb = input
        else:
            raise ValueError(
                f"{type(self).__name__} needs depth: call aug(image, depth=depth) with image (B, 3, H, W), or pass "
                f"an RGB-D tensor (B, 4, H, W); got input of shape {tuple(input.shape)} and depth="
                f"{None if depth is None else tuple(depth.shape)}"
            )
        if not isinstance(depth, torch.Tensor) or depth.ndim != 4 or depth.shape[1] != 1 or depth.shape[0] != rgb.shape[0] \
                or depth.shape[-2:] != rgb.shape[-2:]:
            raise ValueError(f"depth must have shape ({rgb.shape[0]}, 1, {rgb.shape[2]}, {rgb.shape[3]}), "
                             f"got {tuple(depth.shape) if isinstance(depth, torch.Tensor) else type(depth).__name__}")
        depth = depth.to(device=rgb.device).detach()
        if self.depth_mode == "ndc":
            z = camera_z(depth.float(), self.near, self.far)
        else:
            z = depth.float()
        return rgb, z

    def _join(self, input: torch.Tensor, rgb_out: torch.Tensor) -> torch.Tensor:
        if input.shape[1] == 4:
            return torch.cat([rgb_out, input[:, 3:]], 1)
        return rgb_out


class RandomAmbientOcclusion(_DepthAugmentation):
    r"""Darken images by HDAO ambient occlusion computed from their depth.

    Per sample, ``intensity``, ``reject_radius`` and ``rings`` are drawn uniformly from their ranges
    (``rings`` an integer, both ends included); the image is multiplied by
    ``1 - strength * (1 - AO)``.

    Args:
        intensity: range of HDAO's occlusion multiplier.
        reject_radius: range of HDAO's reject radius, in depth units (metres for metric depth).
        rings: range of ring counts, within 1..4.
        accept_radius: HDAO's accept radius (fixed).
        strength: how much full occlusion darkens (1 = to black).
        depth_mode: ``"metric"`` (camera Z) or ``"ndc"`` (Direct3D NDC depth with ``near``/``far``).
        near, far: clip planes for ``depth_mode="ndc"``.
        p, same_on_batch, keepdim: as for every kornia augmentation.

    Shape:
        - image: :math:`(B, 3, H, W)` with ``depth=`` :math:`(B, 1, H, W)`, or RGB-D :math:`(B, 4, H, W)`
        - output: the input's shape

    Example:
        >>> from torch_hdao import scenes
        >>> s = scenes.render(48, 64)
        >>> aug = RandomAmbientOcclusion(p=1.0)
        >>> aug(s.albedo, depth=s.camera_z).shape
        torch.Size([1, 3, 48, 64])
    """

    def __init__(self, intensity: tuple[float, float] = (1.5, 3.0), reject_radius: tuple[float, float] = (0.2, 0.6),
                 rings: tuple[int, int] = (2, 4), accept_radius: float = 0.00312, strength: float = 1.0,
                 depth_mode: str = "metric", near: float | None = None, far: float | None = None,
                 p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p, same_on_batch, keepdim, depth_mode, near, far)
        self.intensity = _range(intensity, "intensity", 0.0)
        self.reject_radius = _range(reject_radius, "reject_radius", 0.0)
        self.rings = tuple(int(r) for r in _range(rings, "rings", 1, 4))
        if not 0 <= accept_radius < self.reject_radius[0]:
            raise ValueError(f"accept_radius must be in [0, min reject_radius), got {accept_radius}")
        self.accept_radius = float(accept_radius)
        self.strength = float(strength)

    def generate_parameters(self, batch_shape: tuple[int, ...]) -> dict[str, torch.Tensor]:
        b = batch_shape[0]
        return {"intensity": _uniform(b, self.intensity, self.same_on_batch),
                "reject_radius": _uniform(b, self.reject_radius, self.same_on_batch),
                "rings": _randint(b, self.rings, self.same_on_batch)}

    def apply_transform(self, input: torch.Tensor, params: dict[str, torch.Tensor], flags: dict[str, Any],
                        transform: torch.Tensor | None = None) -> torch.Tensor:
        rgb, z = self._split(input, flags)
        ao = torch.empty_like(z)
        for i in range(z.shape[0]):  # parameters differ per sample
            ao[i : i + 1] = hdao(z[i : i + 1], convention="linear", rings=int(params["rings"][i]),
                                 intensity=float(params["intensity"][i]), reject_radius=float(params["reject_radius"][i]),
                                 accept_radius=self.accept_radius)
        factor = (1.0 - self.strength * (1.0 - ao)).to(rgb.dtype)
        return self._join(input, rgb * factor)


def cast_shadow_visibility(camera_z_: torch.Tensor, intrinsics: torch.Tensor, light_direction: torch.Tensor, *,
                           size: int = 8, map_size: int | None = None, bias_texels: float = 1.5,
                           fill_iterations: int = 3, max_depth: float | None = None) -> torch.Tensor:
    r"""Soft-shadow visibility of a depth map's own point cloud under a directional light.

    The camera-frame point cloud (kornia's pinhole unprojection) is splatted into an orthographic
    shadow map seen from the light (each point into one texel, the nearest to the light wins),
    holes are filled from their nearest neighbours (``fill_iterations`` 3x3 min passes), and every
    pixel is filtered with the library's Gaussian PCF of footprint ``size``, with receiver-plane
    bias plus ``bias_texels`` texels of constant bias. Surfaces turned away from the light are in
    their own (attached) shadow, which a single view's point cloud cannot cast (their occluders,
    the back faces, were never seen): visibility is multiplied by ``clamp(n.l / 0.1, 0, 1)`` with
    normals estimated from the depth (``kornia.geometry.depth.depth_to_normals``).

    Args:
        camera_z_: (B, 1, H, W) camera Z (<= 0, non-finite or beyond ``max_depth``: no point, lit).
        intrinsics: (B, 3, 3) pinhole K (kornia's convention).
        light_direction: (B, 3) unit vectors from the scene towards the light, OpenCV camera axes.
        size: PCF footprint N.
        map_size: shadow-map side; None means ``max(H, W)`` (about one point per texel).
        bias_texels: constant depth bias in texel widths.
        fill_iterations: hole-filling passes.
        max_depth: depths beyond it (sky, the far plane, distant background) neither cast nor
            receive shadow; None means 4 times the median valid depth of each sample, which keeps
            the map's texels small where the shadows are.

    Returns:
        Visibility (B, 1, H, W) in [0, 1], 1 = lit.
    """
    b, _, h, w = camera_z_.shape
    z = camera_z_[:, 0].float()
    valid = torch.isfinite(z) & (z > 0)
    for i in range(b):
        zi = z[i][valid[i]]
        limit = max_depth if max_depth is not None else (4 * float(zi.median()) if zi.numel() else 0.0)
        valid[i] &= z[i] <= limit
    pts = depth_to_3d_v2(torch.where(valid, z, torch.ones_like(z)), intrinsics.float().to(z.device).expand(b, 3, 3))
    s = map_size or max(h, w)
    vis = torch.ones(b, 1, h, w, dtype=torch.float32, device=z.device)
    normals = depth_to_normals(torch.where(valid, z, torch.ones_like(z))[:, None], intrinsics.float().to(z.device).expand(b, 3, 3))
    # Orient towards the camera (the point's position is the view ray from the camera).
    normals = torch.where(((normals * pts.permute(0, 3, 1, 2)).sum(1, keepdim=True) > 0), -normals, normals)
    for i in range(b):
        ld = F.normalize(light_direction[i].float().to(z.device), dim=0)
        fwd = -ld  # the light looks along -L
        helper = torch.tensor([0.0, -1.0, 0.0], device=z.device) if fwd[1].abs() < 0.9 else torch.tensor([1.0, 0.0, 0.0], device=z.device)
        right = F.normalize(torch.linalg.cross(fwd, helper), dim=0)
        up = torch.linalg.cross(right, fwd)
        p = pts[i][valid[i]]
        if p.shape[0] == 0:
            continue
        a, c, d = p @ right, p @ up, p @ fwd
        a0, c0 = a.min(), c.min()
        extent = torch.maximum(a.max() - a0, c.max() - c0).clamp(min=1e-6) * (1 + 2.0 / s)
        texel = extent / s
        ix = ((a - a0) / texel).floor().long().clamp(0, s - 1)
        iy = ((c - c0) / texel).floor().long().clamp(0, s - 1)
        smap = torch.full((s * s,), math.inf, device=z.device).scatter_reduce(0, iy * s + ix, d, "amin")
        smap = smap.view(1, 1, s, s)
        for _ in range(fill_iterations):  # holes take their nearest neighbour's depth
            smap = torch.where(torch.isinf(smap), -F.max_pool2d(-smap, 3, 1, 1), smap)
        uvz = torch.full((1, 3, h, w), math.nan, device=z.device)  # NaN receivers: no point, lit
        uvz[0, 0][valid[i]] = ((a - a0) / extent).float()
        uvz[0, 1][valid[i]] = ((c - c0) / extent).float()
        uvz[0, 2][valid[i]] = d.float()
        v = pcf(smap, uvz, size=size, kernel="gaussian", depth_bias=float(bias_texels * texel),
                receiver_plane_bias=True)
        facing = ((normals[i] * ld.view(3, 1, 1)).sum(0, keepdim=True) / 0.1).clamp(0.0, 1.0)
        vis[i] = v[0] * torch.where(valid[i][None], facing, torch.ones_like(facing))
    return vis


class RandomCastShadow(_DepthAugmentation):
    r"""Cast soft shadows of the scene's own geometry under a random sun.

    Per sample, a light direction is drawn from ``elevation`` (degrees above the plane
    perpendicular to the camera's up axis -y) and ``azimuth`` (degrees about the up axis, 0 = the
    camera's forward +z, 90 = its right +x), unless ``light_direction`` fixes it; a PCF footprint
    from ``size`` (integers, both ends included) and a ``strength``. The visibility comes from
    :func:`cast_shadow_visibility`; the image is multiplied by
    ``ambient + (1 - ambient) * (1 - strength * (1 - visibility))``.

    Args:
        elevation, azimuth: ranges in degrees.
        light_direction: a fixed (3,) or (B, 3) direction towards the light (camera axes), or None.
        size: range of PCF footprints N (>= 2).
        strength: range of how much a fully shadowed pixel darkens (1 = to black, before the floor).
        ambient: the floor: the share of light a fully shadowed pixel keeps.
        depth_mode, near, far: as for :class:`RandomAmbientOcclusion`.
        camera_matrix: intrinsics fixed for every call (what an ``AugmentationSequential`` needs,
            since it forwards no per-call arguments); a per-call ``camera_matrix=`` wins. Inside a
            sequence, place it before geometric augmentations: a warp changes the effective
            intrinsics, and the shadow is cast from the warped depth with the given K.
        p, same_on_batch, keepdim: as for every kornia augmentation.

    Call with ``aug(image, depth=depth, camera_matrix=K)`` (K (B, 3, 3) pinhole intrinsics in
    pixels), or an RGB-D input with ``camera_matrix=K``.

    Example:
        >>> from torch_hdao import scenes
        >>> s = scenes.render(48, 64)
        >>> aug = RandomCastShadow(p=1.0)
        >>> aug(s.albedo, depth=s.camera_z, camera_matrix=s.intrinsics).shape
        torch.Size([1, 3, 48, 64])
    """

    def __init__(self, elevation: tuple[float, float] = (20.0, 60.0), azimuth: tuple[float, float] = (-180.0, 180.0),
                 light_direction: torch.Tensor | None = None, size: tuple[int, int] = (4, 8),
                 strength: tuple[float, float] = (0.4, 0.8), ambient: float = 0.0, depth_mode: str = "metric",
                 near: float | None = None, far: float | None = None, camera_matrix: torch.Tensor | None = None,
                 p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p, same_on_batch, keepdim, depth_mode, near, far)
        self.elevation = _range(elevation, "elevation", -90.0, 90.0)
        self.azimuth = _range(azimuth, "azimuth", -360.0, 360.0)
        self.size = tuple(int(v) for v in _range(size, "size", 2))
        self.strength = _range(strength, "strength", 0.0, 1.0)
        if not 0.0 <= ambient <= 1.0:
            raise ValueError(f"ambient must be in [0, 1], got {ambient}")
        self.ambient = float(ambient)
        if light_direction is not None:
            ld = torch.as_tensor(light_direction, dtype=torch.float32)
            if ld.shape[-1] != 3 or ld.ndim not in (1, 2):
                raise ValueError(f"light_direction must have shape (3,) or (B, 3), got {tuple(ld.shape)}")
            light_direction = F.normalize(ld, dim=-1)
        self.light_direction = light_direction
        if camera_matrix is not None and (not isinstance(camera_matrix, torch.Tensor) or camera_matrix.shape[-2:] != (3, 3)):
            raise ValueError("camera_matrix must be a (3, 3) or (B, 3, 3) tensor")
        self.flags = {"depth": None, "camera_matrix": camera_matrix}

    def generate_parameters(self, batch_shape: tuple[int, ...]) -> dict[str, torch.Tensor]:
        b = batch_shape[0]
        el = _uniform(b, self.elevation, self.same_on_batch)
        az = _uniform(b, self.azimuth, self.same_on_batch)
        if self.light_direction is not None:
            ld = self.light_direction.expand(b, 3).double()
        else:
            e, a = torch.deg2rad(el), torch.deg2rad(az)
            ld = torch.stack([torch.cos(e) * torch.sin(a), -torch.sin(e), torch.cos(e) * torch.cos(a)], 1)
        return {"elevation": el, "azimuth": az, "light_direction": ld,
                "size": _randint(b, self.size, self.same_on_batch),
                "strength": _uniform(b, self.strength, self.same_on_batch)}

    def apply_transform(self, input: torch.Tensor, params: dict[str, torch.Tensor], flags: dict[str, Any],
                        transform: torch.Tensor | None = None) -> torch.Tensor:
        rgb, z = self._split(input, flags)
        k = flags.get("camera_matrix")
        if not isinstance(k, torch.Tensor) or k.shape[-2:] != (3, 3):
            raise ValueError("RandomCastShadow needs camera_matrix=K, a (B, 3, 3) pinhole intrinsics tensor in pixels "
                             "(per call, or at construction)")
        k = k.to(rgb.device).expand(rgb.shape[0], 3, 3)
        vis = torch.empty_like(z)
        for i in range(z.shape[0]):  # footprints differ per sample
            vis[i : i + 1] = cast_shadow_visibility(z[i : i + 1], k[i : i + 1], params["light_direction"][i : i + 1],
                                                    size=int(params["size"][i]))
        dark = params["strength"].to(z.device, torch.float32).view(-1, 1, 1, 1) * (1.0 - vis)
        factor = (self.ambient + (1.0 - self.ambient) * (1.0 - dark)).to(rgb.dtype)
        return self._join(input, rgb * factor)
