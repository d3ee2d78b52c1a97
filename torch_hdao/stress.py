"""Numerical stress test: how often rounding changes a decision, across depth ranges and dtypes.

    python -m torch_hdao.stress --out out/stress          # writes stress.md and stress.json

For far/near from 1e1 to 1e7, the four depth conventions and float16 / bfloat16 / float32 /
float64 inputs, on the built-in scene's depth buffer stored in that convention and dtype:

- ``valley_flip_rate``: the fraction of HDAO valley decisions (every pair of every pixel, depth
  test, ring 4) that differ from a float64 evaluation of the same, exactly representable input;
- ``pcf_flip_rate``: the fraction of PCF depth comparisons (``z - bias <= texel``, receivers at
  texel centres, so each output is one comparison) that differ from float64 on the same values;
- ``camera_z_rel_err`` and ``spec_formula_rel_err``: the largest relative error of
  :func:`torch_hdao.camera_z` on that input against float64, and of the spec's ``Q n / (Q - d)``
  evaluated in the same precision, over depths across the whole range;
- ``non_finite``: whether any HDAO or PCF output, on that input and on the same input with NaN,
  +-Inf and out-of-range values planted in it, is NaN or infinite.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from . import scenes
from .depth import CONVENTIONS, camera_z, depth_buffer, working_dtype
from .hdao import hdao
from .pattern import default_kernel_scale, valley_pairs
from .pcf import pcf

RATIOS = (1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7)
DTYPES = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


def valley_decisions(z: torch.Tensor, accept: float = 0.00312, reject: float = 0.43, rings: int = 4) -> torch.Tensor:
    """Every valley decision of the depth test, (pairs, B, H, W) bool, in z's precision."""
    b, h, w = z.shape
    pairs = valley_pairs(rings, default_kernel_scale(h, w))
    r = pairs.reach
    pad = torch.nn.functional.pad(z[:, None], (r, r, r, r), mode="replicate")[:, 0]
    centre = pad[:, r : r + h, r : r + w]
    out = []
    for (mx, my), (tx, ty) in zip(pairs.main, pairs.twin):
        a = centre - pad[:, r + my : r + my + h, r + mx : r + mx + w]
        c = centre - pad[:, r + ty : r + ty + h, r + tx : r + tx + w]
        out.append((accept < a) & (a < reject) & (accept < c) & (c < reject))
    return torch.stack(out)


def _spec_camera_z(d: torch.Tensor, near: float, far: float, convention: str, work: torch.dtype) -> torch.Tensor:
    """The spec's ``Q n / (Q - d)`` in ``work`` precision, after mapping to Direct3D depth."""
    d = d.to(work)
    if convention == "reversed":
        d = 1 - d
    elif convention == "opengl":
        d = (d + 1) * 0.5
    elif convention == "linear":
        return d
    q = far / (far - near)
    return q * near / (q - d)


def _plant(depth: torch.Tensor) -> torch.Tensor:
    """The same buffer with NaN, +-Inf and out-of-range values planted at a few pixels."""
    bad = depth.clone()
    flat = bad.view(-1)
    n = flat.numel()
    for k, v in enumerate([math.nan, math.inf, -math.inf, 2.0, -1.0, 1e30]):
        flat[(k * 7919) % n] = v
    return bad


