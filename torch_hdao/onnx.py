"""ONNX export of the operators, and an onnxruntime cross-check.

    >>> import torch_hdao, torch_hdao.onnx
    >>> path = torch_hdao.onnx.export_onnx(torch_hdao.HDAO(rings=2), "hdao.onnx")   # doctest: +SKIP
    >>> report = torch_hdao.onnx.check_onnx(path, torch_hdao.HDAO(rings=2))         # doctest: +SKIP

Every graph has dynamic batch, height and width (and the shadow map's size for PCF); the module's
settings are baked in as constants. What does not export, and why:

- HDAO ``engine="unfold"`` or ``"shift"`` with ``kernel_scale=None``: their texel offsets depend on
  the image size and would be frozen at the tracing size; they raise. ``engine="auto"`` exports the
  ``"index"`` engine in that case (offsets computed in the graph), and ``"shift"`` with a fixed
  kernel scale. ``engine="triton"`` / ``method="triton"`` (CUDA kernels) do not export and say so.
- Skipping (tiles, receivers) is data-dependent and is not part of a graph: exported graphs compute
  everything, which gives the same output.
- PCF with ``depth_bias != 0`` in float32 compares in float64 inside the graph (ONNX has no
  ``nextafter``), which gives the same, exact decisions.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import torch
from torch import nn

from . import scenes
from .hdao import HDAO
from .pcf import PCF

__all__ = ["export_onnx", "check_onnx", "OnnxReport"]


class _HDAODepth(nn.Module):
    def __init__(self, module: HDAO) -> None:
        super().__init__()
        self.module = module

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        return self.module(depth)


class _HDAODepthNormals(_HDAODepth):
    def forward(self, depth: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        return self.module(depth, normals)


def _hdao_uses_normals(module: HDAO, with_normals: bool | None) -> bool:
    if with_normals is not None:
        return with_normals
    return bool(module.uses_normals)


def _default_inputs(module: nn.Module, with_normals: bool, dtype: torch.dtype = torch.float32,
                    batch: int = 2, h: int = 48, w: int = 64, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Example inputs for tracing or checking: the built-in scene (with a little noise)."""
    g = torch.Generator().manual_seed(seed)
    if isinstance(module, HDAO):
        s = scenes.render(h, w, seed=seed, batch=batch, near=_plane(module, "near", 0.1),
                          far=_plane(module, "far", 1000.0), dtype=torch.float64)
        depth = (s.depth + 1e-7 * torch.rand(s.depth.shape, generator=g, dtype=torch.float64)).clamp(0, 1)
        if module.options["convention"] == "linear":
            depth = s.camera_z
        elif module.options["convention"] == "reversed":
            depth = 1 - depth
        elif module.options["convention"] == "opengl":
            depth = 2 * depth - 1
        return (depth.to(dtype), s.normals.to(dtype)) if with_normals else (depth.to(dtype),)
    hs, ws = h + 7, w - 5
    sm = torch.rand(batch, 1, hs, ws, generator=g, dtype=torch.float64)
    uv = torch.rand(batch, 2, h, w, generator=g, dtype=torch.float64) * 1.4 - 0.2
    z = 0.1 + 0.8 * torch.rand(batch, 1, h, w, generator=g, dtype=torch.float64)
    return sm.to(dtype), torch.cat([uv, z], 1).to(dtype)


def _plane(module: HDAO, name: str, default: float) -> float:
    v = module.options.get(name, default)
    return float(v.reshape(-1)[0]) if isinstance(v, torch.Tensor) else float(v)


def export_onnx(module: nn.Module, path: str | Path, *, example_inputs: tuple[torch.Tensor, ...] | None = None,
                opset: int | None = None, with_normals: bool | None = None) -> Path:
    """Export an :class:`~torch_hdao.HDAO` or :class:`~torch_hdao.PCF` module to ONNX.

    Uses ``torch.onnx.export(..., dynamo=True)`` with dynamic batch, height and width (and the
    shadow map's height and width for PCF).

    Args:
        module: the module; its settings become constants of the graph.
        path: where to write the ``.onnx`` file.
        example_inputs: inputs to trace with; None uses the built-in scene (HDAO) or random data
            (PCF), float32, batch 2.
        opset: ONNX opset; None lets the exporter choose.
        with_normals: HDAO only: whether the graph takes ``normals``. None means the module's
            ``use_normals`` / ``normal_rejection`` settings (False when both are None).

    Returns:
        The path written.

    Raises:
        TypeError: for a module that is not HDAO or PCF.
        RuntimeError: when the exporter fails (the exporter's message is attached).

    Inputs and outputs of the graph: ``depth`` [, ``normals``] -> ``ao`` for HDAO; ``shadow_map``,
    ``uvz`` -> ``visibility`` for PCF.
    """
    path = Path(path)
    batch = torch.export.Dim("batch", min=1)
    height, width = torch.export.Dim("height", min=1), torch.export.Dim("width", min=1)
    if isinstance(module, HDAO):
        normals = _hdao_uses_normals(module, with_normals)
        wrapper: nn.Module = _HDAODepthNormals(module) if normals else _HDAODepth(module)
        names = ["depth", "normals"] if normals else ["depth"]
        output = "ao"
        image = {0: batch, 2: height, 3: width}
        dynamic = (image, image) if normals else (image,)
        inputs = example_inputs if example_inputs is not None else _default_inputs(module, normals)
    elif isinstance(module, PCF):
        wrapper = module
        names, output = ["shadow_map", "uvz"], "visibility"
        map_h, map_w = torch.export.Dim("map_height", min=1), torch.export.Dim("map_width", min=1)
        dynamic = ({0: batch, 2: map_h, 3: map_w}, {0: batch, 2: height, 3: width})
        inputs = example_inputs if example_inputs is not None else _default_inputs(module, False)
    else:
        raise TypeError(f"module must be a torch_hdao.HDAO or torch_hdao.PCF, got {type(module).__name__}")
    if len(inputs) != len(names):
        raise ValueError(f"example_inputs must hold {len(names)} tensors ({', '.join(names)}), got {len(inputs)}")
    wrapper.eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            program = torch.onnx.export(wrapper, tuple(inputs), dynamo=True, input_names=names,
                                        output_names=[output], dynamic_shapes=dynamic, opset_version=opset,
                                        verbose=False)
        except Exception as exc:  # the exporter raises many kinds; say which module failed
            raise RuntimeError(f"ONNX export of {type(module).__name__}({module.extra_repr()}) failed: {exc}") from exc
    path.parent.mkdir(parents=True, exist_ok=True)
    program.save(str(path))
    return path


