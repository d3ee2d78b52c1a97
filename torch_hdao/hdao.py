"""High Definition Ambient Occlusion (AMD HDAO10.1), batched: functional ``hdao`` and module ``HDAO``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from . import hdao_engines as E
from . import hdao_skip as S
from . import triton_kernels as TK  # imports no Triton itself: that waits for a kernel's first launch
from .check import (
    check_bool,
    check_choice,
    check_image,
    check_int_range,
    check_near_far,
    check_number,
    check_pair,
    check_positive,
    check_same_batch_device_dtype,
)
from .depth import CONVENTIONS, camera_z, plane_constants, plane_values, working_dtype
from .pattern import default_kernel_scale, valley_pairs

__all__ = ["hdao", "HDAO", "HDAOStats", "ENGINES"]

ENGINES = ("auto", "shift", "unfold", "index", "triton")


@dataclass(frozen=True)
class HDAOStats:
    """How much work one ``hdao`` call did (``return_stats=True``).

    Attributes:
        tiles_total: tiles of ``tile_size`` x ``tile_size`` pixels in the batch.
        tiles_computed: tiles the engine ran on, in whole or in part (all of them with
            ``skip=False``). The torch engines use both stages of
            :func:`torch_hdao.hdao_skip.active_tiles` and then their block test, the Triton
            kernels the bounds stage and then a test of each pixel on its quads' least values
            (the pair loop runs on the tiles where a pixel passes), so their counts can differ;
            the outputs do not.
        tile_size: the tile side in pixels.
        engine: the engine that ran.
        blocks_computed: blocks of ``block_size`` pixels the pair loop ran on. The torch engines
            run it on the blocks of the active tiles that pass the block test, and on every
            block of a tile where most pass (:func:`torch_hdao.hdao_skip.valley_units_skipping`);
            the Triton kernels and ``skip=False`` on whole tiles (``block_size == tile_size``).
        block_size: the block side in pixels.
    """

    tiles_total: int
    tiles_computed: int
    tile_size: int
    engine: str
    blocks_computed: int
    block_size: int

    @property
    def active_fraction(self) -> float:
        """Fraction of tiles computed, in whole or in part (1.0 for an empty batch)."""
        return self.tiles_computed / self.tiles_total if self.tiles_total else 1.0

    @property
    def computed_fraction(self) -> float:
        """Fraction of the tiles' pixels the pair loop ran on (1.0 for an empty batch)."""
        if not self.tiles_total:
            return 1.0
        return self.blocks_computed * self.block_size**2 / (self.tiles_total * self.tile_size**2)


def _resolve_engine(engine: str, device: torch.device, kernel_scale: Any, work: torch.dtype) -> str:
    if engine == "auto":
        # CUDA with Triton: the fused kernel. Elsewhere shift is the fastest exact engine (no
        # k-fold stack). A traced graph with the resolution-dependent default scale needs run-time
        # offsets.
        if E.exporting():
            engine = "index" if kernel_scale is None else "shift"
        elif device.type == "cuda" and work == torch.float32 and not torch.compiler.is_compiling() and _triton_ok():
            engine = "triton"
        else:
            engine = "shift"
    if engine == "triton":
        if not _triton_usable(device):
            raise ValueError(f"engine='triton' needs a CUDA device and an importable Triton; got device {device}")
        if work != torch.float32:
            raise ValueError("engine='triton' computes in float32; pass float32, float16 or bfloat16 depth, "
                             "or use engine='shift' for float64")
    if E.exporting():
        if engine == "triton":
            raise ValueError("engine='triton' does not export (a Triton kernel is not an ONNX/export op); "
                             "use engine='auto', 'index' or 'shift'")
        if engine in ("unfold", "shift") and kernel_scale is None:
            raise ValueError(
                f"engine='{engine}' cannot be exported with kernel_scale=None: its texel offsets are fixed "
                "when traced, so the graph would only be right at the tracing resolution; pass an "
                "explicit kernel_scale, or use engine='auto' or 'index'"
            )
    return engine


def _triton_ok() -> bool:
    return TK.available()


def _triton_usable(device: torch.device) -> bool:
    return TK.usable(device)


