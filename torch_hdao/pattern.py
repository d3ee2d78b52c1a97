"""The HDAO10.1 sample's gather pattern, ring weights and early-rejection offsets.

Everything here is plain Python data and pure functions of (rings, kernel scale); the engines turn it
into texel offsets once per call. Source: ``shared/spec/HDAO.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

__all__ = [
    "GATHER_LOCATIONS",
    "RING_GATHER_COUNTS",
    "RING_WEIGHTS",
    "RING_TOTALS",
    "WEIGHT_UNITS",
    "REJECTION_OFFSETS",
    "COMPONENT_OFFSETS",
    "TWIN_COMPONENT",
    "ValleyPairs",
    "valley_pairs",
    "distinct_pairs",
    "default_kernel_scale",
]

# Gather locations (x, y) in texels, ring by ring, in the sample's order.
GATHER_LOCATIONS: tuple[tuple[int, int], ...] = (
    # ring 1
    (1, -1), (0, 1),
    # ring 2
    (0, 3), (2, 1), (3, -1), (1, -3),
    # ring 3
    (1, -5), (3, -3), (5, -1), (4, 1), (2, 3), (0, 5),
    # ring 4
    (0, 7), (2, 5), (4, 3), (6, 1), (7, -1), (5, -3), (3, -5), (1, -7),
)

# Cumulative number of gather locations used by rings 1..4.
RING_GATHER_COUNTS: tuple[int, ...] = (2, 6, 12, 20)

# One (x, y, z, w) weight per gather location, as the sample ships them (5 decimals).
RING_WEIGHTS: tuple[tuple[float, float, float, float], ...] = (
    (1.00000, 0.50000, 0.44721, 0.70711), (0.50000, 0.44721, 0.70711, 1.00000),
    (0.30000, 0.29104, 0.37947, 0.40000), (0.42426, 0.33282, 0.37947, 0.53666),
    (0.40000, 0.30000, 0.29104, 0.37947), (0.53666, 0.42426, 0.33282, 0.37947),
    (0.31530, 0.29069, 0.24140, 0.25495), (0.36056, 0.29069, 0.26000, 0.30641),
    (0.26000, 0.21667, 0.21372, 0.25495), (0.29069, 0.24140, 0.25495, 0.31530),
    (0.29069, 0.26000, 0.30641, 0.36056), (0.21667, 0.21372, 0.25495, 0.26000),
    (0.17500, 0.17365, 0.19799, 0.20000), (0.22136, 0.20870, 0.24010, 0.25997),
    (0.24749, 0.21864, 0.24010, 0.28000), (0.22136, 0.19230, 0.19799, 0.23016),
    (0.20000, 0.17500, 0.17365, 0.19799), (0.25997, 0.22136, 0.20870, 0.24010),
    (0.28000, 0.24749, 0.21864, 0.24010), (0.23016, 0.22136, 0.19230, 0.19799),
)

# Cumulative weight totals used for normalisation (rings 1..4).
RING_TOTALS: tuple[float, ...] = (5.30864, 11.39610, 17.92677, 24.93639)

# The weights are multiples of 1e-5. Accumulating them as integers (in units of 1e-5) makes every
# partial sum exact in float32 (the largest sum, 2 * 2493639, is below 2**24), so the occlusion sum
# does not depend on the order in which an engine adds its pairs: every engine, reduction order and
# tile layout gives bit-identical results.
WEIGHT_UNITS: float = 1e-5

# Early rejection: the four load offsets p; each is paired with its mirror -(p + 1).
REJECTION_OFFSETS: tuple[tuple[int, int], ...] = ((1, 8), (8, -1), (5, 4), (4, -4))

# Gather component offsets (dx, dy) from the quad's top-left texel, in xyzw order.
COMPONENT_OFFSETS: tuple[tuple[int, int], ...] = ((0, 1), (1, 1), (1, 0), (0, 0))
# Component xyzw of the main quad pairs with component zwxy of the twin quad.
TWIN_COMPONENT: tuple[int, ...] = (2, 3, 0, 1)


@dataclass(frozen=True)
class ValleyPairs:
    """The valley pairs of one (rings, kernel scale) setting, in the sample's order.

    Attributes:
        main: per pair, the main texel's offset (dx, dy) from the centre pixel.
        twin: per pair, the twin texel's offset (dx, dy) from the centre pixel.
        weight_units: per pair, the ring weight as an integer number of ``WEIGHT_UNITS``.
        gather_index: per pair, the gather location it comes from.
        component: per pair, the main quad's component (0..3 = x, y, z, w).
        main_quads: per gather location, the main quad's top-left texel offset.
        twin_quads: per gather location, the twin quad's top-left texel offset.
        total_units: the ring total for normalisation, in ``WEIGHT_UNITS``.
        reach: the largest |dx| or |dy| of any texel, i.e. the padding the engines need.
    """

    main: tuple[tuple[int, int], ...]
    twin: tuple[tuple[int, int], ...]
    weight_units: tuple[int, ...]
    gather_index: tuple[int, ...]
    component: tuple[int, ...]
    main_quads: tuple[tuple[int, int], ...]
    twin_quads: tuple[tuple[int, int], ...]
    total_units: int
    # A field, not a property: an engine reads it on every call, and going through the 160
    # offsets took ~80 us there.
    reach: int

    def __len__(self) -> int:
        return len(self.main)


def default_kernel_scale(height: int, width: int) -> tuple[float, float]:
    """The sample's resolution scaling ``(W / 1024, H / 768)``."""
    return (width / 1024.0, height / 768.0)


