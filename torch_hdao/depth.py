"""Depth-buffer values to camera-space Z."""

from __future__ import annotations

import torch

from .check import check_choice, check_image, check_near_far

__all__ = ["camera_z", "depth_buffer", "CONVENTIONS", "working_dtype", "plane_values", "plane_constants"]

CONVENTIONS = ("d3d", "reversed", "opengl", "linear")


def working_dtype(dtype: torch.dtype) -> torch.dtype:
    """The precision the operators compute in: float64 for float64 input, else float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def _plane(value: float | torch.Tensor, like: torch.Tensor) -> float | torch.Tensor:
    """A near/far value ready to broadcast against (B, C, H, W): a Python float or float64 (B,1,1,1)."""
    if isinstance(value, torch.Tensor):
        return value.to(torch.float64).reshape(-1, 1, 1, 1)
    return float(value)


def plane_values(near: float | torch.Tensor, far: float | torch.Tensor,
                 convention: str) -> tuple[float | torch.Tensor, float | torch.Tensor, float | torch.Tensor]:
    """``(n f, span, n)`` of :func:`camera_z`'s ``z = n f / (n + t span)``, in float64.

    ``span`` is ``f - n``, halved for OpenGL (its ``t = (1 - d) / 2`` folded in). Python floats
    give Python floats, float64 tensors give float64 tensors: every path that evaluates the
    formula (the torch engines, the Triton kernel) rounds these same values.
    """
    span_scale = 0.5 if convention == "opengl" else 1.0
    return near * far, (far - near) * span_scale, near


def plane_constants(near: float | torch.Tensor, far: float | torch.Tensor, convention: str, batch: int,
                    device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """:func:`plane_values` per batch element as a (B, 3) tensor of ``dtype``, for a fused kernel."""
    n = torch.as_tensor(near, dtype=torch.float64, device=device).reshape(-1).expand(batch)
    f = torch.as_tensor(far, dtype=torch.float64, device=device).reshape(-1).expand(batch)
    return torch.stack(plane_values(n, f, convention), 1).to(dtype)


def camera_z(
    depth: torch.Tensor,
    near: float | torch.Tensor,
    far: float | torch.Tensor,
    convention: str = "d3d",
    *,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    r"""Convert depth-buffer values to camera-space Z (distance along the view axis).

    Every convention is evaluated in the form ``z = n f / (n + t (f - n))`` where ``t`` is the
    depth's distance from the far plane in [0, 1] (``1 - d`` for Direct3D, ``d`` for reversed-Z,
    ``(1 - d) / 2`` for OpenGL). This is the spec's ``Q n / (Q - d)`` rearranged so that nothing
    cancels: ``1 - d`` is exact for ``d`` in [0.5, 1] (Sterbenz), the denominator is a sum of
    non-negative terms, and ``n f`` and ``f - n`` are formed once in float64. Measured by
    ``python -m torch_hdao.stress`` (STABILITY.md): in float32 the largest relative error over the
    whole range is 1.3e-7 to 1.9e-7 (1-2 ulps) for every convention at every far/near from 1e1 to
    1e7, where the spec's ``Q n / (Q - d)`` in float32 reaches 6.6e-5 (d3d) and 3.5e-4 (reversed,
    OpenGL) at 1e4 and 0.16-0.27 at 1e7.

    Args:
        depth: depth buffer, floating point, shape (B, C, H, W) (C is usually 1).
        near: near-plane distance, > 0: a float or a tensor of shape (B,).
        far: far-plane distance, > near: a float or a tensor of shape (B,).
        convention: ``"d3d"`` (0 at near, 1 at far), ``"reversed"`` (1 at near, 0 at far),
            ``"opengl"`` (NDC z in [-1, 1], -1 at near) or ``"linear"`` (already camera Z; returned
            unchanged apart from the dtype).
        dtype: output dtype; ``None`` keeps the input's. The arithmetic is done in float32, or in
            float64 when the input or ``dtype`` is float64, whatever the input's precision.

    Returns:
        Camera-space Z, same shape as ``depth``. Values outside the convention's range are
        extrapolated by the same formula (they can be negative or infinite); NaN stays NaN.

    Shape:
        - depth: :math:`(B, C, H, W)`
        - output: :math:`(B, C, H, W)`

    Example:
        >>> d = torch.tensor([0.0, 1.0]).view(1, 1, 1, 2)
        >>> camera_z(d, 0.1, 1000.0).flatten().tolist()
        [0.1, 1000.0]
    """
    check_image(depth, "depth")
    check_choice(convention, "convention", CONVENTIONS)
    check_near_far(near, far, depth.shape[0], depth)
    out_dtype = depth.dtype if dtype is None else dtype
    if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise TypeError(f"dtype must be a floating-point torch.dtype or None, got {dtype!r}")
    work = torch.float64 if torch.float64 in (depth.dtype, out_dtype) else torch.float32
    d = depth.to(work)
    if convention == "linear":
        z = d.to(out_dtype)
        return z.clone() if z is depth else z  # never hand back the caller's tensor itself
    # opengl: t = (1 - d) / 2, the half folded into the span constant
    t = d if convention == "reversed" else 1.0 - d
    near_far, span, n = plane_values(_plane(near, depth), _plane(far, depth), convention)  # float64, formed once
    # As tensors of the working dtype: a traced graph would otherwise store Python floats through
    # float32 (torch.onnx does), and eager arithmetic rounds them to the working dtype anyway.
    near_far, span, n = (torch.as_tensor(v, dtype=torch.float64, device=d.device).to(work)
                         for v in (near_far, span, n))
    z = near_far / (n + t * span)
    return z.to(out_dtype)


def depth_buffer(z: torch.Tensor, near: float, far: float, convention: str = "d3d") -> torch.Tensor:
    """Depth-buffer values of camera Z ``z`` in ``convention``: the inverse of :func:`camera_z`,
    for making scenes (the stress tool's and the benchmark's), in ``z``'s precision (float64 for
    a reference). Reversed-Z is formed without the cancellation of ``1 - d``; ``"linear"``
    returns ``z``."""
    d3d = far / (far - near) * (1 - near / z)
    if convention == "d3d":
        return d3d
    if convention == "reversed":
        return near * (far - z) / (z * (far - near))  # 1 - d3d without cancellation
    if convention == "opengl":
        return 2 * d3d - 1
    return z
