"""The two texture operations PCF is built from: a bilinear PCF sample and a Gather-compare.

Both take the quad's top-left texel as integer offsets into the flattened shadow map (clamped to
the edge by the caller) and, for the bilinear sample, the fractions; this is a hardware
``SampleCmp`` at ``q = top_left + 0.5 + fraction`` without the rounding of forming ``q``. Each call
serves every receiver of a chunk once: the number of calls per chunk is the number of samples per
receiver, which the tests count by wrapping these functions.

A texel lights a receiver when ``z_compare <= texel`` (``LESS_EQUAL``).
"""

from __future__ import annotations

from typing import Union

import torch

__all__ = ["bilinear_cmp", "gather_cmp"]


def _lit(texels: torch.Tensor, index: torch.Tensor, z_compare: torch.Tensor) -> torch.Tensor:
    return (z_compare <= texels.take(index)).to(z_compare.dtype)


ZCompare = Union[torch.Tensor, tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]


def _quad(z_compare: ZCompare) -> tuple[torch.Tensor, ...]:
    """One compare depth for all four texels, or one per texel (top-left, top-right, bottom-left,
    bottom-right) as the receiver-plane bias needs."""
    return z_compare if isinstance(z_compare, tuple) else (z_compare,) * 4


def bilinear_cmp(texels: torch.Tensor, row0: torch.Tensor, row1: torch.Tensor, col0: torch.Tensor,
                 col1: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor, z_compare: ZCompare) -> torch.Tensor:
    """One bilinear PCF sample per receiver.

    Args:
        texels: the flattened shadow maps, (B * Hs * Ws,).
        row0, row1: flat offsets of the quad's top and bottom texel rows, (R,) int64.
        col0, col1: the quad's left and right texel columns, (R,) int64.
        fx, fy: bilinear fractions in [0, 1], (R,).
        z_compare: the receiver depth the texels are compared with, (R,), or a tuple of four, one
            per texel (top-left, top-right, bottom-left, bottom-right).

    Returns:
        The bilinear blend of the four comparisons, (R,).
    """
    z00, z01, z10, z11 = _quad(z_compare)
    top = (1 - fx) * _lit(texels, row0 + col0, z00) + fx * _lit(texels, row0 + col1, z01)
    bottom = (1 - fx) * _lit(texels, row1 + col0, z10) + fx * _lit(texels, row1 + col1, z11)
    return (1 - fy) * top + fy * bottom


def gather_cmp(texels: torch.Tensor, row0: torch.Tensor, row1: torch.Tensor, col0: torch.Tensor,
               col1: torch.Tensor, z_compare: ZCompare) -> tuple[torch.Tensor, ...]:
    """One Gather-compare per receiver: the quad's four comparisons in Gather's xyzw order.

    Components as (dx, dy) from the top-left texel: x = (0, 1), y = (1, 1), z = (1, 0), w = (0, 0).
    Arguments as for :func:`bilinear_cmp`.
    """
    z00, z01, z10, z11 = _quad(z_compare)
    return (_lit(texels, row1 + col0, z10), _lit(texels, row1 + col1, z11),
            _lit(texels, row0 + col1, z01), _lit(texels, row0 + col0, z00))
