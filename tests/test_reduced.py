"""precision="reduced" (issue 7, item 4): the reduced valley test's definition
(torch_hdao.reduced) against the exact test and brute force, and the Triton row kernel's packed
form of it under Triton's CPU interpreter, bit for bit against that definition."""

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_hdao import hdao, scenes
from torch_hdao import reduced as R
from torch_hdao.hdao_engines import pad_edge
from torch_hdao.pattern import valley_pairs

ACC, REJ = float(np.float32(0.00312)), float(np.float32(0.43))


def test_step_is_a_quarter_of_the_accept_radius_or_finer():
    for acc, rej in [(0.00312, 0.43), (0.01, 0.5), (1e-5, 0.1), (0.25, 1.0), (0.0, 0.43), (1e-6, 100.0)]:
        k = R.step_log2(acc, rej)
        assert 2.0**-k <= acc / 4 or acc == 0 or (rej - acc) * 2.0 ** (k + 1) + 2 > R.COUNT_LIMIT
        assert (rej - acc) * 2.0**k + 2 <= R.COUNT_LIMIT
        if acc > 0 and (rej - acc) * 2.0 ** (k + 1) + 2 <= R.COUNT_LIMIT:
            assert 2.0 ** -(k - 1) > acc / 4  # and the coarsest such power of two
    assert R.step_log2(0.00312, 0.43) == 11


def test_thresholds_are_the_float32_tests_crossings():
    g = torch.Generator().manual_seed(5)
    c = torch.cat([torch.rand(2000, generator=g) * 50, -torch.rand(50, generator=g),
                   torch.tensor([0.0, 1e-30, 1e-45, 3e38, math.inf, -math.inf, math.nan])]).float()
    alpha, rho = R.thresholds(c, ACC, REJ)
    acc, rej = np.float32(ACC), np.float32(REJ)
    with np.errstate(all="ignore"):
        for ci, a, r in zip(c.numpy(), alpha.numpy(), rho.numpy()):
            if np.isnan(a):  # no float passes: not even the most negative one
                assert not (ci - np.float32(-3.4028235e38) > acc) or np.isnan(ci)
            else:
                assert ci - a > acc and not (ci - np.nextafter(a, np.float32(np.inf)) > acc)
            if np.isnan(r):
                assert not (ci - np.float32(3.4028235e38) < rej) or np.isnan(ci)
            else:
                assert ci - r < rej and not (ci - np.nextafter(r, np.float32(-np.inf)) < rej)


def test_intervals_hold_exactly_the_steps_of_passing_texels():
    """Brute force over texels one float32 step apart around each threshold: a texel passes
    both tests exactly when rho <= a <= alpha, and its step then lies in [lo, lo + count)."""
    k = R.step_log2(ACC, REJ)
    c = torch.tensor([5.0, 0.7, 123.25, -2.0, 1e-3, 1000.0, 1e6]).float()
    lo, count = R.intervals(c, ACC, REJ, k)
    alpha, rho = R.thresholds(c, ACC, REJ)
    for i in range(len(c)):
        for t in (alpha[i], rho[i]):
            probe = torch.tensor([float(t)], dtype=torch.float32)
            for _ in range(3):
                probe = torch.cat([torch.nextafter(probe[:1], torch.tensor(-math.inf)), probe,
                                   torch.nextafter(probe[-1:], torch.tensor(math.inf))])
            exact = ((c[i] - probe) > ACC) & ((c[i] - probe) < REJ)
            steps = R.quantize(probe, k)
            assert bool(((steps >= lo[i]) & (steps < lo[i] + count[i]))[exact].all())
    # centres beyond 2**31 steps get no interval, even where their thresholds lie below (2**20
    # at k = 11: its alpha, one float32 step down, is 2**20 - 0.125)
    assert R.intervals(torch.tensor([3e6, 2.0**20, 2.0**20 - 0.125]), ACC, REJ, k)[1].tolist()[:2] == [0, 0]
    assert int(R.intervals(torch.tensor([2.0**20 - 0.125]), ACC, REJ, k)[1][0]) > 0


def test_every_exact_valley_stays_and_few_are_added():
    """On the built-in scene: no exact valley lost, and the added ones are rare (the flip rate
    the benchmark reports)."""
    flips = R.scene_flips(scenes.render(96, 160, seed=1), 4, False)
    assert flips["valleys"] > 1000 and flips["lost"] == 0
    assert flips["added"] <= 0.02 * flips["valleys"]


def test_hand_made_groove():
    """A V groove in a wall at Z = 5 (linear depth): the groove's floor is occluded the same in
    both precisions, and the flat wall is not occluded in either."""
    z = torch.full((1, 1, 48, 64), 5.0)
    xs = torch.arange(64).float()
    z[..., :, 28:37] = 5.0 + 0.04 * (4 - (xs[28:37] - 32).abs())  # floor 0.16 behind the wall
    pairs = valley_pairs(4, (1.0, 1.0))
    r = pairs.reach
    sources = [pad_edge(z[:, 0], r, r, r, r)]
    exact = R.valley_flips(sources, pairs, r, ACC, REJ, 11)
    assert exact["valleys"] > 0 and exact["added"] == 0 and exact["lost"] == 0
    units = R.valley_units_reduced(sources, pairs, r, ACC, REJ, 11)
    assert float(units[0, 24, 32]) > 0 and float(units[0, 24, 8]) == 0


