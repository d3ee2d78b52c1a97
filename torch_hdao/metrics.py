"""Error metrics of the benchmark: RMSE, mean absolute error and SSIM (kornia's)."""

from __future__ import annotations

import torch
from kornia.metrics import ssim as kornia_ssim

__all__ = ["rmse", "mae", "ssim", "max_abs"]


def _pair(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None):
    a, b = a.double(), b.double().to(a.device)
    if mask is not None:
        m = mask.to(a.device).expand_as(a)
        return a[m], b[m]
    return a.reshape(-1), b.reshape(-1)


def rmse(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Root mean square difference (over ``mask`` where given)."""
    x, y = _pair(a, b, mask)
    return float(torch.sqrt(((x - y) ** 2).mean())) if x.numel() else 0.0


def mae(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Mean absolute difference (over ``mask`` where given)."""
    x, y = _pair(a, b, mask)
    return float((x - y).abs().mean()) if x.numel() else 0.0


def max_abs(a: torch.Tensor, b: torch.Tensor) -> float:
    """Largest absolute difference; NaN in one and not the other counts as infinite."""
    x, y = a.double().reshape(-1), b.double().to(a.device).reshape(-1)
    if x.numel() == 0:
        return 0.0
    mismatch = torch.isnan(x) != torch.isnan(y)
    if bool(mismatch.any()):
        return float("inf")
    d = (x - y).abs()
    return float(torch.nan_to_num(d, nan=0.0).max())


def ssim(a: torch.Tensor, b: torch.Tensor, window_size: int = 11) -> float:
    """Mean SSIM of two (B, C, H, W) images in [0, 1] (kornia.metrics.ssim, Gaussian window)."""
    return float(kornia_ssim(a.double(), b.double().to(a.device), window_size, max_val=1.0).mean())