def _check_hdao_args(depth: torch.Tensor, normals: torch.Tensor | None, kw: dict[str, Any]) -> None:
    """Every argument check of ``hdao``, in one place."""
    check_image(depth, "depth", channels=1)
    if normals is not None:
        check_image(normals, "normals", channels=3)
        check_same_batch_device_dtype(depth, "depth", normals, "normals", same_size=True)
    check_near_far(kw["near"], kw["far"], depth.shape[0], depth)
    _check_hdao_options(kw)
    for flag in ("use_normals", "normal_rejection"):
        if kw[flag] and normals is None:
            raise ValueError(f"{flag}=True needs normals (B, 3, H, W), got normals=None")
    check_bool(kw["return_stats"], "return_stats")


# Repeated calls on the Triton path, by everything the checks and the engine choice read: the
# tensors' shapes, strides, dtypes and devices, and every option's value and type. A call whose key
# passed them before goes straight to the kernels: the checks and the plan took more host time than
# the two launches. Only calls that passed every check are kept, and none with near/far tensors.
_TRITON_CALLS = TK.CallCache()


def _triton_call_key(depth: Any, normals: Any, options: tuple) -> tuple | None:
    if type(depth) is not torch.Tensor or not (normals is None or type(normals) is torch.Tensor):
        return None
    types = tuple(map(type, options))
    # A tensor among the options (near/far per image) is never cached, nor compared with a key:
    # its == is elementwise.
    if torch.Tensor in types or isinstance(options[0], torch.Tensor) or isinstance(options[1], torch.Tensor):
        return None
    # (Not yet known to be hashable: a list among the options makes the lookup raise TypeError.)
    return (depth.shape, depth.stride(), depth.dtype, depth.device,
            None if normals is None else (normals.shape, normals.stride(), normals.dtype, normals.device),
            options, types)


_OPTION_NAMES = ("rings", "reject_radius", "accept_radius", "intensity", "normal_scale", "accept_angle", "use_normals",
                 "normal_rejection", "skip", "kernel_scale", "convention", "engine", "precision")
PRECISIONS = ("exact", "reduced")
_CHECKED_OPTIONS: set = set()


def _check_hdao_options(kw: dict[str, Any]) -> None:
    """The checks that need no tensor: shared by ``hdao`` and ``HDAO.__init__``. A set of values
    (with their types) that passed is remembered, so that a repeated call costs one lookup."""
    try:
        key = tuple([(type(kw[k]), kw[k]) for k in _OPTION_NAMES])
        if key in _CHECKED_OPTIONS:
            return
    except TypeError:  # an unhashable value (a list): checked every time
        key = None
    _check_hdao_options_now(kw)
    if key is not None and len(_CHECKED_OPTIONS) < 1024:
        _CHECKED_OPTIONS.add(key)


def _check_hdao_options_now(kw: dict[str, Any]) -> None:
    check_int_range(kw["rings"], "rings", 1, 4)
    check_positive(kw["reject_radius"], "reject_radius")
    check_positive(kw["accept_radius"], "accept_radius", allow_zero=True)
    if kw["accept_radius"] >= kw["reject_radius"]:
        raise ValueError(
            f"accept_radius must be < reject_radius, got {kw['accept_radius']} and {kw['reject_radius']}"
        )
    check_positive(kw["intensity"], "intensity", allow_zero=True)
    check_number(kw["normal_scale"], "normal_scale")
    check_number(kw["accept_angle"], "accept_angle")
    check_bool(kw["use_normals"], "use_normals", allow_none=True)
    check_bool(kw["normal_rejection"], "normal_rejection", allow_none=True)
    check_bool(kw["skip"], "skip")
    if kw["kernel_scale"] is not None:
        check_pair(kw["kernel_scale"], "kernel_scale")
    check_choice(kw["convention"], "convention", CONVENTIONS)
    check_choice(kw["engine"], "engine", ENGINES)
    check_choice(kw["precision"], "precision", PRECISIONS)
    if kw["precision"] == "reduced" and kw["engine"] not in ("auto", "triton"):
        raise ValueError(f"precision='reduced' runs on engine='triton' only (where it is faster), got engine="
                         f"{kw['engine']!r}")


