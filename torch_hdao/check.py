"""Input checks shared by every operator, in the manner of ``kornia.core.check``.

Each check raises ``TypeError`` (wrong kind of object or dtype) or ``ValueError`` (wrong shape or
value) with a message that names the argument, what it got and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch

__all__ = [
    "check_image",
    "check_same_batch_device_dtype",
    "check_choice",
    "check_positive",
    "check_number",
    "check_int_range",
    "check_near_far",
    "check_pair",
    "check_bool",
]


def check_image(x: Any, name: str, channels: int | None = None) -> None:
    """A floating-point NCHW tensor with ``channels`` channels (any batch, any size)."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must have a floating-point dtype, got {x.dtype}")
    if x.ndim != 4:
        want = f"(B, {channels}, H, W)" if channels is not None else "(B, C, H, W)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)} ({x.ndim} dims)")
    if channels is not None and x.shape[1] != channels:
        raise ValueError(
            f"{name} must have {channels} channel(s), shape (B, {channels}, H, W); "
            f"got shape {tuple(x.shape)}"
        )


def check_same_batch_device_dtype(
    ref: torch.Tensor, ref_name: str, other: torch.Tensor, other_name: str, *, same_size: bool
) -> None:
    """``other`` matches ``ref`` in batch, device and dtype (and H, W when ``same_size``)."""
    if other.shape[0] != ref.shape[0]:
        raise ValueError(
            f"{other_name} has batch size {other.shape[0]} but {ref_name} has {ref.shape[0]}"
        )
    if same_size and other.shape[-2:] != ref.shape[-2:]:
        raise ValueError(
            f"{other_name} must have the same height and width as {ref_name}: "
            f"got {tuple(other.shape[-2:])} and {tuple(ref.shape[-2:])}"
        )
    if other.device != ref.device:
        raise ValueError(f"{other_name} is on {other.device} but {ref_name} is on {ref.device}")
    if other.dtype != ref.dtype:
        raise TypeError(f"{other_name} has dtype {other.dtype} but {ref_name} has {ref.dtype}")


def check_choice(value: Any, name: str, choices: Sequence[str]) -> None:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def check_bool(value: Any, name: str, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if not isinstance(value, bool):
        want = "a bool or None" if allow_none else "a bool"
        raise TypeError(f"{name} must be {want}, got {type(value).__name__}")


def check_number(value: Any, name: str) -> float:
    """A finite real Python number (bools refused); returns it as float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return float(value)


def check_positive(value: Any, name: str, allow_zero: bool = False) -> float:
    v = check_number(value, name)
    if v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value}")
    return v


def check_int_range(value: Any, name: str, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < lo or (hi is not None and value > hi):
        want = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must be {want}, got {value}")
    return value


def check_pair(value: Any, name: str) -> tuple[float, float]:
    """A pair of positive finite numbers, e.g. a kernel scale (sx, sy)."""
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise TypeError(f"{name} must be a pair (x, y) of numbers, got {value!r}")
    return (check_positive(value[0], f"{name}[0]"), check_positive(value[1], f"{name}[1]"))


def _check_plane(value: Any, name: str, batch: int, like: torch.Tensor) -> torch.Tensor | float:
    if isinstance(value, torch.Tensor):
        if value.dtype == torch.bool or value.is_complex():
            raise TypeError(f"{name} must be a real-valued tensor, got dtype {value.dtype}")
        if value.ndim > 1 or (value.ndim == 1 and value.shape[0] not in (1, batch)):
            raise ValueError(f"{name} must be a float or a tensor of shape ({batch},), got shape {tuple(value.shape)}")
        if value.device != like.device:
            raise ValueError(f"{name} is on {value.device} but depth is on {like.device}")
        if torch.compiler.is_compiling():
            return value  # value checks would be data-dependent branches in a compiled graph
        if not bool(torch.isfinite(value).all()) or bool((value <= 0).any()):
            raise ValueError(f"{name} must be finite and > 0, got {value.tolist()}")
        return value
    v = check_number(value, name)
    if v <= 0:
        raise ValueError(f"{name} must be > 0, got {value}")
    return v


def check_near_far(near: Any, far: Any, batch: int, like: torch.Tensor) -> None:
    """near > 0 and far > near, as floats or per-batch tensors of shape (B,)."""
    n = _check_plane(near, "near", batch, like)
    f = _check_plane(far, "far", batch, like)
    if isinstance(n, torch.Tensor) or isinstance(f, torch.Tensor):
        if torch.compiler.is_compiling():
            return
        tn = torch.as_tensor(n, dtype=torch.float64, device=like.device)
        tf = torch.as_tensor(f, dtype=torch.float64, device=like.device)
        if bool((tf <= tn).any()):
            raise ValueError(f"far must be > near for every batch element, got near={near}, far={far}")
    elif f <= n:
        raise ValueError(f"far must be > near, got near={near}, far={far}")
