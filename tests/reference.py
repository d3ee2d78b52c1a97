"""Independent float64 references, written from shared/spec/*.md without the library's code.

They use the spec's own formulas (``Q n / (Q - d)``), clamped index arithmetic instead of padding,
float weights straight from the table, and a plain loop over the pattern.
"""

from __future__ import annotations

import math

import torch

# HDAO.md, "Ring pattern" and weights, copied from the spec table.
PATTERN = [(1, -1), (0, 1),
           (0, 3), (2, 1), (3, -1), (1, -3),
           (1, -5), (3, -3), (5, -1), (4, 1), (2, 3), (0, 5),
           (0, 7), (2, 5), (4, 3), (6, 1), (7, -1), (5, -3), (3, -5), (1, -7)]
COUNTS = [2, 6, 12, 20]
WEIGHTS_TEXT = """
1.00000 0.50000 0.44721 0.70711 | 0.50000 0.44721 0.70711 1.00000
0.30000 0.29104 0.37947 0.40000 | 0.42426 0.33282 0.37947 0.53666 | 0.40000 0.30000 0.29104 0.37947 | 0.53666 0.42426 0.33282 0.37947
0.31530 0.29069 0.24140 0.25495 | 0.36056 0.29069 0.26000 0.30641 | 0.26000 0.21667 0.21372 0.25495 | 0.29069 0.24140 0.25495 0.31530 | 0.29069 0.26000 0.30641 0.36056 | 0.21667 0.21372 0.25495 0.26000
0.17500 0.17365 0.19799 0.20000 | 0.22136 0.20870 0.24010 0.25997 | 0.24749 0.21864 0.24010 0.28000 | 0.22136 0.19230 0.19799 0.23016 | 0.20000 0.17500 0.17365 0.19799 | 0.25997 0.22136 0.20870 0.24010 | 0.28000 0.24749 0.21864 0.24010 | 0.23016 0.22136 0.19230 0.19799
"""
WEIGHTS = [[float(v) for v in grp.split()] for line in WEIGHTS_TEXT.strip().splitlines() for grp in line.split("|")]
TOTALS = [5.30864, 11.39610, 17.92677, 24.93639]
# Gather components as (dx, dy) from the quad's top-left texel: x, y, z, w.
COMP = {"x": (0, 1), "y": (1, 1), "z": (1, 0), "w": (0, 0)}
TWIN = {"x": "z", "y": "w", "z": "x", "w": "y"}
REJECT_OFFSETS = [(1, 8), (8, -1), (5, 4), (4, -4)]


def camera_z_spec(d: torch.Tensor, near: float, far: float) -> torch.Tensor:
    q = far / (far - near)
    return q * near / (q - d)


def _loader(img: torch.Tensor):
    """img (B, H, W): returns load(dx, dy) giving img at (x + dx, y + dy), clamped to the edge."""
    b, h, w = img.shape
    ys = torch.arange(h).view(h, 1)
    xs = torch.arange(w).view(1, w)

    def load(dx: int, dy: int) -> torch.Tensor:
        yy = (ys + dy).clamp(0, h - 1).expand(h, w)
        xx = (xs + dx).clamp(0, w - 1).expand(h, w)
        return img[:, yy, xx]

    return load


def hdao_reference(depth: torch.Tensor, normals: torch.Tensor | None = None, *, near=0.1, far=1000.0,
                   rings=4, reject_radius=0.43, accept_radius=0.00312, intensity=2.14,
                   normal_scale=0.3, accept_angle=0.98, use_normals=None, normal_rejection=None,
                   kernel_scale=None, linear=False) -> torch.Tensor:
    """HDAO.md in float64, straight from the text. depth (B, 1, H, W) D3D NDC (or linear Z)."""
    d = depth.double()[:, 0]
    b, h, w = d.shape
    z = d if linear else camera_z_spec(d, near, far)
    use_normals = normals is not None if use_normals is None else use_normals
    normal_rejection = normals is not None if normal_rejection is None else normal_rejection
    sx, sy = (w / 1024, h / 768) if kernel_scale is None else kernel_scale
    acc, rej = accept_radius, reject_radius
    loads = [(_loader(z), z)]
    if use_normals:
        zn = z + normals.double()[:, 2] * normal_scale
        loads.append((_loader(zn), zn))
    f = torch.ones_like(z)
    if normal_rejection:
        nl = [_loader(normals.double()[:, i]) for i in range(3)]
        s = torch.zeros_like(z)
        for px, py in REJECT_OFFSETS:
            mx, my = -(px + 1), -(py + 1)
            dot = sum(nl[i](px, py) * nl[i](mx, my) for i in range(3))
            s = s + torch.where(dot > accept_angle, torch.zeros_like(dot), 1 - dot.abs() * 0.25)
        f = 0.5 + s * 0.25
    occ = torch.zeros_like(z)
    for g in range(COUNTS[rings - 1]):
        ox, oy = sx * PATTERN[g][0], sy * PATTERN[g][1]
        mtl = (math.floor(ox + 0.5), math.floor(oy + 0.5))
        ttl = (math.floor(-ox - 0.5), math.floor(-oy - 0.5))
        for ci, comp in enumerate("xyzw"):
            m = (mtl[0] + COMP[comp][0], mtl[1] + COMP[comp][1])
            t = (ttl[0] + COMP[TWIN[comp]][0], ttl[1] + COMP[TWIN[comp]][1])
            for load, img in loads:
                c = img
                a, bb = load(*m), load(*t)
                valley = (acc < c - a) & (c - a < rej) & (acc < c - bb) & (c - bb < rej)
                occ = occ + WEIGHTS[g][ci] * valley.double() * f
    k = 3 if use_normals else 2
    occ = occ / (k * TOTALS[rings - 1])
    occ = occ * intensity
    ao = 1 - occ.clamp(0, 1)
    if normal_rejection:
        ao = torch.where(f > 0.5, ao, torch.ones_like(ao))
    return ao[:, None]


