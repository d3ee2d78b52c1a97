"""Conventional SSAO, the seed talk's baseline: sphere samples tested against the depth buffer.

For every pixel the camera-space position is reconstructed from depth and intrinsics, offset by a
fixed set of points inside a sphere, each projected back to the screen and compared with the depth
buffer there; the occlusion is the fraction of samples that land behind the stored surface (within
a range check so distant foreground does not occlude). ``HDAO.md``, "Conventional AO".
"""

from __future__ import annotations

import torch
from kornia.geometry.depth import depth_to_3d_v2

from .check import check_image, check_int_range, check_positive
from .depth import working_dtype

__all__ = ["ssao", "sphere_samples"]


def sphere_samples(count: int, seed: int = 0, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``count`` points inside the unit sphere, denser near the centre (a common SSAO kernel)."""
    g = torch.Generator().manual_seed(seed)
    d = torch.nn.functional.normalize(torch.randn(count, 3, generator=g, dtype=torch.float64), dim=1)
    k = torch.arange(count, dtype=torch.float64) / count
    scale = 0.1 + 0.9 * k * k  # more samples close to the point
    r = torch.rand(count, generator=g, dtype=torch.float64) ** (1 / 3)
    return (d * (r * scale)[:, None]).to(dtype)


def ssao(camera_z: torch.Tensor, intrinsics: torch.Tensor, *, samples: int = 16, radius: float = 0.5,
         intensity: float = 1.0, seed: int = 0) -> torch.Tensor:
    r"""Conventional sphere-sampled SSAO from camera Z (OpenCV camera axes).

    Args:
        camera_z: (B, 1, H, W) camera-space Z.
        intrinsics: (B, 3, 3) pinhole K in pixels (kornia's convention).
        samples: sphere samples per pixel (8, 16, 32 in the talk's comparison).
        radius: sphere radius in camera units; also the range check.
        intensity: occlusion multiplier before the clamp.
        seed: seed of the sample kernel (the same kernel for every pixel, as in a shader).

    Returns:
        AO in [0, 1], 1 = unoccluded, (B, 1, H, W).

    Shape:
        - camera_z: :math:`(B, 1, H, W)`
        - output: :math:`(B, 1, H, W)`

    Example:
        >>> from torch_hdao import scenes
        >>> s = scenes.render(24, 32)
        >>> ssao(s.camera_z, s.intrinsics, samples=8).shape
        torch.Size([1, 1, 24, 32])
    """
    check_image(camera_z, "camera_z", channels=1)
    check_int_range(samples, "samples", 1)
    check_positive(radius, "radius")
    b, _, h, w = camera_z.shape
    work = working_dtype(camera_z.dtype)
    z = camera_z[:, 0].to(work)
    k = intrinsics.to(camera_z.device, work).expand(b, 3, 3)
    points = depth_to_3d_v2(z, k)  # (B, H, W, 3)
    kernel = sphere_samples(samples, seed, work).to(camera_z.device) * radius
    fx, fy, cx, cy = (k[:, 0, 0], k[:, 1, 1], k[:, 0, 2], k[:, 1, 2])
    flat = z.reshape(b, -1)
    occluded = torch.zeros_like(z)
    for s in kernel:
        p = points + s
        u = (p[..., 0] / p[..., 2] * fx.view(b, 1, 1) + cx.view(b, 1, 1)).round().long().clamp(0, w - 1)
        v = (p[..., 1] / p[..., 2] * fy.view(b, 1, 1) + cy.view(b, 1, 1)).round().long().clamp(0, h - 1)
        stored = flat.gather(1, (v * w + u).reshape(b, -1)).view(b, h, w)
        behind = stored < p[..., 2] - 1e-3 * radius
        in_range = (z - stored).abs() < radius
        occluded = occluded + (behind & in_range).to(work)
    ao = 1.0 - (occluded / samples * intensity).clamp(0.0, 1.0)
    return ao[:, None].to(camera_z.dtype)
