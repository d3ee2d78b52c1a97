"""``torch-hdao-export``: export HDAO or PCF to ONNX, optionally cross-checked by onnxruntime.

    torch-hdao-export hdao --rings 4 --normals --out hdao.onnx --check
    torch-hdao-export pcf --size 8 --kernel gaussian --out pcf.onnx --check

Also runnable as ``python export/export_onnx.py ...`` from a checkout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="torch-hdao-export", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="op", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--out", type=Path, required=True, help="where to write the .onnx file")
        sp.add_argument("--opset", type=int, default=None, help="ONNX opset (default: the exporter's)")
        sp.add_argument("--check", action="store_true", help="cross-check with onnxruntime and print the report")

    h = sub.add_parser("hdao", help="HDAO ambient occlusion")
    h.add_argument("--rings", type=int, default=4)
    h.add_argument("--near", type=float, default=0.1)
    h.add_argument("--far", type=float, default=1000.0)
    h.add_argument("--reject-radius", type=float, default=0.43)
    h.add_argument("--accept-radius", type=float, default=0.00312)
    h.add_argument("--intensity", type=float, default=2.14)
    h.add_argument("--normal-scale", type=float, default=0.3)
    h.add_argument("--accept-angle", type=float, default=0.98)
    h.add_argument("--normals", action="store_true", help="take camera-space normals (normal test and early rejection)")
    h.add_argument("--no-normal-rejection", action="store_true", help="with --normals: no early-rejection test")
    h.add_argument("--kernel-scale", type=float, nargs=2, metavar=("SX", "SY"), default=None)
    h.add_argument("--convention", default="d3d", choices=["d3d", "reversed", "opengl", "linear"])
    h.add_argument("--engine", default="auto", choices=["auto", "shift", "index", "unfold"])
    common(h)

    c = sub.add_parser("pcf", help="percentage-closer shadow filtering")
    c.add_argument("--size", type=int, default=8)
    c.add_argument("--kernel", default="uniform", choices=["uniform", "gaussian"])
    c.add_argument("--sigma", type=float, default=None)
    c.add_argument("--weights", type=Path, default=None, help="explicit (N-1, N-1) tap weights, .npy or whitespace text")
    c.add_argument("--depth-bias", type=float, default=0.0)
    c.add_argument("--receiver-plane-bias", action="store_true")
    c.add_argument("--method", default="auto", choices=["auto", "reference", "decomposed", "gather", "fused"])
    common(c)
    return p


def _load_weights(path: Path):
    import numpy as np
    import torch

    arr = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, ndmin=2)
    return torch.as_tensor(arr, dtype=torch.float64)


def build_module(args: argparse.Namespace):
    """The module the command line describes."""
    from . import HDAO, PCF

    if args.op == "hdao":
        return HDAO(rings=args.rings, near=args.near, far=args.far, reject_radius=args.reject_radius,
                    accept_radius=args.accept_radius, intensity=args.intensity, normal_scale=args.normal_scale,
                    accept_angle=args.accept_angle,
                    use_normals=args.normals, normal_rejection=args.normals and not args.no_normal_rejection,
                    kernel_scale=tuple(args.kernel_scale) if args.kernel_scale else None,
                    convention=args.convention, engine=args.engine)
    weights = _load_weights(args.weights) if args.weights is not None else None
    return PCF(size=args.size, kernel=args.kernel, sigma=args.sigma, weights=weights, depth_bias=args.depth_bias,
               receiver_plane_bias=args.receiver_plane_bias, method=args.method)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        from .onnx import check_onnx, export_onnx

        module = build_module(args)
        path = export_onnx(module, args.out, opset=args.opset)
        print(f"wrote {path}")
        if args.check:
            print(check_onnx(path, module))
    except (ValueError, TypeError, RuntimeError, AssertionError, OSError) as exc:
        print(f"torch-hdao-export: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
