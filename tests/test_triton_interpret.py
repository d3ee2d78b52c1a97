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
    from torch_hdao import scenes
    from torch_hdao.pcf import tap_weights
    from torch_hdao.triton_kernels import pcf_triton
    from reference import pcf_reference

    from torch_hdao import hdao
    s = scenes.render(40, 70, seed=2)
    g = torch.Generator().manual_seed(1)
    noisy = (s.depth + 1e-4 * torch.rand(s.depth.shape, generator=g)).clamp(0, 1)
    flat_top = noisy.clone()
    flat_top[..., :32, :] = 0.5  # a tile row with no valley, so skipping has something to skip
    cases = [
        dict(depth=noisy, rings=1),
        dict(depth=flat_top, normals=s.normals, rings=4),
        dict(depth=noisy, rings=4, kernel_scale=(1.7, 0.6)),
        dict(depth=noisy, normals=s.normals, rings=2, use_normals=False),
        dict(depth=(1 - noisy).half(), rings=3, convention="reversed"),
        dict(depth=torch.cat([noisy, flat_top]), normals=torch.cat([s.normals] * 2), rings=4,
             near=torch.tensor([0.1, 0.5]), far=torch.tensor([100.0, 80.0]), convention="opengl"),
    ]
    for case in cases:
        opts = dict(near=s.near, far=s.far) | case
        want = hdao(**opts, engine="shift", skip=False)
        assert (want < 1).any()
        for skip in (True, False):
            got, stats = hdao(**opts, engine="triton", skip=skip, return_stats=True)
            assert got.dtype == want.dtype and torch.equal(got, want), (case.get("rings"), skip)
            if not skip:
                assert stats.tiles_computed == stats.tiles_total
    _, stats = hdao(flat_top, near=s.near, far=s.far, engine="triton", return_stats=True)
    assert stats.tiles_computed < stats.tiles_total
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
