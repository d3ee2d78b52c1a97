"""The Triton kernels under Triton's CPU interpreter (TRITON_INTERPRET=1): no GPU needed.

Checks the kernels' logic (addressing, tile skipping, weights) against the torch engines on every
CI run; speed and the real compiler are checked on CUDA by tests/test_gpu.py.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("triton", reason="Triton is in the dev extra; without it the CUDA kernels cannot be checked")

SCRIPT = textwrap.dedent('''
    import sys
    sys.path.insert(0, "tests")
    import torch
    from torch_hdao import hdao_engines as E, scenes
    from torch_hdao.depth import camera_z
    from torch_hdao.pattern import valley_pairs, default_kernel_scale
    from torch_hdao.pcf import tap_weights
    from torch_hdao.triton_kernels import valley_units_triton, pcf_triton
    from reference import pcf_reference

    s = scenes.render(40, 70, seed=2)
    z = camera_z(s.depth, s.near, s.far, dtype=torch.float32)[:, 0]
    zn = z + s.normals[:, 2] * torch.tensor(0.3)
    acc, rej = torch.tensor(0.00312), torch.tensor(0.43)
    for rings, srcs, scale in [(1, [z], (1.0, 1.0)), (4, [z, zn], default_kernel_scale(40, 70)), (4, [z], (1.7, 0.6))]:
        pairs = valley_pairs(rings, scale)
        r = pairs.reach
        full = E.valley_units_shift([E.pad_edge(t, r, r, r, r) for t in srcs], pairs, r, acc, rej)
        assert torch.equal(valley_units_triton(srcs, pairs, acc, rej, None, E.TILE_SIZE), full)
        active = E.active_tiles(srcs, None, r, acc, rej, E.TILE_SIZE)
        tiled = E.valley_units_tiled(E.valley_units_shift, srcs, active, pairs, r, acc, rej)
        assert torch.equal(valley_units_triton(srcs, pairs, acc, rej, active, E.TILE_SIZE), tiled)
        assert full.sum() > 0
    g = torch.Generator().manual_seed(0)
    for size, kernel in [(2, "uniform"), (5, "gaussian")]:
        sm = torch.rand(2, 1, 20, 24, generator=g)
        uvz = torch.rand(2, 3, 7, 9, generator=g) * 1.2 - 0.1
        W = tap_weights(size, kernel)
        half = (size - 2) / 2

        def base(t, e):
            st = t.double() * e - 0.5 - half
            b = torch.floor(st)
            return b.long().reshape(-1).contiguous(), (st - b).float().reshape(-1).contiguous()

        bx, fx = base(uvz[:, 0], 24)
        by, fy = base(uvz[:, 1], 20)
        boff = (torch.arange(2) * 480).view(2, 1, 1).expand(2, 7, 9).reshape(-1).contiguous()
        todo = torch.ones(2 * 63, dtype=torch.int8)
        got = pcf_triton(sm.reshape(-1).contiguous(), boff, bx, by, fx, fy, uvz[:, 2].reshape(-1).contiguous(), todo,
                         W, 20, 24, 1.0 / sum(map(sum, W)))
        want = pcf_reference(sm.double(), uvz.double(), size, torch.tensor(W, dtype=torch.float64))
        assert float((got.view(2, 1, 7, 9).double() - want).abs().max()) < 1e-6
    print("ok")
''')


def test_kernels_under_the_interpreter():
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "TRITON_INTERPRET": "1"}
    r = subprocess.run([sys.executable, "-c", SCRIPT], cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout[-2000:] + r.stderr[-4000:]