class OnnxReport(dict):
    """``check_onnx``'s report: ``{"nodes": int, "opset": int, "cases": [...]}``; each case has
    ``name``, ``shapes``, ``max_abs_error``, ``differing_fraction`` and ``ort_ms``."""

    def __str__(self) -> str:
        lines = [f"{self['path']}: {self['nodes']} nodes, opset {self['opset']}"]
        for c in self["cases"]:
            lines.append(f"  {c['name']:28s} {str(c['shapes']):40s} max |err| {c['max_abs_error']:.3g}  "
                         f"differing {c['differing_fraction']:.4%}  ort {c['ort_ms']:.2f} ms")
        return "\n".join(lines)


def check_onnx(path: str | Path, module: nn.Module, *, inputs: list[tuple[torch.Tensor, ...]] | None = None,
               atol: float | None = None, max_differing: float | None = None, dtype: torch.dtype = torch.float32,
               repeats: int = 3) -> OnnxReport:
    """Run an exported graph in onnxruntime (CPU) and compare it with the torch module.

    The default cases are fresh random inputs and the built-in scene at shapes other than the
    tracing ones: batch 1 and 3, odd and non-square sizes.

    Args:
        path: the ``.onnx`` file from :func:`export_onnx`.
        module: the module it was exported from.
        inputs: cases as tuples of tensors in the graph's input order; None for the defaults.
        atol: a value counts as differing when off by more than this (default 1e-5).
        max_differing: the fraction of differing values allowed. HDAO default 1e-3: a threshold
            comparison may flip under another runtime's rounding; PCF default 0 (PCF tolerates
            ``atol`` everywhere).
        dtype: dtype of the default cases.
        repeats: onnxruntime calls timed per case (the median is reported).

    Returns:
        An :class:`OnnxReport`.

    Raises:
        AssertionError: naming the case and by how much, when a case is over tolerance.
    """
    import numpy as np
    import onnx
    import onnxruntime as ort

    path = Path(path)
    model = onnx.load(str(path))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    is_hdao = isinstance(module, HDAO)
    atol = 1e-5 if atol is None else atol
    max_differing = (1e-3 if is_hdao else 0.0) if max_differing is None else max_differing
    if inputs is None:
        with_normals = "normals" in names
        inputs = []
        for i, (batch, h, w) in enumerate([(1, 37, 53), (3, 50, 31), (1, 64, 96)]):
            case = _default_inputs(module, with_normals, dtype, batch, h, w, seed=100 + i)
            inputs.append(case)
        if is_hdao:  # fresh random depth: smooth bumps, with and without noise
            g = torch.Generator().manual_seed(int(time.time_ns() % 2**31))
            z = 2 + torch.nn.functional.interpolate(torch.rand(2, 1, 6, 9, generator=g, dtype=torch.float64), size=(41, 67), mode="bicubic", align_corners=False)
            z = z + 0.002 * torch.rand(z.shape, generator=g, dtype=torch.float64)
            q = _plane(module, "far", 1000.0) / (_plane(module, "far", 1000.0) - _plane(module, "near", 0.1))
            d = q * (1 - _plane(module, "near", 0.1) / z)
            n = torch.nn.functional.normalize(torch.randn(2, 3, 41, 67, generator=g, dtype=torch.float64), dim=1)
            if module.options["convention"] == "d3d":
                inputs.append((d.to(dtype), n.to(dtype)) if with_normals else (d.to(dtype),))
    report = OnnxReport(path=str(path), nodes=len(model.graph.node),
                        opset=max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), default=0),
                        cases=[])
    for k, case in enumerate(inputs):
        feed = {name: t.detach().cpu().numpy() for name, t in zip(names, case)}
        got = session.run(None, feed)[0]
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            session.run(None, feed)
            times.append((time.perf_counter() - t0) * 1e3)
        with torch.no_grad():
            want = module(*case).detach().cpu().numpy()
        if got.shape != want.shape:
            raise AssertionError(f"case {k}: onnxruntime returned shape {got.shape}, torch {want.shape}")
        err = np.abs(got.astype(np.float64) - want.astype(np.float64))
        finite = np.isfinite(got) == np.isfinite(want)
        differing = float(((err > atol) | ~finite).mean()) if err.size else 0.0
        name = f"case {k} ({'scene' if k < 3 else 'random'})"
        report["cases"].append(dict(name=name, shapes=[list(t.shape) for t in case],
                                    max_abs_error=float(np.nanmax(err)) if err.size else 0.0,
                                    differing_fraction=differing, ort_ms=sorted(times)[len(times) // 2]))
        if differing > max_differing:
            raise AssertionError(
                f"{name} with shapes {[list(t.shape) for t in case]}: {differing:.4%} of outputs differ from "
                f"torch by more than {atol} (allowed {max_differing:.4%}); max abs error {float(np.nanmax(err)):.3g}"
            )
    return report
