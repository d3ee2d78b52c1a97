"""The reduced-precision valley test of ``hdao(precision="reduced")`` (issue 7, item 4): its
definition in torch, the reference the Triton engine's packed kernel is checked against bit for
bit, and the valley flip rate against the exact test.

The exact test, ``acc < fl(c - a) < rej`` for both twins, holds exactly for the texels
``rho <= a <= alpha`` (``hdao_rows``' per-pixel thresholds: ``fl(c - a)`` falls as ``a`` grows).
The reduced test quantises every texel to a step of ``2**-k`` camera-Z units,
``q(a) = floor(a * 2**k)``, keeps its low 16 bits, and asks whether both twins fall in the
pixel's interval of steps ``[lo, hi] = [floor(rho 2**k), floor(alpha 2**k)]`` modulo ``2**16``:

    ``max((q(a) - lo) mod 2**16, (q(b) - lo) mod 2**16) < count``,  ``count = hi - lo + 1``.

On the H100 that is six instructions for a pair at two pixels, whose 16-bit keys share a
register (``VIADD.16x2``, ``VIADDMNMX.U16x2``, ``VIMNMX.U16x2``, ``HSETP2`` and two predicated
adds), against five for one pixel exactly, and 8 loads for 16 pair-pixels instead of 10. What it
changes, all measured by :func:`valley_flips`:

- every exact valley stays a valley (``q`` is monotonic, so ``rho <= a <= alpha`` puts ``q(a)``
  in ``[lo, hi]``), except at pixels whose camera Z or thresholds lie beyond ``2**31`` steps
  (a million units at the default radii), which get none;
- texels within one step outside a pixel's thresholds pass too (the step is at most a quarter
  of the accept radius, :func:`step_log2`);
- keys wrap every ``2**16`` steps (32 units of camera Z at the default radii): a pair both of
  whose twins lie a whole number of wraps beyond the interval passes;
- non-finite texels, and texels beyond ``2**31`` steps, count as camera Z 0.
"""

from __future__ import annotations

import math

import torch

__all__ = ["step_log2", "thresholds", "quantize", "intervals", "valley_units_reduced", "valley_flips",
           "scene_flips", "COUNT_LIMIT"]

# The largest interval a pixel keeps, in steps: 0x7BFF, the greatest finite float16 bit pattern,
# because the kernel compares the 16-bit lanes as float16 (HSETP2), which orders the patterns
# 0 .. 0x7BFF as integers and sends 0x7C00 (the clamp of every larger one) to infinity.
COUNT_LIMIT = 0x7BFF
# The largest quantised magnitude kept (int32 keys); beyond it a texel counts as 0, a pixel gets no interval.
_Q_LIMIT = 2.0**31


def step_log2(accept_radius: float, reject_radius: float) -> int:
    """``k`` of the quantisation step ``2**-k``: the largest step of at most a quarter of the accept
    radius, coarsened where the reject radius would span more than :data:`COUNT_LIMIT` steps.

    Example:
        >>> step_log2(0.00312, 0.43)  # a step of 2**-11 = 0.000488 camera-Z units
        11
    """
    if accept_radius > 0:
        k = math.ceil(-math.log2(accept_radius / 4.0))
        if 2.0**-k > accept_radius / 4.0:  # log2's rounding
            k += 1
    else:  # no accept radius: the finest step whose interval fits
        k = 60
    while (reject_radius - accept_radius) * 2.0**k + 2 > COUNT_LIMIT:
        k -= 1
    return k


def _key(x: torch.Tensor) -> torch.Tensor:
    """float32 -> int64 keys in the floats' order (NaN beyond the infinities)."""
    bits = x.view(torch.int32).to(torch.int64)
    return torch.where(bits < 0, bits ^ 0x7FFFFFFF, bits)


def _unkey(k: torch.Tensor) -> torch.Tensor:
    bits = torch.where(k < 0, k ^ 0x7FFFFFFF, k).to(torch.int32)
    return bits.view(torch.float32)


