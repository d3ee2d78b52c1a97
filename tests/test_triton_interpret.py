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


def run_interpreted(script: str, timeout: int) -> None:
    """Run ``script`` in a fresh interpreter under TRITON_INTERPRET=1 from the repository root
    (Triton reads the flag at import) and check that it printed ``ok`` last. ``timeout`` guards
    against a hang, not a speed."""
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "TRITON_INTERPRET": "1"}
    r = subprocess.run([sys.executable, "-c", script], cwd=root, env=env, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout[-2000:] + r.stderr[-4000:]

SCRIPT = textwrap.dedent('''
    import sys
    sys.path.insert(0, "tests")
    import numpy as np
    import torch
    from torch_hdao import hdao, pcf, scenes
    from torch_hdao import triton_kernels as TK
    from torch_hdao.pcf import tap_weights
    hdao_module = sys.modules["torch_hdao.hdao"]
    pcf_module = sys.modules["torch_hdao.pcf"]
    from reference import pcf_reference
    from interpret_cases import interpret_cases

    s, g, noisy, flat_top, holes, cases = interpret_cases()
    cases = cases + [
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
    # Camera Z at the radii's exact float32 boundaries: the kernel compares texels with per-pixel
    # thresholds (the largest a with fl(c - a) > accept, the smallest with fl(c - a) < reject);
    # here every pixel of an 8x8 block is its family's centre or a texel one float32 step around
    # a threshold, found by bisection on the float32 order. Tiny, huge, negative and infinite
    # centres take the kernel's exact search instead of its candidates.
    def bisect(c, test, want_largest):
        lo, hi = -2139095042, 2139095041  # keys of -inf and +inf, one step out
        key = lambda k: np.array([k if k >= 0 else k ^ 0x7FFFFFFF], np.int32).view(np.float32)[0]
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if test(c, key(mid)) == want_largest:
                lo = mid
            else:
                hi = mid
        return key(lo if want_largest else hi)

    acc, rej = np.float32(0.00312), np.float32(0.43)
    families = []
    for c0 in [0.3, 0.5, 0.9, 1.0, 7.3, 123.4, 1e-9, 3e8, -2.0, float("inf")]:
        c = np.float32(c0)
        alpha = bisect(c, lambda c, a: c - a > acc, True)
        rho = bisect(c, lambda c, a: c - a < rej, False)
        near_values = [np.nextafter(t, np.float32(d)) for t in (alpha, rho) for d in (-np.inf, np.inf)]
        families.append([c, c, alpha, rho, *near_values])
    g = torch.Generator().manual_seed(3)
    fam = torch.randint(len(families), (5, 9), generator=g).repeat_interleave(8, 0).repeat_interleave(8, 1)
    pick = torch.randint(8, fam.shape, generator=g)
    table = torch.tensor(np.array(families, np.float32))
    with np.errstate(all="ignore"):
        edges = table[fam, pick][None, None]
    for opts in [dict(rings=4, kernel_scale=(1.0, 1.0)), dict(rings=2)]:
        want = hdao(edges, convention="linear", engine="shift", skip=False, **opts)
        assert (want < 1).any()
        for skip in (True, False):
            assert torch.equal(hdao(edges, convention="linear", engine="triton", skip=skip, **opts), want), opts
    _, stats = hdao(flat_top, near=s.near, far=s.far, engine="triton", return_stats=True)
    assert stats.tiles_computed < stats.tiles_total
    # The tile test on hdao_sources' block bounds (HDAO_BOUNDS, the default) runs every tile that
    # the test on each tile's exact apron runs: its bounds hold a superset of the apron.
    def tile_flags(bounds, quads=True, **opts):  # (AO, the kernel's per-tile flags: 1 where it ran the pairs)
        launcher, seen = TK.hdao_launcher, []

        def spy(*args, **kwargs):
            launch = launcher(*args, **kwargs)
            return lambda *tensors: seen.append(launch(*tensors)) or seen[-1]

        TK.HDAO_BOUNDS, TK.HDAO_QUAD_MINIMA, TK.hdao_launcher = bounds, quads, spy
        hdao_module._TRITON_CALLS.clear()  # (its launchers were made before the spy)
        try:
            hdao(**opts, engine="triton")
        finally:
            TK.hdao_launcher, TK.HDAO_BOUNDS, TK.HDAO_QUAD_MINIMA = launcher, True, True
            hdao_module._TRITON_CALLS.clear()
        return seen[-1]
    # A flat wall whose middle tile has valleys only from its apron: at its top-left corner pixel
    # (32, 32) a pair takes one texel from the nearer patch above the tile, its twin from the
    # patch to its left. A tile test that read the centre only would skip the tile.
    corner = torch.full((1, 1, 96, 96), 5.0)
    corner[..., 24:32, 32:41] = 4.9
    corner[..., 32:41, 24:32] = 4.9
    corner_opts = dict(depth=corner, rings=4, convention="linear", kernel_scale=(1.0, 1.0))
    assert hdao(**corner_opts, engine="shift", skip=False)[0, 0, 32, 32] < 1
    for case in [dict(depth=holes, normals=s.normals, rings=4), dict(depth=flat_top, rings=4), corner_opts]:
        (ao_blocks, on_blocks), (ao_apron, on_apron) = (tile_flags(b, False, **(dict(near=s.near, far=s.far) | case))
                                                        for b in (True, False))
        assert torch.equal(ao_blocks, ao_apron) and bool((on_blocks >= on_apron).all()) and on_apron.sum() < on_apron.numel()
        assert torch.equal(ao_blocks, hdao(**(dict(near=s.near, far=s.far) | case), engine="shift", skip=False))
    # The quad-minima test (HDAO_QUAD_MINIMA, the default) runs a tile's pairs only where a
    # pixel may hold a valley by its quads' least keys. A gentle slope (under the accept radius
    # a texel) passes the block bounds everywhere yet holds valleys only along the bottom and
    # right edges, where the clamp-to-edge padding folds it: the test keeps the tiles there.
    yy, xx = torch.meshgrid(torch.arange(64.0), torch.arange(96.0), indexing="ij")
    slope_opts = dict(depth=(5.0 + 0.001 * xx + 0.0015 * yy)[None, None], rings=4, convention="linear",
                      kernel_scale=(1.0, 1.0))
    slope = hdao(**slope_opts, engine="shift", skip=False)
    assert (slope < 1).any() and bool((slope[..., :32, :32] == 1).all())
    for case in [slope_opts, dict(depth=holes, normals=s.normals, rings=4, near=s.near, far=s.far), corner_opts]:
        (ao_quads, on_quads), (ao_bounds, on_bounds) = (tile_flags(True, q, **case) for q in (True, False))
        assert torch.equal(ao_quads, ao_bounds) and torch.equal(ao_quads, hdao(**case, engine="shift", skip=False))
        assert bool((on_quads <= on_bounds).all())
        if case is slope_opts:
            assert on_bounds.all() and not on_quads[0] and on_quads[-1]  # the top-left tile spared, the corner run
    # Launches split by batch (what int32 offsets need for huge batches) give the same output.
    # The call caches and the recipes are cleared so that the split is prepared anew, and the
    # launches are counted: two a chunk.
    launch_prepared, launches = TK._launch_prepared, []
    def counted(prepared, tensors):
        launches.append(prepared[0])
        return launch_prepared(prepared, tensors)
    def split_by_batch(call):  # [(output, launches) as usual, (output, launches) a batch element a chunk]
        TK._launch_prepared = counted
        chunk_limit = TK._chunk_limit
        try:
            counts = []
            for limit in (chunk_limit, lambda per_image: 1):
                TK._chunk_limit = limit
                TK._hdao_recipe.cache_clear()
                TK._PCF_LAUNCHERS.clear()
                hdao_module._TRITON_CALLS.clear()
                pcf_module._TRITON_CALLS.clear()
                launches.clear()
                counts.append((call(), len(launches)))
        finally:
            TK._launch_prepared, TK._chunk_limit = launch_prepared, chunk_limit
            TK._hdao_recipe.cache_clear()
            TK._PCF_LAUNCHERS.clear()
            hdao_module._TRITON_CALLS.clear()
            pcf_module._TRITON_CALLS.clear()
        return counts
    (whole, launched), (split, launched_split) = split_by_batch(
        lambda: hdao(**(dict(near=s.near, far=s.far) | cases[-1]), engine="triton"))
    assert torch.equal(split, whole) and (launched, launched_split) == (2, 4)
    g = torch.Generator().manual_seed(0)
    for size, kernel, bias in [(2, "uniform", 0.0), (5, "gaussian", 0.003), (4, "explicit", 0.01)]:
        sm = torch.rand(2, 1, 20, 24, generator=g)
        sm[0, 0, 3, 4] = float("nan")
        uvz = torch.rand(2, 3, 7, 9, generator=g) * 1.2 - 0.1
        uvz[1, :, 6, 8] = float("nan")
        uvz[0, 2, :2] = 2.0  # behind everything: fully shadowed receivers
        uvz[1, 2, :2] = -1.0  # in front of everything: fully lit receivers
        opts = dict(weights=torch.rand(size - 1, size - 1, generator=g)) if kernel == "explicit" else dict(kernel=kernel)
        W = tap_weights(size, **({"weights": opts["weights"]} if kernel == "explicit" else {"kernel": kernel}))
        want = pcf_reference(sm.double(), uvz.double(), size, torch.tensor(W, dtype=torch.float64), bias)
        defined = ~torch.isnan(want)  # the reference has no policy for NaN receivers: pcf answers 1
        torch_path = pcf(sm, uvz, size=size, depth_bias=bias, method="gather", skip=False, **opts)
        filtered, default_tile_x, default_inside = {}, TK.PCF_TILE_X, TK.PCF_INSIDE
        # Raster order and tiles (PCF_TILE_X). The last maps are a view 24 wide from the second
        # column of a map 25 wide: rows that start one texel past an aligned address.
        odd = torch.zeros(2, 1, 20, 25)
        odd[..., 1:] = sm
        for skip, tile_x, shadow in [(True, 0, sm), (False, 0, sm), (True, 16, sm), (True, 8, sm), (False, 4, sm),
                                     (True, 8, odd[..., 1:]), (False, 0, odd[..., 1:])]:
            TK.PCF_TILE_X = tile_x
            got, stats = pcf(shadow, uvz, size=size, depth_bias=bias, method="triton", skip=skip, return_stats=True,
                             **opts)
            assert got.shape == want.shape and float((got.double() - want)[defined].abs().max()) < 1e-6, \
                (size, kernel, skip, tile_x)
            assert float((got - torch_path).abs().max()) < 1e-6
            assert filtered.setdefault(skip, stats.filtered) == stats.filtered  # the layout filters the same receivers
        TK.PCF_TILE_X = default_tile_x
        assert filtered[True] < filtered[False] == stats.receivers - 1  # the NaN receiver is never filtered
        # Receivers whose footprints all lie inside the map (checked here as pcf_fused places them):
        # the program reads them unclamped (PCF_INSIDE), with the clamped path's sums bit for bit.
        # Above, every program has receivers at the map's edges, so only the clamped path ran.
        inner = uvz.clone()
        inner[:, :2] = 0.3 + 0.4 * torch.rand(2, 2, 7, 9, generator=torch.Generator().manual_seed(size))
        for coord, extent in ((inner[:, 0], sm.shape[-1]), (inner[:, 1], sm.shape[-2])):
            start = torch.floor(coord.double() * extent - 0.5 - (size - 2) * 0.5)
            assert bool(((start >= 0) & (start + size - 1 <= extent - 1)).all())
        want_inner = pcf_reference(sm.double(), inner.double(), size, torch.tensor(W, dtype=torch.float64), bias)
        defined_inner = ~torch.isnan(inner).any(1, keepdim=True)  # (the NaN receiver keeps its NaN depth)
        for skip, tile_x in [(True, 16), (False, 0), (False, 8)]:
            TK.PCF_TILE_X = tile_x
            TK.PCF_INSIDE = size
            got = pcf(sm, inner, size=size, depth_bias=bias, method="triton", skip=skip, **opts)
            TK.PCF_INSIDE = 0
            assert torch.equal(got, pcf(sm, inner, size=size, depth_bias=bias, method="triton", skip=skip, **opts))
            assert float((got.double() - want_inner)[defined_inner].abs().max()) < 1e-6, (size, kernel, skip)
        TK.PCF_TILE_X, TK.PCF_INSIDE = default_tile_x, default_inside
        if size == 2:  # PCF split by batch too
            (whole, launched), (split, launched_split) = split_by_batch(
                lambda: pcf(sm, uvz, size=size, depth_bias=bias, method="triton", **opts))
            assert torch.equal(split, whole) and (launched, launched_split) == (2, 4)
            # Tiles of receivers go on a (column, row, image) grid; where its rows or images would
            # pass CUDA's limit (_GRID_YZ, made 1 here) the receivers go in raster order on a grid
            # of one dimension, an image a launch: the same output.
            grids = []
            def recorded(prepared, tensors):
                grids.append(prepared[1])
                return launch_prepared(prepared, tensors)
            full = pcf(sm, uvz, size=size, depth_bias=bias, method="triton", skip=False, **opts)
            grid_yz = TK._GRID_YZ
            TK._launch_prepared, TK._GRID_YZ = recorded, 1
            try:
                # Tiles 64 wide are 2 rows high: 4 rows of tiles, past the limit; 16 wide, 8 high: 1.
                for tile_x, want_grids in [(64, [(1,), (1,)]), (16, [(1, 1, 1), (1, 1, 1)])]:
                    TK.PCF_TILE_X = tile_x
                    TK._PCF_LAUNCHERS.clear()
                    pcf_module._TRITON_CALLS.clear()
                    grids.clear()
                    limited = pcf(sm, uvz, size=size, depth_bias=bias, method="triton", skip=False, **opts)
                    assert grids == want_grids and torch.equal(limited, full), (tile_x, grids)
            finally:
                TK._launch_prepared, TK._GRID_YZ, TK.PCF_TILE_X = launch_prepared, grid_yz, default_tile_x
                TK._PCF_LAUNCHERS.clear()
                pcf_module._TRITON_CALLS.clear()
    print("ok")
''')


@pytest.mark.parametrize("keys", [False, True], ids=["float-test", "key-test"])
def test_kernels_under_the_interpreter(keys):
    """Both valley tests of the row kernel: on floats, and on order keys (HDAO_KEYS)."""
    script = SCRIPT.replace("from reference import pcf_reference\n",
                            f"from reference import pcf_reference\nTK.HDAO_KEYS = {keys}\n", 1)
    assert f"TK.HDAO_KEYS = {keys}" in script
    # The timeout guards against a hang, not a speed: on session 22's 2-core CPU the key test's
    # interpreter run took 362 s, the float test's 218 s.
    run_interpreted(script, timeout=1800)


QUADS_SCRIPT = textwrap.dedent('''
    import torch
    from torch_hdao import hdao, scenes
    from torch_hdao import triton_kernels as TK
    from torch_hdao.depth import camera_z
    hdao_module = __import__("sys").modules["torch_hdao.hdao"]

    def key(z):  # the kernels' order keys of float32 values (HDAO_KEYS: the copies hold them)
        bits = z.contiguous().view(torch.int32)
        return torch.where(bits < 0, bits ^ 0x7FFFFFFF, bits)

    def least(*texels):  # the least key, NaN left out (2**31 - 1 where all are NaN: the quads' "no value")
        keys = [torch.where(t.isnan(), torch.tensor(2**31 - 1, dtype=torch.int32), key(t)) for t in texels]
        return torch.minimum(torch.minimum(keys[0], keys[1]), torch.minimum(keys[2], keys[3]))

    def padded(x, r, hp, wp):  # x (H, W) at every padded position (py, px): x[clamp(py - r), clamp(px - r)]
        ys = (torch.arange(hp + 1) - r).clamp(0, x.shape[0] - 1)
        xs = (torch.arange(wp + 1) - r).clamp(0, x.shape[1] - 1)
        return x[ys[:, None], xs[None, :]]  # (hp + 1, wp + 1): one row and column past the map for the quads

    s = scenes.render(40, 70, seed=2)
    g = torch.Generator().manual_seed(5)
    depth = (s.depth + 1e-3 * torch.rand(s.depth.shape, generator=g)).clamp(0, 1)
    depth[..., 5:12, 9:20] = float("nan")
    depth[..., 30:33, 0:4] = float("nan")  # at the left edge: quads of NaN only beyond it
    depth[..., 20:26, 40:47] = 1.0  # camera Z at the far plane
    normals = s.normals.clone()
    normals[:, 2, 14:16, 50:60] = float("nan")
    captured = []
    launch = TK._launch_prepared

    def spy(prepared, tensors):
        launch(prepared, tensors)
        if prepared[0].__name__ == "hdao_sources":
            captured.append((prepared[2], prepared[3], tensors[3].clone()))

    TK._launch_prepared = spy
    for normals_in, rings in [(None, 4), (normals, 4), (normals, 2)]:
        for skip in (True, False):
            captured.clear()
            hdao_module._TRITON_CALLS.clear()
            ao = hdao(depth, normals=normals_in, near=s.near, far=s.far, rings=rings, engine="triton", skip=skip)
            assert torch.equal(ao, hdao(depth, normals=normals_in, near=s.near, far=s.far, rings=rings, engine="shift",
                                        skip=False))
            (scalars, meta, scratch), = captured
            hp, plane, copy_stride, source_stride = scalars[2:6]  # (hdao_sources' arguments after H, W)
            wp, r = meta["WP"], meta["R"]
            assert meta["QUAD_MINIMA"] is skip and meta["RB"] == 1  # the quads only with skipping
            z = camera_z(depth, s.near, s.far)[0, 0]
            zs = [z]
            if normals_in is not None:  # the second source, z + n.z * normal_scale, as hdao_sources adds it
                zs.append(z + normals[0, 2] * torch.tensor(scalars[13], dtype=torch.float32))
            bits = scratch.view(torch.int32)
            for source, zz in enumerate(zs):
                # The camera-Z copy (order keys: HDAO_KEYS) and, with skipping, the quad minima.
                texels = padded(zz, r, hp, wp)
                copy = bits[source * source_stride : source * source_stride + plane].view(hp, wp)
                assert torch.equal(copy, key(texels[:hp, :wp])), (source, skip)
                if skip:
                    quads_offset = scalars[-1]  # (its last argument)
                    got = bits[quads_offset + source * copy_stride : quads_offset + source * copy_stride + plane]
                    want = least(texels[:-1, :-1], texels[:-1, 1:], texels[1:, :-1], texels[1:, 1:])
                    assert torch.equal(got.view(hp, wp), want), (source, rings)
                    assert bool((want == 2**31 - 1).any())  # quads of NaN alone
    TK._launch_prepared = launch
    # A skipped tile writes AO 1 without the epilogue only where a sum of 0 gives 1: an intensity
    # infinite in float32 makes it 0 * inf, NaN, in the engines and in every tile of the kernel.
    flat_top = depth.clone()
    flat_top[..., :32, :] = 0.5
    for normals_in in (None, normals):
        for intensity in (2.14, 1e39):
            opts = dict(normals=normals_in, near=s.near, far=s.far, rings=4, intensity=intensity)
            want = hdao(flat_top, engine="shift", skip=False, **opts)
            for skip in (True, False):
                got, stats = hdao(flat_top, engine="triton", skip=skip, return_stats=True, **opts)
                assert torch.equal(got.isnan(), want.isnan()) and torch.equal(got.nan_to_num(), want.nan_to_num())
                assert (stats.tiles_computed < stats.tiles_total) == skip
            assert bool(want.isnan().any()) == (intensity > 1e38)
            if normals_in is None:  # (with normals, z + n.z * normal_scale holds valleys on the flat rows)
                assert bool((want[..., :32, :] == 1).all()) == (intensity < 1e38)
    print("ok")
''')


def test_sources_planes_and_skipped_tiles_under_the_interpreter():
    """hdao_sources' camera-Z copies and quad minima (the row below carried to the next row),
    texel for texel, against the padded map built in torch: clamp-to-edge addressing,
    ``camera_z``, the order keys, the least of each 2 x 2 quad with NaN left out. Then the
    tiles hdao_rows skips, which write 1 without the epilogue: where an intensity infinite in
    float32 makes a sum of 0 NaN, they do not."""
    run_interpreted(QUADS_SCRIPT, timeout=1800)


FACTORS_SCRIPT = textwrap.dedent('''
    import torch
    from torch_hdao import hdao
    from torch_hdao import triton_kernels as TK
    from torch_hdao.hdao_engines import rejection_factor
    hdao_module = __import__("sys").modules["torch_hdao.hdao"]

    # Normals near the accept angle's boundary either way, NaN in some, over an image large enough
    # that most of hdao_sources' programs (128 x 8 padded texels) read every rejection texel inside
    # it: those take _rejection_inside, the border programs the clamped loads.
    h, w = 72, 420
    g = torch.Generator().manual_seed(11)
    normals = torch.randn(1, 3, h, w, generator=g) * 0.12
    normals[:, 2] += 1.0
    normals = normals / normals.norm(dim=1, keepdim=True)
    normals[:, :, 30:33, 200:205] = float("nan")
    normals[:, 1, 50, 300] = float("nan")
    depth = 0.9 + 0.05 * torch.rand(1, 1, h, w, generator=g)
    captured = []
    launch = TK._launch_prepared

    def spy(prepared, tensors):  # hdao_sources only: its scratch is what is checked
        if prepared[0].__name__ == "hdao_sources":
            launch(prepared, tensors)
            captured.append((prepared[2], prepared[3], tensors[3].clone()))

    TK._launch_prepared = spy
    want = rejection_factor(normals, 0.98)[0]
    for inside in (True, False):
        TK.HDAO_FACTORS_INSIDE = inside
        captured.clear()
        hdao_module._TRITON_CALLS.clear()
        hdao(depth, normals=normals, engine="triton", skip=False, accept_angle=0.98)
        (scalars, meta, scratch), = captured
        assert (meta["FACTOR_STRIDES"] is not None) is inside
        if inside:  # enough programs take _rejection_inside, by the kernel's own test
            r, shift, reach = meta["R"], meta["SHIFT"], meta["REJECT_REACH"]
            ys = torch.arange(-(-(scalars[2] + shift) // 8)) * 8 - shift - r
            xs = torch.arange(-(-(meta["WP"] + shift) // 128)) * 128 - shift - r
            rows = ((ys >= reach) & (ys + 7 + reach < h)).sum()
            cols = ((xs >= reach) & (xs + 127 + reach < w)).sum()
            assert rows * cols >= 8, (rows, cols)
        hp, plane, wp, r = scalars[2], scalars[3], meta["WP"], meta["R"]
        factor_offset = scalars[20]  # (hdao_sources' 21st argument from H)
        got = scratch[factor_offset : factor_offset + plane].view(hp, wp)[r : r + h, r : r + w]
        assert torch.equal(got, want), inside
    TK._launch_prepared = launch
    print("ok")
''')


def test_rejection_factors_without_clamps_under_the_interpreter():
    """hdao_sources' early-rejection factors (HDAO_FACTORS) with and without HDAO_FACTORS_INSIDE,
    bit for bit against ``rejection_factor``: the programs that read their rejection texels at
    constant offsets without clamps, and the border programs that clamp."""
    run_interpreted(FACTORS_SCRIPT, timeout=1800)


GRID_SCRIPT = textwrap.dedent('''
    import torch
    from torch_hdao import hdao
    from torch_hdao import triton_kernels as TK

    TK._GRID_YZ = 4  # a grid of at most 4 rows of programs: hdao_sources' take 8 rows of the map each
    depth = torch.rand(1, 1, 64, 40, generator=torch.Generator().manual_seed(0)) * 0.5 + 0.25
    try:
        hdao(depth, engine="triton")
    except ValueError as e:
        assert str(e).startswith("depth:") and "engine='shift'" in str(e), e
    else:
        raise AssertionError("no error for a depth map taller than the grid")
    print("ok")
''')


def test_depth_too_tall_for_the_grid_is_refused():
    """Depth whose hdao_sources grid would need more rows of programs than CUDA allows gets a
    clear error naming the argument, before any launch (the grid's limit made small here)."""
    run_interpreted(GRID_SCRIPT, timeout=600)


PCF_GRID_SCRIPT = textwrap.dedent('''
    import sys
    sys.path.insert(0, "tests")
    import torch
    from torch_hdao import pcf
    from torch_hdao import triton_kernels as TK
    from torch_hdao.pcf import tap_weights
    from reference import pcf_reference

    size = 4
    g = torch.Generator().manual_seed(3)
    sm = torch.rand(1, 1, 24, 40, generator=g)  # 3 rows of 8x8 blocks
    uvz = torch.rand(1, 3, 6, 7, generator=g)
    uvz[:, 2] = uvz[:, 2] * 1.4 - 0.2  # receivers in front of, among and behind the texels: some skippable
    want = pcf_reference(sm, uvz, size, torch.tensor(tap_weights(size, "gaussian"), dtype=torch.float64))
    launched = []
    launch_prepared = TK._launch_prepared
    def recorded(prepared, tensors):
        launched.append((prepared[0].fn.__name__, prepared[1]))  # (the JIT function's name, its grid)
        return launch_prepared(prepared, tensors)
    TK._launch_prepared = recorded
    for grid_yz, bounds_launched in [(TK._GRID_YZ, True), (2, False)]:
        TK._GRID_YZ = grid_yz  # 2: pcf_bounds' 3 rows of blocks would pass the grid's rows
        TK._PCF_LAUNCHERS.clear()
        sys.modules["torch_hdao.pcf"]._TRITON_CALLS.clear()
        launched.clear()
        got, stats = pcf(sm, uvz, size=size, kernel="gaussian", method="triton", return_stats=True)
        assert (got.double() - want).abs().max() <= 1e-6, (grid_yz, (got.double() - want).abs().max())
        assert any("bounds" in name for name, _ in launched) == bounds_launched, launched
        assert all(max(grid[1:], default=1) <= grid_yz for _, grid in launched), launched
        if bounds_launched:
            assert stats.filtered < stats.receivers  # skipping answered some receivers
        else:
            assert stats.filtered == stats.receivers  # every receiver filtered, with the same output
    print("ok")
''')


def test_pcf_map_too_tall_for_the_bounds_grid_filters_every_receiver():
    """A shadow map whose rows of 8x8 blocks would need more rows of pcf_bounds programs than a
    CUDA grid allows is filtered without skipping: no bounds launch, every grid within the limit,
    the output within 1e-6 of the float64 reference either way (the grid's limit made small here)."""
    run_interpreted(PCF_GRID_SCRIPT, timeout=600)