def run(height: int = 96, width: int = 128, near: float = 0.1) -> list[dict]:
    scene = scenes.render(height, width, seed=0, near=near, far=near * RATIOS[-1], dtype=torch.float64)
    hit = scene.hit
    records = []
    g = torch.Generator().manual_seed(0)
    smap = torch.rand(1, 1, 64, 64, generator=g, dtype=torch.float64)
    centres = (torch.arange(64, dtype=torch.float64) + 0.5) / 64
    vv, uu = torch.meshgrid(centres, centres, indexing="ij")
    zr = torch.rand(1, 1, 64, 64, generator=g, dtype=torch.float64)
    for ratio in RATIOS:
        far = near * ratio
        # The scene's geometry within this far plane; the sky at the far plane.
        z_true = torch.where(hit, scene.camera_z.clamp(max=far), torch.full_like(scene.camera_z, far))
        # Relative noise of 1e-3 puts many differences near the accept radius, where rounding decides.
        z_true = (z_true * (1 + 1e-3 * torch.rand(z_true.shape, generator=g, dtype=torch.float64))).clamp(near, far)
        sweep = near * ratio ** torch.linspace(0, 1, 4001, dtype=torch.float64).view(1, 1, 1, -1)
        for convention in CONVENTIONS:
            buffer64 = depth_buffer(z_true, near, far, convention)
            sweep64 = depth_buffer(sweep, near, far, convention)
            for dtype in DTYPES:
                rec = dict(far_over_near=ratio, near=near, far=far, convention=convention, dtype=str(dtype).replace("torch.", ""))
                buf = buffer64.to(dtype)
                exact_in = buf.double()
                work = working_dtype(dtype)
                z_work = camera_z(buf, near, far, convention, dtype=work)[:, 0]
                z_ref = camera_z(exact_in, near, far, convention)[:, 0]
                finite = torch.isfinite(z_ref)
                dec = valley_decisions(torch.where(finite, z_work, torch.zeros_like(z_work)))
                ref = valley_decisions(torch.where(finite, z_ref, torch.zeros_like(z_ref)))
                rec["valley_decisions"] = int(ref.numel())
                rec["valley_flip_rate"] = float((dec != ref).double().mean())
                # camera_z accuracy across the whole range (values representable in dtype).
                sd = sweep64.to(dtype)
                want = camera_z(sd.double(), near, far, convention)
                ok = torch.isfinite(want) & (want > 0)
                got = camera_z(sd, near, far, convention, dtype=work).double()
                spec = _spec_camera_z(sd, near, far, convention, work).double()
                rel = ((got - want).abs() / want.abs())[ok]
                rel_spec = ((spec - want).abs() / want.abs())[ok]
                rec["camera_z_rel_err"] = float(rel.max()) if rel.numel() else 0.0
                rec["spec_formula_rel_err"] = float(torch.nan_to_num(rel_spec, nan=math.inf).max()) if rel_spec.numel() else 0.0
                # PCF comparisons: light-space NDC depth stored in this dtype; receivers at texel centres.
                sm = depth_buffer(near + (far - near) * smap, near, far, "d3d" if convention == "linear" else convention).to(dtype)
                zq = depth_buffer(near + (far - near) * zr, near, far, "d3d" if convention == "linear" else convention).to(dtype)
                uvz = torch.cat([uu[None, None].to(dtype), vv[None, None].to(dtype), zq], 1)
                bias = 1e-4
                got_v = pcf(sm, uvz, size=2, depth_bias=bias, skip=False)
                ref_v = pcf(sm.double(), uvz.double(), size=2, depth_bias=bias, skip=False)
                rec["pcf_comparisons"] = int(ref_v.numel())
                rec["pcf_flip_rate"] = float((got_v.double() != ref_v).double().mean())
                # Non-finite outputs, on the clean buffer and with bad values planted.
                outs = [hdao(buf, near=near, far=far, convention=convention, rings=2),
                        hdao(_plant(buf), near=near, far=far, convention=convention, rings=2),
                        hdao(_plant(buf), normals=_plant(scene.normals.to(dtype)), near=near, far=far, convention=convention, rings=2),
                        pcf(_plant(sm), _plant(uvz), size=4), got_v]
                rec["non_finite"] = any(not bool(torch.isfinite(o).all()) for o in outs)
                records.append(rec)
    return records


def write(records: list[dict], out: Path, command: str) -> str:
    out.mkdir(parents=True, exist_ok=True)
    (out / "stress.json").write_text(json.dumps(records, indent=1))
    lines = [f"`{command}` on {time.strftime('%Y-%m-%d')}, torch {torch.__version__}", "",
             "| far/near | convention | dtype | valley flips | PCF flips | camera_z rel err | spec formula rel err | non-finite |",
             "|---|---|---|---|---|---|---|---|"]
    for r in records:
        lines.append(f"| {r['far_over_near']:.0e} | {r['convention']} | {r['dtype']} | {r['valley_flip_rate']:.2e} | "
                     f"{r['pcf_flip_rate']:.2e} | {r['camera_z_rel_err']:.2e} | {r['spec_formula_rel_err']:.2e} | "
                     f"{'yes' if r['non_finite'] else 'no'} |")
    table = "\n".join(lines) + "\n"
    (out / "stress.md").write_text(table)
    return table


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m torch_hdao.stress", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/stress"))
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=128)
    args = p.parse_args(argv)
    t0 = time.time()
    records = run(args.height, args.width)
    cmd = "python -m torch_hdao.stress " + " ".join(argv if argv is not None else __import__("sys").argv[1:])
    print(write(records, args.out, cmd))
    print(f"{len(records)} rows in {time.time() - t0:.1f} s -> {args.out}/stress.md, stress.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