def hdao(
    depth: torch.Tensor,
    *,
    near: float | torch.Tensor = 0.1,
    far: float | torch.Tensor = 1000.0,
    normals: torch.Tensor | None = None,
    rings: int = 4,
    reject_radius: float = 0.43,
    accept_radius: float = 0.00312,
    intensity: float = 2.14,
    normal_scale: float = 0.3,
    accept_angle: float = 0.98,
    use_normals: bool | None = None,
    normal_rejection: bool | None = None,
    kernel_scale: tuple[float, float] | None = None,
    convention: str = "d3d",
    engine: str = "auto",
    skip: bool = True,
    precision: str = "exact",
    return_stats: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, HDAOStats]:
    r"""High Definition Ambient Occlusion of a depth buffer, as AMD's HDAO10.1 sample computes it.

    For each pixel with camera Z ``c``, the ring pattern's gathers and their mirrored twins give
    pairs of texels ``(a, b)``; a pair is a *valley* when both are nearer the camera than the centre
    by more than ``accept_radius`` and less than ``reject_radius``. Ring-weighted valleys, optionally
    a second test on ``z + n.z * normal_scale`` and scaled by the early-rejection factor, give the
    occlusion (``shared/spec/HDAO.md``, followed exactly).

    Choices where the spec is silent:

    - Precision: the comparisons run in float32 (float64 for float64 input); float16 and bfloat16
      inputs are widened, and the output has the input's dtype.
    - Non-finite and out-of-range depth (the policy ``python -m torch_hdao.stress`` and the tests
      check): nothing raises and no output is NaN or infinite. NaN depth never forms a valley: a
      NaN pixel gets AO = 1, and as a sample it forms no valley for its neighbours. Depth outside
      the convention's range is extrapolated by :func:`camera_z` (camera Z beyond far or below
      near, possibly infinite or negative) and compared as any other value; infinite differences
      never lie inside the radii, so such pixels get AO = 1 and occlude nothing. The far plane
      (sky) and the near plane are ordinary values. A NaN normal gives its own pixel no normal
      valley and has no vote in the early-rejection pairs that load it.
    - Planes give AO = 1 except within the pattern's reach of the border, where clamp-to-edge
      addressing (the spec's) folds a slope back on itself and can form valleys.
    - The occlusion sum is accumulated in integer units of the 1e-5 weights, so it is exact and
      every engine and tiling gives the same bits.
    - Under ``torch.compile`` the tile skipping is bypassed (its tile count is data-dependent); the
      output is the same.

    Args:
        depth: depth buffer (B, 1, H, W), floating point, in ``convention``.
        near: near-plane distance (> 0), float or tensor (B,).
        far: far-plane distance (> near), float or tensor (B,).
        normals: camera-space unit normals (B, 3, H, W), left-handed view space (a surface facing
            the camera has ``n.z < 0``), same dtype and device as ``depth``; or None.
        rings: how many rings of gathers, 1 to 4 (2, 6, 12, 20 gather locations).
        reject_radius: largest Z difference that still occludes (the sample's 0.43).
        accept_radius: smallest Z difference that occludes (the sample's 0.00312).
        intensity: occlusion multiplier before the clamp (2.14).
        normal_scale: weight of ``n.z`` in the normal test's offset Z (0.3).
        accept_angle: early rejection treats two normals as equal when their dot exceeds it (0.98).
        use_normals: run the second valley test on normal-offset Z; None means ``normals is not None``.
        normal_rejection: apply the early-rejection test; None means ``normals is not None``.
        kernel_scale: (sx, sy) scale of the pattern's offsets; None means ``(W / 1024, H / 768)``.
            Non-integer offsets round as Gather does (main quad at ``floor(o + 0.5)``).
        convention: depth convention of :func:`torch_hdao.camera_z`.
        engine: ``"unfold"`` (Gather via unfold, readable, memory grows with the gathers),
            ``"shift"`` (one pass per pair, each distinct pair once where the kernel scale makes
            pairs coincide, or on the CPU per gather location for small images and chunks of
            tiles, and many pairs a pass from copies of their texels for the smallest, such as
            skipping's runs on a few blocks; memory a small constant times the image),
            ``"index"`` (offsets computed at run time from the size, reads by clamped gathers:
            what an exported graph with the default kernel scale uses; no tile skipping),
            ``"triton"`` (CUDA: depth in, AO out in two kernels, float32; tiles with no possible
            valley, by their block bounds or their pixels' quads, and tiles the early-rejection
            test rejects whole skip the pair loop;
            bit-identical to ``"shift"``; one kernel compile per rings, normals and pattern
            scale, so per resolution with the default scale; a call repeating an earlier one's
            shapes, strides, dtypes, devices and option values skips the argument checks, which
            that call passed) or ``"auto"`` (``"triton"`` on
            CUDA when Triton imports and the input is not float64, else ``"shift"``; ``"index"``
            under ``torch.export`` with ``kernel_scale=None``). ``"unfold"`` with
            ``kernel_scale=None`` does not export (its offsets would be frozen at the tracing
            size) and says so.
        skip: skip tiles of ``TILE_SIZE`` pixels where no valley can exist (see
            :func:`torch_hdao.hdao_skip.active_tiles`) and tiles the early-rejection test rejects
            whole; on the CPU the torch engines then also skip the ``BLOCK_SIZE`` blocks of the
            tiles left where no pixel has texels nearer than itself on both sides of a pair
            (:func:`torch_hdao.hdao_skip.valley_units_skipping`; on a GPU, where each of their
            operations is a launch, they run the active tiles whole). ``skip=False`` computes
            every tile; the output is bit-identical.
        precision: ``"exact"`` (the spec's float32 comparisons) or ``"reduced"``, opt-in and on
            ``engine="triton"`` only (``"auto"`` resolving to it; elsewhere a ``ValueError``): the
            valley test on camera Z quantised to ``2**-k`` units (:func:`torch_hdao.reduced.step_log2`:
            a quarter of the accept radius or finer; 2**-11 at the defaults), two pixels a
            register: the pair loop in about 60% of the exact one's instructions (untimed on a
            GPU so far: ``TRITON_NOTES.md``, v7). Every exact valley stays one; pairs
            within a step outside the radii, or a whole number of key wraps (``2**16`` steps, 32
            units at the defaults) beyond them, are added (:mod:`torch_hdao.reduced` defines the
            test; ``python -m torch_hdao.bench`` measures the flip rate). ``skip`` keeps the
            output the same in either precision.
        return_stats: also return an :class:`HDAOStats` with the tiles computed.

    Returns:
        AO in [0, 1], 1 = unoccluded, shape (B, 1, H, W), dtype and device of ``depth`` (empty
        where B, H or W is 0); with ``return_stats``, the tuple ``(ao, stats)``.

    Shape:
        - depth: :math:`(B, 1, H, W)`
        - normals: :math:`(B, 3, H, W)`
        - output: :math:`(B, 1, H, W)`

    Example:
        >>> from torch_hdao import scenes
        >>> scene = scenes.render(96, 128, seed=0)
        >>> ao = hdao(scene.depth, near=scene.near, far=scene.far)
        >>> ao.shape, bool(((ao >= 0) & (ao <= 1)).all())
        (torch.Size([1, 1, 96, 128]), True)
    """
    options = (near, far, rings, reject_radius, accept_radius, intensity, normal_scale, accept_angle, use_normals,
               normal_rejection, kernel_scale, convention, engine, skip, precision, return_stats)
    key = None
    if not (E.tracing() or torch.jit.is_tracing()):
        key = _triton_call_key(depth, normals, options)
        run = _TRITON_CALLS.find(key)  # (an unhashable option, a list: checked every time)
        if run is not None:
            return run(depth, normals)
    args = dict(
        near=near, far=far, rings=rings, reject_radius=reject_radius, accept_radius=accept_radius,
        intensity=intensity, normal_scale=normal_scale, accept_angle=accept_angle,
        use_normals=use_normals, normal_rejection=normal_rejection, kernel_scale=kernel_scale,
        convention=convention, engine=engine, skip=skip, precision=precision, return_stats=return_stats,
    )
    _check_hdao_args(depth, normals, args)
    use_normals = normals is not None if use_normals is None else use_normals
    normal_rejection = normals is not None if normal_rejection is None else normal_rejection
    b, _, h, w = depth.shape
    work = working_dtype(depth.dtype)
    engine = _resolve_engine(engine, depth.device, kernel_scale, work)
    if precision == "reduced" and engine != "triton":
        raise ValueError(f"precision='reduced' runs on the Triton engine only (CUDA with Triton, float32 work); "
                         f"here the engine is {engine!r} (device {depth.device}, input {depth.dtype})")

    tile, block = S.TILE_SIZE, S.BLOCK_SIZE
    tiles_total = b * math.ceil(h / tile) * math.ceil(w / tile)
    if h == 0 or w == 0:  # no pixels: an empty AO, as for an empty batch (edge padding needs a texel)
        ao = depth.new_ones((b, 1, h, w))
        return (ao, HDAOStats(0, 0, tile, engine, 0, tile)) if return_stats else ao
    scale = default_kernel_scale(h, w) if kernel_scale is None else (float(kernel_scale[0]), float(kernel_scale[1]))
    if engine == "triton" and b * h * w > 0:
        # Depth in, AO out, in two kernels (camera Z, then everything else per tile).
        if isinstance(near, torch.Tensor) or isinstance(far, torch.Tensor):
            planes = plane_constants(near, far, convention, b, depth.device, torch.float32)
        else:  # on the host, no tensors: the call stays two launches
            planes = TK.f32s(*plane_values(float(near), float(far), convention))
        # Thresholds as the float32 values the 0-d tensors of the other engines hold.
        accept, reject, angle, n_scale, gain = TK.f32s(accept_radius, reject_radius, accept_angle, normal_scale, intensity)
        sources_need_normals = use_normals or normal_rejection
        qscale = 0.0
        if precision == "reduced":
            from .reduced import step_log2  # (imported here: python -m torch_hdao.reduced runs it as __main__)

            qscale = 2.0 ** step_log2(accept, reject)
        kernel_options = dict(convention=convention, use_normals=use_normals, normal_rejection=normal_rejection,
                              accept=accept, reject=reject, accept_angle=angle, normal_scale=n_scale, intensity=gain,
                              skip=skip, tile=tile, qscale=qscale)

        launch = TK.hdao_launcher(depth, normals if sources_need_normals else None, planes, rings, scale,
                                  **kernel_options)

        def run(depth: torch.Tensor, normals: torch.Tensor | None):
            ao, flags = launch(depth, normals if sources_need_normals else None)
            if return_stats:
                computed = int(flags.sum())
                return ao, HDAOStats(tiles_total, computed, tile, "triton", computed, tile)
            return ao

        _TRITON_CALLS.keep(key, run)  # (never with per-image planes: a tensor option makes no key)
        return run(depth, normals)

    z = camera_z(depth, near, far, convention, dtype=work)[:, 0]

    def const(value: float) -> torch.Tensor:
        """A scalar of the working dtype: exported graphs keep it exact (Python floats they store
        through float32), and eager arithmetic rounds it the same way."""
        return torch.tensor(value, dtype=work, device=depth.device)

    accept, reject = const(accept_radius), const(reject_radius)
    sources = [z]
    if use_normals or normal_rejection:
        n = normals.to(work)
        if use_normals:
            sources.append(z + n[:, 2] * const(normal_scale))
    tiled = engine != "index" and skip and not E.tracing() and b * h * w > 0
    # Skipping computes the factor on the tiles that can hold a valley only (below).
    factor = E.rejection_factor(n, const(accept_angle)) if normal_rejection and not tiled else None
    k = 3 if use_normals else 2

    def finish(units: torch.Tensor, rejection: torch.Tensor | None) -> torch.Tensor:
        """AO from the valley sums and the early-rejection factor, elementwise: 1 wherever the
        sums are 0."""
        if rejection is not None:
            units = units * rejection
        occlusion = units / const(float(k * total_units)) * const(intensity)
        ao = 1.0 - occlusion.clamp(0.0, 1.0)
        return ao if rejection is None else torch.where(rejection > 0.5, ao, 1.0)

    if engine == "index":
        if kernel_scale is None:  # W / 1024, H / 768 as tensors: exact, and alive in a traced graph
            scale_t = (torch.full((), w, dtype=torch.float64) / 1024.0, torch.full((), h, dtype=torch.float64) / 768.0)
        else:
            scale_t = tuple(torch.tensor(float(v), dtype=torch.float64) for v in kernel_scale)
        units = E.valley_units_index(sources, rings, scale_t, accept, reject)
        tiles_computed, blocks_computed, block_size = tiles_total, tiles_total, tile
        total_units = valley_pairs(rings, (1.0, 1.0)).total_units
    else:
        pairs = valley_pairs(rings, scale)
        total_units = pairs.total_units
        reach = pairs.reach
        valley_engine = E.valley_units_unfold if engine == "unfold" else E.valley_units_shift
        if tiled:
            padded = [S.pad_to_tiles(s, reach, tile) for s in sources]  # once, for the tests and the engine
            active = S.active_tiles(sources, reach, accept, reject, tile, padded)
            accepted = None
            if normal_rejection:
                # In whole tiles (rejected past the image), for the tiles, the blocks and the epilogue.
                factor = S.rejection_factor_on_tiles(n, active, const(accept_angle), tile, beyond=0.5)
                accepted = S.accepted_pixels(factor, tile)
                active &= S.accepted_tiles(factor, tile, accepted)

            # The epilogue on the active tiles alone: AO is 1 wherever the sums are 0.
            ao, blocks = S.valley_units_skipping(valley_engine, padded, active, pairs, reach, accept, reject,
                                                 (h, w), accepted, tile, block, finish, factor, 1.0)
            block_size = block
            if return_stats:
                tiles_computed = int(S.tiles_with_blocks(blocks, tile, block).sum())
                blocks_computed = int(blocks.sum())
        else:
            padded = [E.pad_edge(s, reach, reach, reach, reach) for s in sources]
            units = valley_engine(padded, pairs, reach, accept, reject)
            tiles_computed, blocks_computed, block_size = tiles_total, tiles_total, tile

    if not tiled:
        ao = finish(units, factor)
    ao = ao[:, None].to(depth.dtype)
    if return_stats:
        return ao, HDAOStats(tiles_total, tiles_computed, tile, engine, blocks_computed, block_size)
    return ao