def pcf_reference(shadow_map: torch.Tensor, uvz: torch.Tensor, size: int, weights: torch.Tensor,
                  depth_bias: float = 0.0, plane_bias: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """PCF.md's reference filter in float64: (N-1)^2 bilinear taps at integer texel offsets
    k - (N-2)/2, each a clamp-addressed 2x2 comparison blended by its own bilinear fractions.
    ``plane_bias=(bu, bv)``: texel (x, y) compares against z - bias + du * bu + dv * bv, with
    (du, dv) its centre's uv offset from the receiver."""
    sm = shadow_map.double()[:, 0]
    b, hs, ws = sm.shape
    u, v, z = (uvz.double()[:, i] for i in range(3))
    px, py = u * ws, v * hs
    zb = z - depth_bias
    bidx = torch.arange(b).view(b, 1, 1).expand_as(u)

    def texel(ix, iy):
        return sm[bidx, iy.clamp(0, hs - 1), ix.clamp(0, ws - 1)]

    def lit(ix, iy):
        zc = zb
        if plane_bias is not None:
            zc = zb + ((ix + 0.5) / ws - u) * plane_bias[0] + ((iy + 0.5) / hs - v) * plane_bias[1]
        return (zc <= texel(ix, iy)).double()

    acc = torch.zeros_like(u)
    for j in range(size - 1):
        for i in range(size - 1):
            qx = px + (i - (size - 2) / 2)
            qy = py + (j - (size - 2) / 2)
            tlx, tly = torch.floor(qx - 0.5), torch.floor(qy - 0.5)
            fx, fy = qx - 0.5 - tlx, qy - 0.5 - tly
            tlx, tly = tlx.long(), tly.long()
            tap = ((1 - fx) * (1 - fy) * lit(tlx, tly) + fx * (1 - fy) * lit(tlx + 1, tly)
                   + (1 - fx) * fy * lit(tlx, tly + 1) + fx * fy * lit(tlx + 1, tly + 1))
            acc = acc + float(weights[j, i]) * tap
    return (acc / float(weights.sum()))[:, None]


def gaussian_taps(size: int, sigma: float | None = None) -> torch.Tensor:
    sigma = (size - 1) / 4 if sigma is None else sigma
    off = torch.arange(size - 1, dtype=torch.float64) - (size - 2) / 2
    x, y = torch.meshgrid(off, off, indexing="xy")
    return torch.exp(-(x**2 + y**2) / (2 * sigma**2))


def receiver_plane_slopes(uvz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """PCF.md's bias_uv from forward screen-space differences (last row/column repeat)."""
    d = uvz.double()
    dX = torch.cat([d[..., 1:] - d[..., :-1], d[..., -1:] - d[..., -2:-1]], -1)
    dY = torch.cat([d[..., 1:, :] - d[..., :-1, :], d[..., -1:, :] - d[..., -2:-1, :]], -2)
    x, y, z = 0, 1, 2
    den = dX[:, x] * dY[:, y] - dX[:, y] * dY[:, x]
    bu = (dY[:, y] * dX[:, z] - dX[:, y] * dY[:, z]) / den
    bv = (dX[:, x] * dY[:, z] - dY[:, x] * dX[:, z]) / den
    return bu, bv