def test_wrapped_keys_add_pairs_a_whole_wrap_away():
    """Keys wrap every 2**16 steps (32 units at k = 11): twins 32 units nearer than a
    would-be valley pass the reduced test, as documented; 31 units nearer do not."""
    k = 11
    wrap = 2.0**16 / 2.0**k
    for shift, expect in [(wrap, True), (wrap - 1.0, False)]:
        c = torch.tensor([[50.0]])
        twin = torch.tensor([[50.0 - 0.2 - shift]])
        lo, count = R.intervals(c, ACC, REJ, k)
        q = R.quantize(twin, k)
        assert bool(((q - lo) % 65536 < count).all()) == expect


def test_flip_report(capsys):
    assert R.main(["--size", "96x128", "--normals"]) == 0
    out = capsys.readouterr().out
    assert "96x128, rings 4, normals, step 2**-11" in out and " 0 lost" in out


def test_reduced_needs_the_triton_engine():
    depth = torch.rand(1, 1, 16, 16)
    with pytest.raises(ValueError, match="precision"):
        hdao(depth, precision="reduced", engine="shift")
    with pytest.raises(ValueError, match="precision"):
        hdao(depth, precision="reduced")  # auto resolves to shift on the CPU
    with pytest.raises(ValueError, match="precision"):
        hdao(depth, precision="half")


pytest.importorskip("triton", reason="Triton is in the dev extra; without it the CUDA kernels cannot be checked")

SCRIPT = textwrap.dedent('''
    import sys
    sys.path.insert(0, "tests")
    import torch
    from torch_hdao import hdao
    from reduced_reference import hdao_reduced_reference as reference
    from interpret_cases import interpret_cases

    s, g, noisy, flat_top, holes, cases = interpret_cases()
    # Linear camera Z, uniform noise over 0.5 .. 100.5: pairs whose twins lie whole key wraps
    # (32 units) beyond the radii, which the reduced test adds; a patch beyond 2**31 steps (no
    # interval, keys 0).
    wide = torch.rand(1, 1, 40, 70, generator=g) * 100 + 0.5
    wide[..., 30:, 60:] = 3e6
    wide[..., 2:12, 2:12] = 2.0**20 - 0.25  # centres at 2**20 (no interval) beside texels below it
    wide[..., 5:8, 5:8] = 2.0**20
    cases = cases + [
        dict(depth=wide, rings=4, convention="linear", kernel_scale=(1.0, 1.0)),
        dict(depth=torch.cat([noisy, flat_top]), normals=torch.cat([s.normals] * 2), rings=4),
    ]
    for case in cases:
        opts = dict(near=s.near, far=s.far) | case
        want = reference(**opts)
        exact = hdao(**opts, engine="shift", skip=False)
        # Valleys are only ever added (but at centres beyond 2**31 steps: wide's top-left block)
        kept = (want <= exact) if case["depth"] is not wide else (want <= exact)[..., 16:, 16:]
        assert (want < 1).any() and kept.all()
        if case["depth"] is wide:
            assert not torch.equal(want[..., 16:, 16:], exact[..., 16:, 16:])  # wrapped pairs were added
            assert (want[..., 5:8, 5:8] == 1).all() and (exact[..., 5:8, 5:8] < 1).any()
        for skip in (True, False):
            got, stats = hdao(**opts, engine="triton", skip=skip, precision="reduced", return_stats=True)
            assert got.dtype == want.dtype and torch.equal(got, want), (case.get("rings"), skip)
            if not skip:
                assert stats.tiles_computed == stats.tiles_total
    _, stats = hdao(flat_top, near=s.near, far=s.far, engine="triton", precision="reduced", return_stats=True)
    assert stats.tiles_computed < stats.tiles_total  # the reduced tile test skips too
    # the exact precision is untouched by the packed planes
    assert torch.equal(hdao(holes, normals=s.normals, near=s.near, far=s.far, engine="triton"),
                       hdao(holes, normals=s.normals, near=s.near, far=s.far, engine="shift"))
    print("ok")
''')


# On the default scratch (HDAO_KEYS: camera Z as order keys, which the reduced test reads for the
# centres' thresholds and the block bounds); the float scratch's reads are the exact tests'.
@pytest.mark.parametrize("keys", [True], ids=["key-plane"])
def test_reduced_kernel_under_the_interpreter(keys):
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "TRITON_INTERPRET": "1"}
    keys_line = f"from torch_hdao import triton_kernels as TK\nTK.HDAO_KEYS = {keys}\n"
    script = SCRIPT.replace("import torch\n", "import torch\n" + keys_line, 1)
    assert f"TK.HDAO_KEYS = {keys}" in script
    r = subprocess.run([sys.executable, "-c", script], cwd=root, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout[-2000:] + r.stderr[-4000:]