class HDAO(nn.Module):
    r"""Module form of :func:`hdao`: the keyword arguments are fixed at construction.

    Args:
        **kwargs: any keyword argument of :func:`hdao` except ``normals`` and ``return_stats``.

    Shape:
        - depth: :math:`(B, 1, H, W)`
        - normals: :math:`(B, 3, H, W)` or None
        - output: :math:`(B, 1, H, W)`

    Example:
        >>> from torch_hdao import scenes
        >>> scene = scenes.render(64, 64, seed=1)
        >>> HDAO(rings=2, near=scene.near, far=scene.far)(scene.depth, scene.normals).shape
        torch.Size([1, 1, 64, 64])
    """

    def __init__(
        self,
        *,
        near: float | torch.Tensor = 0.1,
        far: float | torch.Tensor = 1000.0,
        rings: int = 4,
        reject_radius: float = 0.43,
        accept_radius: float = 0.00312,
        intensity: float = 2.14,
        normal_scale: float = 0.3,
        accept_angle: float = 0.98,
        use_normals: bool | None = None,
        normal_rejection: bool | None = None,
        kernel_scale: tuple[float, float] | None = None,
        convention: str = "d3d",
        engine: str = "auto",
        skip: bool = True,
        precision: str = "exact",
    ) -> None:
        super().__init__()
        self.options: dict[str, Any] = dict(
            near=near, far=far, rings=rings, reject_radius=reject_radius,
            accept_radius=accept_radius, intensity=intensity, normal_scale=normal_scale,
            accept_angle=accept_angle, use_normals=use_normals, normal_rejection=normal_rejection,
            kernel_scale=kernel_scale, convention=convention, engine=engine, skip=skip, precision=precision,
        )
        # Fail at construction rather than at the first call (near/far tensors are checked per call).
        _check_hdao_options(self.options)
        if not isinstance(near, torch.Tensor) and not isinstance(far, torch.Tensor):
            check_near_far(near, far, 1, torch.empty(0))

    @property
    def uses_normals(self) -> bool | None:
        """Whether forward reads normals: True, False, or None (whenever they are passed)."""
        u, r = self.options["use_normals"], self.options["normal_rejection"]
        if u is None and r is None:
            return None
        return bool(u) or bool(r)

    def forward(self, depth: torch.Tensor, normals: torch.Tensor | None = None) -> torch.Tensor:
        return hdao(depth, normals=normals, **self.options)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.options.items() if not isinstance(v, torch.Tensor))
