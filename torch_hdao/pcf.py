"""High-quality percentage-closer filtering: functional ``pcf`` and module ``PCF``.

The filter is ``(N-1) x (N-1)`` bilinear PCF taps at integer texel offsets (``shared/spec/PCF.md``);
the methods are the seed talk's ways of computing exactly that filter with fewer samples.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from . import pcf_sampling as S
from . import triton_kernels as TK  # imports no Triton itself: that waits for a kernel's first launch
from .check import (
    check_bool,
    check_choice,
    check_image,
    check_int_range,
    check_number,
    check_positive,
    check_same_batch_device_dtype,
)
from .depth import working_dtype
from .hdao_engines import cpu_tuned, tracing

__all__ = ["pcf", "PCF", "PCFStats", "filter_weights", "tap_weights", "samples_per_receiver", "METHODS", "KERNELS"]

METHODS = ("auto", "reference", "decomposed", "gather", "fused", "triton")
KERNELS = ("uniform", "gaussian")
# Receivers filtered per chunk: bounds the per-receiver temporaries (about 2 (N + 1) int64 index
# vectors) whatever the image size.
_CHUNK = 1 << 16
_CHUNK_GPU = 1 << 20
# The fused method's footprint texels per chunk (its temporaries are a few values a texel): on the
# 2-core CPU 16 Ki receivers of 8x8 ran 1.1 times faster than 4 Ki and 1.25 times faster than 64 Ki
# (1024x768 receivers, 2026-12-18).
_FUSED_TEXELS = 1 << 20
_FUSED_TEXELS_GPU = 1 << 24


@dataclass(frozen=True)
class PCFStats:
    """How much work one ``pcf`` call did (``return_stats=True``).

    Attributes:
        receivers: receivers in the batch.
        filtered: receivers the filter ran on; the others were answered 1 or 0 from the min and
            max of their footprint (``skip=True``) or were NaN (answered 1).
        method: the method that ran.
        samples_per_receiver: bilinear samples or gathers per filtered receiver (for "fused" and
            "triton", which read the footprint's texels once, the gathers those texels make).
    """

    receivers: int
    filtered: int
    method: str
    samples_per_receiver: int

    @property
    def skipped_fraction(self) -> float:
        return 1.0 - self.filtered / self.receivers if self.receivers else 0.0


def tap_weights(size: int, kernel: str = "uniform", sigma: float | None = None,
                weights: torch.Tensor | list[list[float]] | None = None) -> list[list[float]]:
    """The (N-1) x (N-1) tap weights ``w[j][i]`` as Python floats (constants of the filter).

    Uniform: all 1. Gaussian: ``exp(-(x^2 + y^2) / (2 sigma^2))`` with (x, y) the tap's offset
    ``k - (N-2)/2``; ``sigma=None`` means ``(N - 1) / 4``. Explicit ``weights`` win over ``kernel``.
    """
    taps = size - 1
    if weights is not None:
        return weights.detach().cpu().double().tolist() if isinstance(weights, torch.Tensor) else [list(map(float, r)) for r in weights]
    if kernel == "uniform":
        return [[1.0] * taps for _ in range(taps)]
    sigma = (size - 1) / 4 if sigma is None else float(sigma)
    off = [k - (size - 2) / 2 for k in range(taps)]
    return [[math.exp(-(x * x + y * y) / (2 * sigma * sigma)) for x in off] for y in off]


def filter_weights(size: int, kernel: str = "uniform", sigma: float | None = None,
                   weights: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`tap_weights` as a float64 (N-1, N-1) tensor on the CPU."""
    return torch.tensor(tap_weights(size, kernel, sigma, weights), dtype=torch.float64)


def samples_per_receiver(size: int, method: str, separable: bool) -> int:
    """Bilinear PCF samples (or gathers, for ``"gather"``) one receiver takes."""
    half = (size + 1) // 2  # N/2, rounded up for odd N (the last texel pairs with a zero weight)
    if method == "reference":
        return (size - 1) ** 2
    if method == "decomposed":
        return half * half if separable else half * (size - 1)
    return half * half  # "gather", and "fused" and "triton": the same texels, each read once


def _resolve_method(method: str, separable: bool, device: torch.device | None = None,
                    receiver_plane_bias: bool = False, dtype: torch.dtype | None = None, size: int = 8) -> str:
    if method == "triton":
        if tracing():
            raise ValueError("method='triton' does not compile or export (a Triton kernel is not an export op); "
                             "use method='auto', 'reference', 'decomposed' or 'gather'")
        if not TK.usable(device):
            raise ValueError(f"method='triton' needs a CUDA device and an importable Triton; got device {device}")
        if receiver_plane_bias:
            raise ValueError("method='triton' does not implement receiver_plane_bias; use method='gather'")
        if dtype == torch.float64:
            raise ValueError("method='triton' computes in float32; pass float32, float16 or bfloat16 inputs, "
                             "or use method='gather' for float64")
        return method
    if method != "auto":
        return method
    if (device is not None and device.type == "cuda" and not receiver_plane_bias and not tracing()
            and dtype != torch.float64):
        if TK.available():
            return "triton"
    if not tracing() and size > 2:
        # Each footprint texel read once, as one window of the padded map, and the weights in one
        # product: on the 2-core CPU 0.49-0.74 of the faster of "decomposed" and "gather" at 8x8,
        # 0.30-0.55 at 16x16, 0.77-0.96 at 4x4 (BENCHMARKS.md), 0.81-0.96 at 3x3 (a timing
        # script); at 2x2, where one bilinear sample reads the whole footprint, 0.89-1.14 (1.05
        # the median of eight rows), so there the sample it is. Traced graphs filter in
        # _filter_traced's form whatever the method; the name below is the eager choice.
        return "fused"
    return "decomposed" if separable else "gather"


def _check_pcf_options(kw: dict[str, Any]) -> None:
    """The checks that need no input tensor: shared by ``pcf`` and ``PCF.__init__``."""
    size = check_int_range(kw["size"], "size", 2)
    check_choice(kw["kernel"], "kernel", KERNELS)
    if kw["sigma"] is not None:
        check_positive(kw["sigma"], "sigma")
    w = kw["weights"]
    if isinstance(w, (list, tuple)):
        try:
            w = torch.tensor(w, dtype=torch.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"weights must be a tensor or a table of numbers of shape ({size - 1}, {size - 1})") from exc
    if w is not None:
        if not isinstance(w, torch.Tensor):
            raise TypeError(f"weights must be a torch.Tensor of shape ({size - 1}, {size - 1}), got {type(w).__name__}")
        if not w.is_floating_point():
            raise TypeError(f"weights must have a floating-point dtype, got {w.dtype}")
        if tuple(w.shape) != (size - 1, size - 1):
            raise ValueError(f"weights must have shape (size - 1, size - 1) = ({size - 1}, {size - 1}), got {tuple(w.shape)}")
        if not tracing() and (not bool(torch.isfinite(w).all()) or bool((w < 0).any()) or not float(w.sum()) > 0):
            raise ValueError("weights must be finite, >= 0 and not all 0")
    check_number(kw["depth_bias"], "depth_bias")
    check_bool(kw["receiver_plane_bias"], "receiver_plane_bias")
    check_choice(kw["method"], "method", METHODS)
    check_bool(kw["skip"], "skip")


def _compare_depth(z: torch.Tensor, bias: float) -> torch.Tensor:
    """``z - bias`` as a threshold in z's dtype whose ``<=`` test gives the exact real decision.

    ``fl(z - bias)`` can round across a texel value; nudging it one ulp up where it rounded down
    makes ``threshold <= texel`` equal ``z - bias <= texel`` exactly, for every texel of that dtype.
    """
    if bias == 0.0:
        return z
    if z.dtype == torch.float64:
        return z - torch.tensor(bias, dtype=torch.float64, device=z.device)  # exact in a traced graph too
    rounded = z - bias
    rounded_down = (rounded.double() < z.double() - bias)
    return torch.where(rounded_down, torch.nextafter(rounded, torch.full_like(rounded, math.inf)), rounded)


def _receiver_plane_bias(uvz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """d z / d u and d z / d v of the receiver plane, from screen-space forward differences."""
    d = uvz.double()
    dx = torch.cat([d[..., 1:] - d[..., :-1], d[..., -1:] - d[..., -2:-1]], -1) if d.shape[-1] > 1 else torch.zeros_like(d)
    dy = torch.cat([d[..., 1:, :] - d[..., :-1, :], d[..., -1:, :] - d[..., -2:-1, :]], -2) if d.shape[-2] > 1 else torch.zeros_like(d)
    det = dx[:, 0] * dy[:, 1] - dx[:, 1] * dy[:, 0]
    bu = (dy[:, 1] * dx[:, 2] - dx[:, 1] * dy[:, 2]) / det
    bv = (dx[:, 0] * dy[:, 2] - dy[:, 0] * dx[:, 2]) / det
    # A degenerate plane (no screen-space extent in uv) gets no slope bias.
    return torch.nan_to_num(bu, nan=0.0, posinf=0.0, neginf=0.0), torch.nan_to_num(bv, nan=0.0, posinf=0.0, neginf=0.0)


def _axis_weights(w1: list[float], f: torch.Tensor) -> list[torch.Tensor]:
    """Per-texel weights along one axis: ``t_j = (1 - f) w_j + f w_(j-1)``, j = 0..N (t_N = 0)."""
    n = len(w1) + 1
    g0, g1 = 1 - f, f
    out = []
    for j in range(n + 1):
        wj = w1[j] if j < n - 1 else 0.0
        wm = w1[j - 1] if 0 < j <= n - 1 else 0.0
        out.append(g0 * wj + g1 * wm)
    return out


def _pairs(t: list[torch.Tensor]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Merge texel pairs (2k, 2k+1) into one bilinear sample: (post-weight a + c, fraction c / (a + c))."""
    out = []
    for k in range(0, len(t) - 1, 2):
        post = t[k] + t[k + 1]
        frac = torch.where(post > 0, t[k + 1] / torch.where(post > 0, post, 1.0), 0.0)
        out.append((post, frac))
    return out


def _filter_chunk(texels, rows, cols, fx, fy, zc, W: list[list[float]], method: str, separable: bool,
                  plane: tuple[list[torch.Tensor], list[torch.Tensor]] | None = None) -> torch.Tensor:
    """Σ w * taps for one chunk of receivers (not yet divided by Σ w).

    ``plane``: per-column and per-row depth offsets of the receiver-plane bias, or None.
    """
    if plane is None:
        def zq(i: int, j: int) -> S.ZCompare:
            return zc
    else:
        dzx, dzy = plane

        def zq(i: int, j: int) -> S.ZCompare:
            return (zc + dzx[i] + dzy[j], zc + dzx[i + 1] + dzy[j],
                    zc + dzx[i] + dzy[j + 1], zc + dzx[i + 1] + dzy[j + 1])
    taps = len(W)
    size = taps + 1
    acc = torch.zeros_like(fx)
    if method == "reference":
        for j in range(taps):
            for i in range(taps):
                if W[j][i] != 0.0:
                    acc = acc + W[j][i] * S.bilinear_cmp(texels, rows[j], rows[j + 1], cols[i], cols[i + 1], fx, fy, zq(i, j))
        return acc
    if method == "decomposed" and separable:
        wx, wy = _separable_factors(W)
        px, py = _pairs(_axis_weights(wx, fx)), _pairs(_axis_weights(wy, fy))
        for ky, (post_y, frac_y) in enumerate(py):
            for kx, (post_x, frac_x) in enumerate(px):
                sample = S.bilinear_cmp(texels, rows[2 * ky], rows[2 * ky + 1], cols[2 * kx], cols[2 * kx + 1],
                                        frac_x, frac_y, zq(2 * kx, 2 * ky))
                acc = acc + (post_x * post_y) * sample
        return acc
    if method == "decomposed":
        for j in range(taps):  # each tap row keeps its own vertical fraction fy
            for kx, (post, frac) in enumerate(_pairs(_axis_weights(W[j], fx))):
                acc = acc + post * S.bilinear_cmp(texels, rows[j], rows[j + 1], cols[2 * kx], cols[2 * kx + 1],
                                                  frac, fy, zq(2 * kx, j))
        return acc
    # gather: (N/2)^2 quads, each texel weighted by t = w convolved with the bilinear fractions.
    half = (size + 1) // 2
    if separable:
        wx, wy = _separable_factors(W)
        tx, ty = _axis_weights(wx, fx), _axis_weights(wy, fy)

        def texel_weight(x: int, y: int) -> torch.Tensor:
            return tx[x] * ty[y]
    else:
        gx0, gx1, gy0, gy1 = 1 - fx, fx, 1 - fy, fy

        def wt(y: int, x: int) -> float:
            return W[y][x] if 0 <= y < taps and 0 <= x < taps else 0.0

        def texel_weight(x: int, y: int) -> torch.Tensor:
            return gy0 * (gx0 * wt(y, x) + gx1 * wt(y, x - 1)) + gy1 * (gx0 * wt(y - 1, x) + gx1 * wt(y - 1, x - 1))
    for ky in range(half):
        for kx in range(half):
            x, y = 2 * kx, 2 * ky
            cx, cy, cz, cw = S.gather_cmp(texels, rows[y], rows[y + 1], cols[x], cols[x + 1], zq(x, y))
            acc = (acc + texel_weight(x, y + 1) * cx + texel_weight(x + 1, y + 1) * cy
                   + texel_weight(x + 1, y) * cz + texel_weight(x, y) * cw)
    return acc


@functools.lru_cache(maxsize=64)
def _footprint_matrix(W: tuple[tuple[float, ...], ...], dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The fused method's weights: (N * N, 4), column ``2 dy + dx`` the tap weights ``W[y - dy][x
    - dx]`` of footprint texel (x, y) (0 outside W), so that a texel's weight ``t`` (PCF.md) is
    ``sum over (dy, dx) of g_dy(fy) g_dx(fx) W[y - dy][x - dx]`` with ``g_0(f) = 1 - f``, ``g_1(f) = f``."""
    taps = len(W)
    size = taps + 1

    def w(y: int, x: int) -> float:
        return W[y][x] if 0 <= y < taps and 0 <= x < taps else 0.0

    columns = [[w(y - dy, x - dx) for y in range(size) for x in range(size)] for dy in (0, 1) for dx in (0, 1)]
    return torch.tensor(columns, dtype=dtype, device=device).t().contiguous()


def _filter_fused(windows: torch.Tensor, start: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor, zc: torch.Tensor,
                  weights: torch.Tensor, plane: tuple[list[torch.Tensor], list[torch.Tensor]] | None) -> torch.Tensor:
    """Σ w * taps for one chunk of receivers (not yet divided by Σ w), every footprint texel read
    once (:func:`~torch_hdao.pcf_sampling.footprint_cmp`) and weighted by ``t``: the footprints'
    comparisons (R, N * N) times :func:`_footprint_matrix` give four sums a receiver, which its
    bilinear fractions blend. ``plane``: as for :func:`_filter_chunk`."""
    size = windows.shape[-1]
    if plane is None:
        z = zc[:, None, None]
    else:  # texel (x, y) against (zc + dzx[x]) + dzy[y], as the other methods round it
        dzx, dzy = (torch.stack(offsets[:size], 1) for offsets in plane)
        z = (zc[:, None] + dzx)[:, None, :] + dzy[:, :, None]
    sums = S.footprint_cmp(windows, start, z).view(-1, size * size) @ weights  # (R, 4)
    gx0, gx1, gy0, gy1 = 1 - fx, fx, 1 - fy, fy
    return gy0 * (gx0 * sums[:, 0] + gx1 * sums[:, 1]) + gy1 * (gx0 * sums[:, 2] + gx1 * sums[:, 3])


def _filter_traced(texels, bx, by, fx, fy, zc, W: list[list[float]], hs: int, ws: int, plane) -> torch.Tensor:
    """Σ w * taps for every receiver at once, in the compact form used inside traced graphs.

    Each footprint row of N texels is read once and weighted per texel by ``t = w`` convolved
    with the bilinear fractions (PCF.md's equivalent form), whatever the method: the graph then has
    O(N) nodes instead of O(N^2) samples, and computes the same filter.
    """
    taps = len(W)
    size = taps + 1
    b = bx.shape[0]
    batch_offset = (torch.arange(b, device=bx.device) * (hs * ws)).view(b, 1, 1)
    cols = torch.stack([(bx + i).clamp(0, ws - 1) for i in range(size)])  # (N, B, H, W)
    gx0, gx1 = (1 - fx)[None], fx[None]

    def row_weights(r: int) -> torch.Tensor | None:  # horizontal texel weights of tap row r
        if not 0 <= r < taps:
            return None
        here = torch.tensor(W[r] + [0.0], dtype=fx.dtype, device=fx.device).view(size, 1, 1, 1)
        left = torch.tensor([0.0] + W[r], dtype=fx.dtype, device=fx.device).view(size, 1, 1, 1)
        return gx0 * here + gx1 * left

    acc = torch.zeros_like(fx)
    below = row_weights(0)
    above = None
    for y in range(size):
        t = (1 - fy)[None] * below if below is not None else None
        if above is not None:
            t = fy[None] * above if t is None else t + fy[None] * above
        rows = batch_offset + (by + y).clamp(0, hs - 1) * ws
        z_row = zc[None] if plane is None else zc[None] + plane[0] + plane[1][y][None]
        lit = (z_row <= texels.take(rows[None] + cols)).to(fx.dtype)
        acc = acc + (t * lit).sum(0)
        above, below = below, row_weights(y + 1)
    return acc


def _separable_factors(W: list[list[float]]) -> tuple[list[float], list[float]]:
    """1-D factors (wx, wy) of a separable weight matrix W[j][i] = wy[j] * wx[i]."""
    j0 = max(range(len(W)), key=lambda j: max(W[j]))
    i0 = max(range(len(W)), key=lambda i: W[j0][i])
    wx = [W[j0][i] / W[j0][i0] for i in range(len(W))]
    wy = [W[j][i0] for j in range(len(W))]
    return wx, wy


@functools.lru_cache(maxsize=64)
def _standard_filter(size: int, kernel: str, sigma: float | None):
    """``(W, 1 / sum(W), separable, factors)`` of a built-in kernel, W as a tuple of tuples.
    ``separable`` picks the torch methods' path: uniform weights merge on both axes, the Gaussian
    takes the talk's unique-weights path (per tap row), as PCF.md and the talk present it.
    ``factors`` are the 1-D factors where W is their product (both kernels), for the Triton kernel."""
    W = tap_weights(size, kernel, sigma)
    factors = _separable_factors(W) if _is_separable(W) else None
    if factors is not None:
        factors = (tuple(factors[0]), tuple(factors[1]))
    return tuple(map(tuple, W)), 1.0 / math.fsum([math.fsum(row) for row in W]), kernel == "uniform", factors


def _is_separable(W: list[list[float]]) -> bool:
    wx, wy = _separable_factors(W)
    return all(abs(wy[j] * wx[i] - W[j][i]) <= 1e-14 * abs(W[j][i]) for j in range(len(W)) for i in range(len(W)))


# Repeated calls on the Triton path, by everything the checks and the method choice read: the
# tensors' shapes, strides, dtypes and devices, and every option's value and type (as ``hdao``'s
# call cache). A call whose key passed them before goes straight to the launches: on the 2-core
# dev CPU the checks, the filter's constants and the launcher lookup took more host time than the
# two launches (``scripts/host_cost.py``). Only calls that passed every check are kept, and none
# with explicit weights (a tensor's == is elementwise; a list is unhashable).
_TRITON_CALLS = TK.CallCache()


def _triton_call_key(shadow_map: Any, uvz: Any, options: tuple) -> tuple | None:
    if type(shadow_map) is not torch.Tensor or type(uvz) is not torch.Tensor or options[3] is not None:
        return None
    types = tuple(map(type, options))
    if torch.Tensor in types:
        return None
    return (shadow_map.shape, shadow_map.stride(), shadow_map.dtype, shadow_map.device, uvz.shape, uvz.stride(),
            uvz.dtype, uvz.device, options, types)


def pcf(
    shadow_map: torch.Tensor,
    uvz: torch.Tensor,
    *,
    size: int = 8,
    kernel: str = "uniform",
    sigma: float | None = None,
    weights: torch.Tensor | list[list[float]] | None = None,
    depth_bias: float = 0.0,
    receiver_plane_bias: bool = False,
    method: str = "auto",
    skip: bool = True,
    return_stats: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, PCFStats]:
    r"""Percentage-closer filtering of a shadow map at every receiver, exactly as ``PCF.md`` defines it.

    The filter is ``(N-1)^2`` bilinear PCF taps at integer texel offsets ``k - (N-2)/2`` around
    ``p = (u Ws, v Hs)``, weighted by ``w`` and normalised by ``Σ w``. Every method computes that
    same filter; they differ in how many texture operations one receiver takes:

    ============== ============================ ==========================================
    method         samples per receiver         how
    ============== ============================ ==========================================
    "reference"    (N-1)^2 bilinear PCF          the definition
    "decomposed"   ceil(N/2)^2 bilinear PCF      separable weights (uniform, Gaussian is not
                   (uniform weights)             used here): texel pairs merged on both axes
    "decomposed"   ceil(N/2) (N-1) bilinear PCF  unique weights (Gaussian, explicit): each of
                   (Gaussian, explicit weights)  the N-1 tap rows merged horizontally
    "gather"       ceil(N/2)^2 Gather-compare    each texel weighted by w convolved with the
                                                 bilinear fractions
    "fused"        N^2 texel reads (the texels   every footprint texel read once, as one N x N
                   of ceil(N/2)^2 gathers)       window of the edge-padded map, and weighted
                                                 by t: four sums a receiver from one matrix
                                                 product, blended by its fractions
    "triton"       N^2 texel reads, fused        CUDA: uvz in, visibility out in one kernel,
                                                 every footprint texel read once and weighted
                                                 by t (float32 data; float64 refused)
    "auto"                                       "triton" on CUDA when Triton imports (and no
                                                 receiver-plane bias), else "fused", but for N = 2
                                                 "decomposed" (uniform) or "gather"
    ============== ============================ ==========================================

    For odd N the last texel of each axis pairs with a zero weight, hence ``ceil(N/2)``.

    Choices where the spec is silent:

    - Texel coordinates are formed in float64 whatever the input dtype (``u * Ws`` in float32 would
      move receivers by up to 1e-4 texel on a 2048 map); comparisons and blending run in float32
      (float64 for float64 input), and ``z - depth_bias`` is rounded so that each comparison is the
      exact real one. The output has the input's dtype.
    - A receiver with NaN u, v or z is answered 1 (lit). Infinite u or v clamp to the edge like
      any coordinate outside [0, 1]. A NaN texel never lights a receiver.
    - ``receiver_plane_bias=True`` compares each *texel* against ``z - depth_bias + dot(offset,
      bias_uv)`` with ``offset`` the texel centre's uv offset from ``p``, so that the decomposed
      methods stay exact; ``bias_uv`` comes from forward differences of ``uvz`` between neighbouring
      pixels (the last row and column repeat their neighbour's). With it, ``skip`` is off.

    Args:
        shadow_map: light-space depth per texel, (B, 1, Hs, Ws), floating point.
        uvz: per receiver (u, v, z): texture coordinates (0 = left/top edge, texel centres at
            ``(i + 0.5) / size``) and light-space depth, (B, 3, H, W), same dtype and device.
        size: the footprint N in texels per axis, N >= 2 (N - 1 taps per axis).
        kernel: ``"uniform"`` or ``"gaussian"``.
        sigma: the Gaussian's sigma in texels (> 0); None means ``(N - 1) / 4``.
        weights: an explicit (N - 1, N - 1) tap-weight tensor (>= 0), or the same as a nested
            list; overrides ``kernel``.
        depth_bias: subtracted from z before comparing (``z - bias <= texel`` lights).
        receiver_plane_bias: add the receiver-plane depth bias (see above).
        method: ``"reference"``, ``"decomposed"``, ``"gather"``, ``"fused"``, ``"triton"`` or ``"auto"``
            (table above).
        skip: answer receivers whose compare depths are ``<=`` every texel of their footprint (1)
            or ``>`` every texel (0) from min/max-pooled maps, without filtering. Same output as
            ``skip=False`` (up to the last bit of the normalisation). ``"triton"`` bounds the
            footprint by the min and max of the 8x8 texel blocks it touches: coarser, so it
            answers fewer receivers this way, with the same output. A map whose rows of blocks
            outnumber a CUDA grid's rows (65535: over half a million texels tall) is filtered
            there without skipping, again with the same output.
        return_stats: also return a :class:`PCFStats` (not under torch.compile / torch.export).

    Under ``torch.compile`` and ``torch.export`` (ONNX), every receiver is filtered in one pass,
    nothing is skipped, and each method is evaluated in the compact form of
    ``_filter_traced``: every footprint texel read once and weighted by ``t``. The sample counts
    above are those of eager execution.

    Returns:
        Visibility in [0, 1], 1 = lit, (B, 1, H, W), dtype and device of ``uvz``; with
        ``return_stats``, ``(visibility, stats)``.

    Shape:
        - shadow_map: :math:`(B, 1, H_s, W_s)`
        - uvz: :math:`(B, 3, H, W)`
        - output: :math:`(B, 1, H, W)`

    Example:
        >>> shadow_map = torch.full((1, 1, 16, 16), 0.5)
        >>> uvz = torch.tensor([0.5, 0.5, 0.4]).view(1, 3, 1, 1)
        >>> pcf(shadow_map, uvz, size=4).item()
        1.0
    """
    options = (size, kernel, sigma, weights, depth_bias, receiver_plane_bias, method, skip, return_stats)
    key = None
    if not (tracing() or torch.jit.is_tracing()):
        key = _triton_call_key(shadow_map, uvz, options)
        run = _TRITON_CALLS.find(key)
        if run is not None:
            return run(shadow_map, uvz)
    opts = dict(size=size, kernel=kernel, sigma=sigma, weights=weights, depth_bias=depth_bias,
                receiver_plane_bias=receiver_plane_bias, method=method, skip=skip)
    check_image(shadow_map, "shadow_map", channels=1)
    check_image(uvz, "uvz", channels=3)
    check_same_batch_device_dtype(uvz, "uvz", shadow_map, "shadow_map", same_size=False)
    if shadow_map.shape[-2] == 0 or shadow_map.shape[-1] == 0:
        raise ValueError(f"shadow_map must have at least one texel, got shape {tuple(shadow_map.shape)}")
    _check_pcf_options(opts)
    check_bool(return_stats, "return_stats")

    if weights is None:  # the built-in filters' constants, made once per (size, kernel, sigma)
        W, inv_total, separable, factors = _standard_filter(size, kernel, sigma)
    else:
        W = tap_weights(size, kernel, sigma, weights)
        inv_total = 1.0 / math.fsum([math.fsum(row) for row in W])
        separable = _is_separable(W)
        factors = _separable_factors(W) if separable else None
    method = _resolve_method(method, separable, uvz.device, receiver_plane_bias, uvz.dtype, size)
    n_samples = samples_per_receiver(size, method if method != "triton" else "gather", separable)
    if method == "triton":  # uvz in, visibility out: the whole filter in the kernel
        launch = TK.pcf_launcher(shadow_map, uvz, W, float(depth_bias), skip, factors)
        receivers = uvz.shape[0] * uvz.shape[-2] * uvz.shape[-1]

        def run(shadow_map: torch.Tensor, uvz: torch.Tensor):
            out, filtered = launch(shadow_map, uvz)
            if return_stats:
                return out, PCFStats(receivers, int(filtered.sum()), method, n_samples)
            return out

        _TRITON_CALLS.keep(key, run)
        return run(shadow_map, uvz)

    W = [list(row) for row in W]  # the torch paths build rows of W as lists
    work = working_dtype(uvz.dtype)
    b, _, h, w = uvz.shape
    hs, ws = shadow_map.shape[-2:]
    texels = shadow_map.to(work).reshape(-1)
    u, v, z = uvz[:, 0].to(work), uvz[:, 1].to(work), uvz[:, 2].to(work)
    nan_receiver = torch.isnan(u) | torch.isnan(v) | torch.isnan(z)
    half_span = (size - 2) / 2

    # Sizes as float64 tensors: a traced graph would otherwise carry them as float32 scalars.
    ws_t, hs_t = (torch.full((), e, dtype=torch.float64, device=uvz.device) for e in (ws, hs))
    bx, fx = _footprint_base(u, ws_t, size, work)
    by, fy = _footprint_base(v, hs_t, size, work)
    traced = tracing()
    if traced and work == torch.float32 and float(depth_bias) != 0.0:
        # Exported graphs have no nextafter: compare in float64, which is exact for float32 data.
        z, texels = z.double(), shadow_map.double().reshape(-1)
    zc = _compare_depth(z, float(depth_bias))
    if receiver_plane_bias:
        bu, bv = _receiver_plane_bias(uvz)
        slopes = (bu / ws_t, bv / hs_t)  # depth per texel along x and y

    total = b * h * w
    vis = torch.ones(b, h, w, dtype=work, device=uvz.device)
    todo = ~nan_receiver
    if traced:  # one pass over every receiver: no data-dependent selection in a traced graph
        plane = None
        if receiver_plane_bias:
            plane = (torch.stack([_plane_offset(i, half_span, fx, slopes[0]) for i in range(size)]),
                     [_plane_offset(j, half_span, fy, slopes[1]) for j in range(size)])
        acc = _filter_traced(texels, bx, by, fx, fy, zc, W, hs, ws, plane)
        vis = torch.where(nan_receiver, 1.0, acc * torch.tensor(inv_total, dtype=acc.dtype, device=acc.device))
        return vis[:, None].to(uvz.dtype)
    if skip and total > 0:
        z_lo = z_hi = zc
        if receiver_plane_bias:
            # Texel (i, j) compares against (zc + dzx[i]) + dzy[j]; each term is monotonic in its
            # index and rounding is monotonic, so the end texels bound every compare exactly.
            ends_x = [_plane_offset(i, half_span, fx, slopes[0]) for i in (0, size - 1)]
            ends_y = [_plane_offset(j, half_span, fy, slopes[1]) for j in (0, size - 1)]
            z_lo = (zc + torch.minimum(*ends_x)) + torch.minimum(*ends_y)
            z_hi = (zc + torch.maximum(*ends_x)) + torch.maximum(*ends_y)
        lit, dark = _footprint_bounds(shadow_map.to(work), bx, by, z_lo, z_hi, size)
        vis = torch.where(dark & todo, 0.0, vis)
        todo = todo & ~lit & ~dark
    index = todo.reshape(-1).nonzero()[:, 0]
    filtered = int(index.numel())
    if filtered:
        batch = torch.arange(b, device=uvz.device).view(b, 1, 1).expand(b, h, w).reshape(-1)
        flat = [t.reshape(-1) for t in (bx, by, fx, fy, zc)]
        out_flat = vis.reshape(-1).clone()
        # On a GPU each chunk costs a launch per texel row and column: 1 Mi receivers a chunk there
        # (measured on the H100: 1080p 8x8 gather took 202 ms in 64 Ki chunks).
        chunk = _CHUNK if cpu_tuned(uvz.device) else _CHUNK_GPU
        if method == "fused":
            # The maps padded by N - 1 texels of their edges, so that every footprint is one N x N
            # window whatever its position (a first texel clamped to [-(N - 1), extent - 1]
            # reads the edge-clamped texels, as beyond that every texel is the edge's).
            pad = size - 1
            padded = F.pad(shadow_map.to(work), (pad, pad, pad, pad), mode="replicate").reshape(-1)
            hp, wp = hs + 2 * pad, ws + 2 * pad
            windows = padded.as_strided((padded.numel() - pad * (wp + 1), size, size), (1, wp, 1))
            weights = _footprint_matrix(tuple(map(tuple, W)), work, uvz.device)
            texels_per_chunk = _FUSED_TEXELS if cpu_tuned(uvz.device) else _FUSED_TEXELS_GPU
            chunk = max(1, texels_per_chunk // (size * size))
        for start in range(0, filtered, chunk):
            sel = index[start : start + chunk]
            cbx, cby, cfx, cfy, czc = (t[sel] for t in flat)
            plane = None
            if receiver_plane_bias:
                slope_x, slope_y = (t.reshape(-1)[sel] for t in slopes)
                plane = ([_plane_offset(i, half_span, cfx, slope_x) for i in range(size + 1)],
                         [_plane_offset(j, half_span, cfy, slope_y) for j in range(size + 1)])
            if method == "fused":
                corner = (batch[sel] * hp + cby.clamp(-pad, hs - 1) + pad) * wp + cbx.clamp(-pad, ws - 1) + pad
                acc = _filter_fused(windows, corner, cfx, cfy, czc, weights, plane)
            else:
                off = batch[sel] * (hs * ws)
                rows = [off + (cby + j).clamp(0, hs - 1) * ws for j in range(size + 1)]
                cols = [(cbx + i).clamp(0, ws - 1) for i in range(size + 1)]
                acc = _filter_chunk(texels, rows, cols, cfx, cfy, czc, W, method, separable, plane)
            out_flat[sel] = acc * inv_total
        vis = out_flat.view(b, h, w)
    out = vis[:, None].to(uvz.dtype)
    if return_stats:
        return out, PCFStats(total, filtered, method, n_samples)
    return out


def _footprint_base(t: torch.Tensor, extent: torch.Tensor, size: int, work: torch.dtype
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """The first texel (int64) of an N x N footprint along one axis and the bilinear fraction (in
    ``work``) at normalised coordinate ``t``, for a map ``extent`` texels long (a float64 tensor);
    the Triton kernel forms the same values."""
    # Texel coordinates in float64. Positions are clamped to 2**24 texels past the edge, which tames
    # infinities and leaves every result unchanged: there every texel is the edge texel, and the
    # receiver-plane offsets (texel slot minus position) keep their exact fractions.
    limit = float(2**24)
    p = torch.minimum(torch.nan_to_num(t.double() * extent, nan=0.0).clamp(min=-limit), extent + limit)
    start = p - 0.5 - (size - 2) / 2
    base = torch.floor(start)
    return base.long(), (start - base).to(work)


def _plane_offset(i: int, half_span: float, frac: torch.Tensor, slope: torch.Tensor) -> torch.Tensor:
    """Receiver-plane depth offset of footprint texel ``i`` on one axis: its centre lies
    ``i - half_span - frac`` texels from the receiver, times the plane's depth per texel."""
    return (((i - half_span) - frac.double()) * slope).to(frac.dtype)


def _footprint_bounds(shadow_map: torch.Tensor, bx: torch.Tensor, by: torch.Tensor, z_lo: torch.Tensor,
                      z_hi: torch.Tensor, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(fully lit, fully shadowed) per receiver from the min and max of its N x N footprint.

    Min and max are pooled separably over an edge-padded map, so the window of a footprint that
    starts at texel ``b`` is the window at ``b + N - 1`` of the padded map, clamped like addressing.
    NaN texels never light, so they count as -inf for both tests.
    """
    b = shadow_map.shape[0]
    hs, ws = shadow_map.shape[-2:]
    m = torch.nan_to_num(shadow_map, nan=-math.inf)
    padded = F.pad(m, (size - 1, size - 1, size - 1, size - 1), mode="replicate")
    hi = F.max_pool2d(F.max_pool2d(padded, (size, 1), 1), (1, size), 1)[:, 0]
    lo = -F.max_pool2d(F.max_pool2d(-padded, (size, 1), 1), (1, size), 1)[:, 0]
    sy = (by + size - 1).clamp(0, hs + size - 2)
    sx = (bx + size - 1).clamp(0, ws + size - 2)
    flat = (torch.arange(b, device=bx.device).view(b, 1, 1) * hi.shape[-2] + sy) * hi.shape[-1] + sx
    lo_r, hi_r = lo.reshape(-1).take(flat), hi.reshape(-1).take(flat)
    lit = (z_hi <= lo_r) & (z_lo > -math.inf)
    dark = z_lo > hi_r
    return lit, dark


class PCF(nn.Module):
    r"""Module form of :func:`pcf`: the keyword arguments are fixed at construction.

    Args:
        **kwargs: any keyword argument of :func:`pcf` except ``return_stats``. An explicit
            ``weights`` tensor is copied into a Python table of constants.

    Shape:
        - shadow_map: :math:`(B, 1, H_s, W_s)`
        - uvz: :math:`(B, 3, H, W)`
        - output: :math:`(B, 1, H, W)`

    Example:
        >>> m = PCF(size=8, kernel="gaussian")
        >>> m(torch.rand(2, 1, 32, 32), torch.rand(2, 3, 4, 4)).shape
        torch.Size([2, 1, 4, 4])
    """

    def __init__(self, *, size: int = 8, kernel: str = "uniform", sigma: float | None = None,
                 weights: torch.Tensor | None = None, depth_bias: float = 0.0,
                 receiver_plane_bias: bool = False, method: str = "auto", skip: bool = True) -> None:
        super().__init__()
        self.options: dict[str, Any] = dict(size=size, kernel=kernel, sigma=sigma, depth_bias=depth_bias,
                                            receiver_plane_bias=receiver_plane_bias, method=method, skip=skip)
        _check_pcf_options({**self.options, "weights": weights})
        # The weights are constants of the filter: kept as a Python table, so that a traced or
        # exported graph bakes them in.
        self.weights = None if weights is None else tap_weights(size, weights=weights)

    def forward(self, shadow_map: torch.Tensor, uvz: torch.Tensor) -> torch.Tensor:
        return pcf(shadow_map, uvz, weights=self.weights, **self.options)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.options.items())