def thresholds(c: torch.Tensor, accept: float, reject: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(alpha, rho)``: for each float32 centre ``c``, the largest float32 ``a`` with
    ``fl(c - a) > accept`` and the smallest with ``fl(c - a) < reject`` (NaN where none), by
    bisection over the float32 order keys with the float32 test itself: independent of the
    kernel's candidates."""
    c = c.to(torch.float32)
    acc = torch.tensor(accept, dtype=torch.float32)
    rej = torch.tensor(reject, dtype=torch.float32)
    none_lo, none_hi = _key(torch.tensor(-math.inf)) - 1, _key(torch.tensor(math.inf)) + 1
    a_lo = torch.full(c.shape, int(none_lo), dtype=torch.int64)  # passes (virtually)
    a_hi = torch.full(c.shape, int(none_hi), dtype=torch.int64)  # fails
    r_lo, r_hi = a_lo.clone(), a_hi.clone()  # r_lo fails, r_hi passes
    for _ in range(34):
        a_mid = (a_lo + a_hi) >> 1
        r_mid = (r_lo + r_hi) >> 1
        pa = (c - _unkey(a_mid)) > acc
        pr = (c - _unkey(r_mid)) < rej
        a_lo, a_hi = torch.where(pa, a_mid, a_lo), torch.where(pa, a_hi, a_mid)
        r_lo, r_hi = torch.where(pr, r_lo, r_mid), torch.where(pr, r_mid, r_hi)
    nan = torch.tensor(math.nan)
    alpha = torch.where(a_lo == none_lo, nan, _unkey(a_lo.clamp(int(none_lo) + 1, int(none_hi) - 1)))
    rho = torch.where(r_hi == none_hi, nan, _unkey(r_hi.clamp(int(none_lo) + 1, int(none_hi) - 1)))
    return alpha, rho


def quantize(z: torch.Tensor, k: int) -> torch.Tensor:
    """``floor(z * 2**k)`` as int64 where its magnitude is below ``2**31``, else 0 (NaN, infinities)."""
    scaled = z.to(torch.float32) * torch.tensor(2.0**k, dtype=torch.float32)
    keep = scaled.abs() < _Q_LIMIT
    return torch.where(keep, torch.floor(torch.where(keep, scaled, 0.0)), 0.0).to(torch.int64)


def intervals(c: torch.Tensor, accept: float, reject: float, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Each centre's ``(lo, count)`` (int64): the steps ``lo .. lo + count - 1`` pass; count 0 where
    no texel can (NaN or reversed thresholds) and where the centre or its thresholds lie beyond
    ``2**31`` steps."""
    c = c.to(torch.float32)
    alpha, rho = thresholds(c, accept, reject)
    scale = torch.tensor(2.0**k, dtype=torch.float32)
    sa, sr = alpha * scale, rho * scale
    ok = (alpha == alpha) & (rho == rho) & (alpha >= rho) & (sa.abs() < _Q_LIMIT) & (sr.abs() < _Q_LIMIT) \
        & ((c * scale).abs() < _Q_LIMIT)
    hi = torch.floor(torch.where(ok, sa, 0.0)).to(torch.int64)
    lo = torch.floor(torch.where(ok, sr, 0.0)).to(torch.int64)
    count = torch.where(ok, (hi - lo + 1).clamp(max=COUNT_LIMIT), 0)
    return lo, count


def _pair_indicators(sources, pairs, reach: int, accept: float, reject: float, k: int):
    """Per source and pair, the (exact, reduced) valley indicators of every pixel (bool)."""
    acc = torch.tensor(accept, dtype=torch.float32)
    rej = torch.tensor(reject, dtype=torch.float32)
    for src in sources:
        src = src.to(torch.float32)
        h, w = src.shape[-2] - 2 * reach, src.shape[-1] - 2 * reach
        q = quantize(src, k)
        window = lambda x, dx, dy: x[..., reach + dy:reach + dy + h, reach + dx:reach + dx + w]  # noqa: E731
        centre = window(src, 0, 0)
        lo, count = intervals(centre, accept, reject, k)
        for (mdx, mdy), (tdx, tdy) in zip(pairs.main, pairs.twin):
            to_main, to_twin = centre - window(src, mdx, mdy), centre - window(src, tdx, tdy)
            exact = (torch.minimum(to_main, to_twin) > acc) & (torch.maximum(to_main, to_twin) < rej)
            worst = torch.maximum((window(q, mdx, mdy) - lo) % 65536, (window(q, tdx, tdy) - lo) % 65536)
            yield exact, worst < count


def valley_units_reduced(sources, pairs, reach: int, accept: float, reject: float, k: int) -> torch.Tensor:
    """The reduced test's valley sums in weight units, like
    :func:`torch_hdao.hdao_engines.valley_units_shift` (float32 sources padded by ``reach``,
    (N, h + 2 reach, w + 2 reach) each; returns (N, h, w) float32)."""
    units = None
    weights = list(pairs.weight_units) * len(sources)
    for (exact, reduced), weight in zip(_pair_indicators(sources, pairs, reach, accept, reject, k), weights):
        if units is None:
            units = torch.zeros(reduced.shape, dtype=torch.float32)
        units += reduced.to(torch.float32) * weight  # integers below 2**24: exact in any order
    return units


def valley_flips(sources, pairs, reach: int, accept: float, reject: float, k: int) -> dict:
    """How often the reduced test disagrees with the exact one: counts over every pixel, source and
    pair of ``valleys`` (exact), ``added`` (reduced only) and ``lost`` (exact only), and ``pairs``."""
    out = dict(pairs=0, valleys=0, added=0, lost=0)
    for exact, reduced in _pair_indicators(sources, pairs, reach, accept, reject, k):
        out["pairs"] += exact.numel()
        out["valleys"] += int(exact.sum())
        out["added"] += int((reduced & ~exact).sum())
        out["lost"] += int((exact & ~reduced).sum())
    return out


def scene_flips(scene, rings: int, normals: bool, k: int | None = None) -> dict[str, int]:
    """:func:`valley_flips` on a scene's first view (:class:`torch_hdao.scenes.Scene`) with
    ``hdao``'s defaults: its float32 camera Z (and normal-offset Z), the default kernel scale,
    radii and normal scale, and step ``2**-k`` (None: :func:`step_log2`'s, what ``hdao`` uses);
    ``step_log2`` is added to the counts."""
    import inspect

    from .depth import camera_z
    from .hdao import hdao
    from .hdao_engines import pad_edge
    from .pattern import default_kernel_scale, valley_pairs

    # hdao's own defaults, read from its signature so the counts follow them if they change.
    defaults = {n: p.default for n, p in inspect.signature(hdao).parameters.items()}
    depth = scene.depth[:1].float()
    h, w = depth.shape[-2:]
    z = camera_z(depth, scene.near, scene.far, dtype=torch.float32)[:, 0]
    sources = [z] + ([z + scene.normals[:1, 2].float() * torch.tensor(defaults["normal_scale"])] if normals else [])
    pairs = valley_pairs(rings, default_kernel_scale(h, w))
    r = pairs.reach
    acc, rej = (float(torch.tensor(v, dtype=torch.float32)) for v in (defaults["accept_radius"], defaults["reject_radius"]))
    k = step_log2(acc, rej) if k is None else k
    return dict(valley_flips([pad_edge(s, r, r, r, r) for s in sources], pairs, r, acc, rej, k), step_log2=k)


def main(argv: list[str] | None = None) -> int:
    """``python -m torch_hdao.reduced [--size 1080x1920] [--rings 4] [--normals] [--step-log2 K]``: the reduced
    test's valley flips on the built-in scene (seed 0), as the benchmark's records hold them."""
    import argparse

    from . import scenes

    p = argparse.ArgumentParser(prog="python -m torch_hdao.reduced", description=main.__doc__.splitlines()[0])
    p.add_argument("--size", default="1080x1920", help="HxW of the built-in scene")
    p.add_argument("--rings", type=int, default=4)
    p.add_argument("--normals", action="store_true", help="the normal-offset source too")
    p.add_argument("--step-log2", type=int, default=None, help="another step than hdao's, 2**-K (to compare steps)")
    args = p.parse_args(argv)
    h, w = (int(v) for v in args.size.lower().split("x"))
    flips = scene_flips(scenes.render(h, w, seed=0), args.rings, args.normals, args.step_log2)
    print(f"{h}x{w}, rings {args.rings}, {'normals' if args.normals else 'depth only'}, step 2**-{flips['step_log2']}: "
          f"{flips['valleys']} exact valleys, {flips['added']} added ({flips['added'] / max(flips['valleys'], 1):.2%}), "
          f"{flips['lost']} lost, over {flips['pairs']} pair tests ({flips['added'] / flips['pairs']:.2e} a pair)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
