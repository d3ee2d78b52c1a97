"""The AO of ``hdao(precision="reduced")`` from the reduced test's definition
(:mod:`torch_hdao.reduced`) and ``hdao``'s float32 epilogue, on the CPU: what the Triton kernel's
packed form must equal bit for bit (tests/test_reduced.py under the interpreter, tests/test_gpu.py
on CUDA)."""

import torch

from torch_hdao import camera_z
from torch_hdao import reduced as R
from torch_hdao.hdao_engines import pad_edge, rejection_factor
from torch_hdao.pattern import default_kernel_scale, valley_pairs


def hdao_reduced_reference(depth, normals=None, *, near=0.1, far=1000.0, rings=4, kernel_scale=None,
                           convention="d3d", use_normals=None, normal_rejection=None, reject_radius=0.43,
                           accept_radius=0.00312, intensity=2.14, normal_scale=0.3, accept_angle=0.98):
    depth = depth.cpu()
    normals = None if normals is None else normals.cpu()
    use_normals = normals is not None if use_normals is None else use_normals
    normal_rejection = normals is not None if normal_rejection is None else normal_rejection
    f32 = lambda v: torch.tensor(v, dtype=torch.float32)  # noqa: E731
    z = camera_z(depth, near, far, convention, dtype=torch.float32)[:, 0]
    h, w = z.shape[-2:]
    pairs = valley_pairs(rings, default_kernel_scale(h, w) if kernel_scale is None else tuple(kernel_scale))
    r = pairs.reach
    acc, rej = float(f32(accept_radius)), float(f32(reject_radius))
    sources = [z] + ([z + normals[:, 2].float() * f32(normal_scale)] if use_normals else [])
    units = R.valley_units_reduced([pad_edge(s, r, r, r, r) for s in sources], pairs, r, acc, rej,
                                   R.step_log2(acc, rej))
    factor = rejection_factor(normals.float(), f32(accept_angle)) if normal_rejection else None
    if factor is not None:
        units = units * factor
    norm = f32(float((3 if use_normals else 2) * pairs.total_units))
    ao = 1.0 - (units / norm * f32(intensity)).clamp(0.0, 1.0)
    if factor is not None:
        ao = torch.where(factor > 0.5, ao, 1.0)
    return ao[:, None].to(depth.dtype)
