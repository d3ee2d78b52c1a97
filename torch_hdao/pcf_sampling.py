"""The texture operations PCF is built from: a bilinear PCF sample, a Gather-compare, and the
fused method's compare of a whole footprint.

The first two take the quad's top-left texel as integer offsets into the flattened shadow map
(clamped to the edge by the caller) and, for the bilinear sample, the fractions; this is a
hardware ``SampleCmp`` at ``q = top_left + 0.5 + fraction`` without the rounding of forming ``q``.
Each call serves every receiver of a chunk once: the number of calls per chunk is the number of
samples per receiver, which the tests count by wrapping these functions. The footprint compare
reads each receiver's N x N texels from a window of the edge-padded map, once per chunk.

A texel lights a receiver when ``z_compare <= texel`` (``LESS_EQUAL``).
"""

from __future__ import annotations

from typing import Union

import torch

__all__ = ["bilinear_cmp", "gather_cmp", "footprint_cmp"]


def _compare(z_compare: torch.Tensor, texels: torch.Tensor) -> torch.Tensor:
    """1 where ``z_compare <= texel`` (the texel lights), else 0, in ``z_compare``'s dtype: the
    comparison written straight into a float tensor, on the 2-core CPU a fifth of the time of a
    bool result cast to float (16384 footprints of 8 x 8, torch 2.13)."""
    shape = torch.broadcast_shapes(z_compare.shape, texels.shape)
    return torch.le(z_compare, texels, out=torch.empty(shape, dtype=z_compare.dtype, device=texels.device))


def _lit(texels: torch.Tensor, index: torch.Tensor, z_compare: torch.Tensor) -> torch.Tensor:
    return _compare(z_compare, texels.take(index))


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


def footprint_cmp(windows: torch.Tensor, start: torch.Tensor, z_compare: torch.Tensor) -> torch.Tensor:
    """Every texel of each receiver's N x N footprint compared at once: the ceil(N/2)^2
    Gather-compares that tile it, less the zero-weight texels of odd N.

    Args:
        windows: (L, N, N) view of edge-padded, flattened shadow maps: ``windows[s]`` is the N x N
            block whose top-left texel is element ``s`` (the padding does the edge clamp).
        start: each receiver's footprint top-left as an index into ``windows``, (R,) int64.
        z_compare: the receiver depth the texels are compared with, (R, 1, 1), or one per texel,
            (R, N, N).

    Returns:
        1 where ``z_compare <= texel`` (the texel lights), else 0, (R, N, N), of ``z_compare``'s
        dtype.
    """
    return _compare(z_compare, windows[start])