@lru_cache(maxsize=256)
def valley_pairs(rings: int, kernel_scale: tuple[float, float]) -> ValleyPairs:
    """Texel offsets of every valley pair for ``rings`` rings at ``kernel_scale``.

    The offset of gather location ``g`` is ``o = s * pattern[g]`` (Python floats, i.e. float64); the
    main quad's top-left texel is ``floor(o + 0.5)`` and the twin's ``floor(-o - 0.5)``
    (``HDAO.md``, valley detection step 2).
    """
    sx, sy = kernel_scale
    main, twin, units, gidx, comp, main_quads, twin_quads = [], [], [], [], [], [], []
    for g in range(RING_GATHER_COUNTS[rings - 1]):
        px, py = GATHER_LOCATIONS[g]
        ox, oy = sx * px, sy * py
        main_tl = (math.floor(ox + 0.5), math.floor(oy + 0.5))
        twin_tl = (math.floor(-ox - 0.5), math.floor(-oy - 0.5))
        main_quads.append(main_tl)
        twin_quads.append(twin_tl)
        for c in range(4):
            mdx, mdy = COMPONENT_OFFSETS[c]
            tdx, tdy = COMPONENT_OFFSETS[TWIN_COMPONENT[c]]
            main.append((main_tl[0] + mdx, main_tl[1] + mdy))
            twin.append((twin_tl[0] + tdx, twin_tl[1] + tdy))
            units.append(round(RING_WEIGHTS[g][c] / WEIGHT_UNITS))
            gidx.append(g)
            comp.append(c)
    total_units = round(RING_TOTALS[rings - 1] / WEIGHT_UNITS)
    return ValleyPairs(
        tuple(main), tuple(twin), tuple(units), tuple(gidx), tuple(comp),
        tuple(main_quads), tuple(twin_quads), total_units,
        max(max(abs(dx), abs(dy)) for dx, dy in main + twin),
    )


@lru_cache(maxsize=256)
def distinct_pairs(pairs: ValleyPairs) -> tuple[tuple[tuple[tuple[int, int], tuple[int, int]], ...], tuple[int, ...]]:
    """The pattern's pairs of texel offsets, each once in either order (in first-seen order), and
    for each the weight units of the pattern's pairs that read it, added.

    Below a kernel scale of 1 several gather locations round to the same texels: 27 distinct
    pairs of 80 at ring 4 and 256x256's default scale, 43 at 640x480's, all 80 from 1024x768's.
    A pair's valley test is symmetric in its two texels, and the sums are integers in
    ``WEIGHT_UNITS`` (exact in any order), so testing each distinct pair once with its weights
    added gives the same sums, bit for bit.
    """
    units: dict[tuple[tuple[int, int], tuple[int, int]], int] = {}
    for a, b, u in zip(pairs.main, pairs.twin, pairs.weight_units):
        key = (min(a, b), max(a, b))
        units[key] = units.get(key, 0) + u
    return tuple(units), tuple(units.values())
