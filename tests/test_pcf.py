"""PCF against the independent float64 reference (tests/reference.py) and hand-made cases."""

import math

import pytest
import torch

import torch_hdao.pcf_sampling as sampling
from reference import gaussian_taps, pcf_reference, receiver_plane_slopes
from torch_hdao import PCF, pcf
from torch_hdao.pcf import samples_per_receiver

METHODS = ["reference", "decomposed", "gather", "fused", "auto"]


def _random_case(seed, size, b=2, hs=23, ws=31, h=9, w=13, dtype=torch.float64):
    """Random map, receivers at random sub-texel positions, a third of them beyond the border,
    depths spread across the map's range so that most receivers are in penumbra."""
    g = torch.Generator().manual_seed(seed)
    sm = torch.rand(b, 1, hs, ws, generator=g, dtype=torch.float64)
    uv = torch.rand(b, 2, h, w, generator=g, dtype=torch.float64) * 1.6 - 0.3
    z = 0.1 + 0.8 * torch.rand(b, 1, h, w, generator=g, dtype=torch.float64)
    uvz = torch.cat([uv, z], 1)
    bias = float(torch.rand((), generator=g)) * 0.05
    return sm.to(dtype), uvz.to(dtype), bias


def _weights_for(kind, size, seed):
    if kind == "uniform":
        return dict(kernel="uniform"), torch.ones(size - 1, size - 1, dtype=torch.float64)
    if kind == "gaussian":
        return dict(kernel="gaussian"), gaussian_taps(size)
    if kind == "sigma":
        return dict(kernel="gaussian", sigma=0.7), gaussian_taps(size, 0.7)
    g = torch.Generator().manual_seed(seed + 1)
    w = torch.rand(size - 1, size - 1, generator=g, dtype=torch.float64)
    return dict(weights=w), w


@pytest.mark.parametrize("size", list(range(2, 17)))
@pytest.mark.parametrize("kind", ["uniform", "gaussian", "sigma", "explicit"])
def test_every_method_matches_reference(size, kind, fresh_seed):
    sm, uvz, bias = _random_case(fresh_seed + size, size)
    opts, w = _weights_for(kind, size, fresh_seed)
    want = pcf_reference(sm, uvz, size, w, bias)
    assert ((want > 0) & (want < 1)).float().mean() > 0.3, "most receivers should be in penumbra"
    sm32, uvz32 = sm.float(), uvz.float()
    want32 = pcf_reference(sm32.double(), uvz32.double(), size, w, bias)
    for method in METHODS:
        for skip in (True, False):
            got = pcf(sm, uvz, size=size, depth_bias=bias, method=method, skip=skip, **opts)
            assert got.dtype == torch.float64
            torch.testing.assert_close(got, want, rtol=0, atol=1e-9, msg=f"{method} skip={skip}")
            got32 = pcf(sm32, uvz32, size=size, depth_bias=bias, method=method, skip=skip,
                        **{k: (v.float() if isinstance(v, torch.Tensor) else v) for k, v in opts.items()})
            assert got32.dtype == torch.float32
            torch.testing.assert_close(got32.double(), want32, rtol=0, atol=1e-5, msg=f"f32 {method} skip={skip}")


@pytest.mark.parametrize("method", ["reference", "decomposed", "gather", "fused"])
def test_large_map_float32_positions(method, fresh_seed):
    """On a 2048 map float32 u * Ws alone would misplace receivers by 1e-4 texel."""
    g = torch.Generator().manual_seed(fresh_seed)
    sm = torch.rand(1, 1, 64, 2048, generator=g)
    uvz = torch.cat([torch.rand(1, 2, 8, 32, generator=g), 0.2 + 0.6 * torch.rand(1, 1, 8, 32, generator=g)], 1)
    want = pcf_reference(sm.double(), uvz.double(), 4, torch.ones(3, 3, dtype=torch.float64), 0.01)
    got = pcf(sm, uvz, size=4, method=method, depth_bias=0.01)
    torch.testing.assert_close(got.double(), want, rtol=0, atol=1e-5)


def test_skip_identical_and_reported(fresh_seed):
    g = torch.Generator().manual_seed(fresh_seed)
    sm = torch.where(torch.rand(1, 1, 64, 64, generator=g) < 0.5, 0.3, 0.7)  # two levels
    sm[..., :20] = 0.7
    uvz = torch.cat([torch.rand(1, 2, 40, 40, generator=g), torch.full((1, 1, 40, 40), 0.5)], 1)
    uvz[:, 2, :10] = 0.2  # in front of every texel
    uvz[:, 2, 10:20] = 0.9  # behind every texel
    for method in ["reference", "decomposed", "gather", "fused"]:
        full = pcf(sm, uvz, size=8, kernel="gaussian", method=method, skip=False)
        fast, stats = pcf(sm, uvz, size=8, kernel="gaussian", method=method, return_stats=True)
        torch.testing.assert_close(fast, full, rtol=0, atol=1e-6)
        assert stats.skipped_fraction >= 0.5 and stats.receivers == 1600
        assert torch.equal(fast[0, 0, :10], torch.ones(10, 40)) and torch.equal(fast[0, 0, 10:20], torch.zeros(10, 40))


def test_front_and_behind_every_texel():
    sm = torch.rand(2, 1, 16, 20) * 0.5 + 0.25
    uv = torch.rand(2, 2, 5, 6) * 2 - 0.5
    for z, want in [(0.2, 1.0), (0.8, 0.0)]:
        uvz = torch.cat([uv, torch.full((2, 1, 5, 6), z)], 1)
        for method in METHODS:
            for kernel in ["uniform", "gaussian"]:
                got = pcf(sm, uvz, size=6, kernel=kernel, method=method, skip=False)
                torch.testing.assert_close(got, torch.full_like(got, want), rtol=0, atol=1e-6)


@pytest.mark.parametrize("size", [2, 3, 8, 9])
def test_straight_shadow_edge_ramp(size):
    """Texel columns < X0 lie behind the receivers (lit), the rest in front (shadowing). A tap at
    q blends the centres X0 - 0.5 and X0 + 0.5, so it reads clamp(X0 + 0.5 - q, 0, 1); the uniform
    filter averages that over the taps q = p + k - (N - 2) / 2."""
    ws, x0 = 64, 30
    sm = torch.zeros(1, 1, 8, ws, dtype=torch.float64)
    sm[..., :x0] = 1.0
    p = torch.linspace(x0 - size, x0 + size, 97, dtype=torch.float64)
    uvz = torch.stack([p / ws, torch.full_like(p, 0.5), torch.full_like(p, 0.5)]).view(1, 3, 1, -1)
    offsets = [k - (size - 2) / 2 for k in range(size - 1)]
    want = sum((x0 + 0.5 - p - o).clamp(0, 1) for o in offsets) / (size - 1)
    for method in METHODS:
        got = pcf(sm, uvz, size=size, method=method)[0, 0, 0]
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    assert want[0] == 1 and want[-1] == 0


@pytest.mark.parametrize("size", [2, 5, 8, 16])
@pytest.mark.parametrize("method, kernel", [("reference", "uniform"), ("reference", "gaussian"),
                                            ("decomposed", "uniform"), ("decomposed", "gaussian"),
                                            ("gather", "uniform"), ("gather", "gaussian"),
                                            ("fused", "uniform"), ("fused", "gaussian")])
def test_sample_counts_are_real(monkeypatch, size, method, kernel):
    """The texture operations each method takes per receiver, counted: bilinear samples, Gathers,
    or, for "fused", one N x N footprint read per receiver (the texels of ceil(N/2)^2 Gathers)."""
    calls = {"bilinear": 0, "gather": 0, "footprint": 0}
    footprints = set()
    real_b, real_g, real_f = sampling.bilinear_cmp, sampling.gather_cmp, sampling.footprint_cmp

    def count_b(*a, **k):
        calls["bilinear"] += 1
        return real_b(*a, **k)

    def count_g(*a, **k):
        calls["gather"] += 1
        return real_g(*a, **k)

    def count_f(windows, start, z):
        calls["footprint"] += start.numel()  # receivers whose footprints this call reads
        footprints.add(tuple(windows.shape[1:]))
        return real_f(windows, start, z)

    monkeypatch.setattr(sampling, "bilinear_cmp", count_b)
    monkeypatch.setattr(sampling, "gather_cmp", count_g)
    monkeypatch.setattr(sampling, "footprint_cmp", count_f)
    sm, uvz, _ = _random_case(0, size, b=1)
    _, stats = pcf(sm, uvz, size=size, kernel=kernel, method=method, skip=False, return_stats=True)
    half = math.ceil(size / 2)
    want = {"reference": (size - 1) ** 2, "gather": half * half, "fused": half * half,
            "decomposed": half * half if kernel == "uniform" else half * (size - 1)}[method]
    assert want == stats.samples_per_receiver == samples_per_receiver(size, method, kernel == "uniform")
    if method == "fused":
        assert calls["footprint"] == stats.filtered == stats.receivers and footprints == {(size, size)}
    else:
        assert calls["gather" if method == "gather" else "bilinear"] == want
    assert sum(n > 0 for n in calls.values()) == 1  # no other texture operation
    if size == 8:
        assert want == {"reference": 49, "gather": 16, "fused": 16,
                        "decomposed": 16 if kernel == "uniform" else 28}[method]


def test_auto_on_the_cpu():
    """"auto" on the CPU: the fused method from N = 3 up; at N = 2, where one bilinear sample or
    gather reads the whole footprint, that sample."""
    sm, uvz, _ = _random_case(5, 3)
    for size, kernel, want in [(2, "uniform", "decomposed"), (2, "gaussian", "gather"), (3, "uniform", "fused"),
                               (8, "gaussian", "fused")]:
        _, stats = pcf(sm.float(), uvz.float(), size=size, kernel=kernel, return_stats=True)
        assert stats.method == want, (size, kernel)


@pytest.mark.parametrize("size", [2, 7, 8])
def test_fused_chunks_match_reference(monkeypatch, size, fresh_seed):
    """The fused method in chunks of five receivers and in the GPU's chunk size (its GPU branch
    run on the CPU): each chunk's footprints and sums are its receivers' own, so the output is
    the reference's whatever the chunking, on two batch elements with receivers beyond the map."""
    import sys

    from torch_hdao import hdao_engines as E

    pcf_module = sys.modules["torch_hdao.pcf"]  # (the package exports the function under that name)
    sm, uvz, bias = _random_case(fresh_seed + size, size)
    want = pcf_reference(sm, uvz, size, gaussian_taps(size), bias)
    whole = pcf(sm, uvz, size=size, kernel="gaussian", depth_bias=bias, method="fused", skip=False)
    torch.testing.assert_close(whole, want, rtol=0, atol=1e-9)
    monkeypatch.setattr(pcf_module, "_FUSED_TEXELS", 5 * size * size)
    chunked = pcf(sm, uvz, size=size, kernel="gaussian", depth_bias=bias, method="fused", skip=False)
    monkeypatch.setattr(E, "_CPU_TUNING", False)
    gpu_chunks = pcf(sm, uvz, size=size, kernel="gaussian", depth_bias=bias, method="fused", skip=False)
    for got in (chunked, gpu_chunks):  # (a matrix product may sum in another order at another size)
        torch.testing.assert_close(got, want, rtol=0, atol=1e-9)
        torch.testing.assert_close(got, whole, rtol=0, atol=1e-12)


def test_receiver_plane_bias_removes_acne_on_a_tilted_receiver():
    """A receiver plane that coincides with the occluder plane: plain PCF self-shadows half of its
    footprint (acne); with the receiver-plane bias every texel is compared at its own depth."""
    hs = ws = 64
    xs = (torch.arange(ws, dtype=torch.float64) + 0.5) / ws
    sm = (0.2 + 0.5 * xs).expand(1, 1, hs, ws).clone()  # depth rises along u
    u = torch.linspace(0.3, 0.7, 20, dtype=torch.float64)
    uu, vv = torch.meshgrid(u, u, indexing="xy")
    uvz = torch.stack([uu, vv, 0.2 + 0.5 * uu])[None]
    plain = pcf(sm, uvz, size=8, method="reference")
    biased = pcf(sm, uvz, size=8, method="reference", receiver_plane_bias=True, depth_bias=1e-9)
    assert plain.mean() < 0.7
    torch.testing.assert_close(biased, torch.ones_like(biased), rtol=0, atol=1e-9)
    for method in ["decomposed", "gather", "fused"]:
        torch.testing.assert_close(pcf(sm, uvz, size=8, method=method, receiver_plane_bias=True, depth_bias=1e-9),
                                   biased, rtol=0, atol=1e-9)


@pytest.mark.parametrize("size", [2, 5, 8])
def test_receiver_plane_bias_matches_reference(size, fresh_seed):
    """A smooth receiver surface (so the slopes are tame) over a random map."""
    g = torch.Generator().manual_seed(fresh_seed)
    sm = torch.rand(1, 1, 40, 40, generator=g, dtype=torch.float64)
    ys, xs = torch.meshgrid(torch.linspace(0.1, 0.9, 12, dtype=torch.float64),
                            torch.linspace(-0.1, 1.1, 15, dtype=torch.float64), indexing="ij")
    z = 0.3 + 0.3 * xs + 0.2 * ys + 0.05 * torch.sin(7 * xs)
    uvz = torch.stack([xs + 0.01 * ys, ys, z])[None]
    want = pcf_reference(sm, uvz, size, gaussian_taps(size), 0.01, plane_bias=receiver_plane_slopes(uvz))
    for method in ["reference", "decomposed", "gather", "fused"]:
        for skip in (True, False):
            got = pcf(sm, uvz, size=size, kernel="gaussian", depth_bias=0.01, receiver_plane_bias=True,
                      method=method, skip=skip)
            torch.testing.assert_close(got, want, rtol=0, atol=1e-9, msg=f"{method} skip={skip}")


def test_module_dtype_device_untouched():
    sm, uvz, bias = _random_case(3, 6, dtype=torch.float32)
    sm0, uvz0 = sm.clone(), uvz.clone()
    w = torch.rand(5, 5)
    m = PCF(size=6, weights=w, depth_bias=bias)
    out = m(sm, uvz)
    assert torch.equal(out, pcf(sm, uvz, size=6, weights=w, depth_bias=bias))
    assert out.dtype == torch.float32 and out.shape == (2, 1, 9, 13)
    assert torch.equal(sm, sm0) and torch.equal(uvz, uvz0)
    assert bool(((out >= 0) & (out <= 1)).all())


def test_nan_receivers_are_lit_and_isolated():
    sm, uvz, _ = _random_case(4, 4, dtype=torch.float32)
    bad = uvz.clone()
    bad[0, 2, 3, 4] = math.nan
    bad[1, 0, 0, 0] = math.nan
    out = pcf(sm, bad, size=4)
    ref = pcf(sm, uvz, size=4)
    assert out[0, 0, 3, 4] == 1 and out[1, 0, 0, 0] == 1
    mask = torch.ones_like(out, dtype=torch.bool)
    mask[0, 0, 3, 4] = mask[1, 0, 0, 0] = False
    assert torch.equal(out[mask], ref[mask])


@pytest.mark.parametrize("call, exc, word", [
    (lambda sm, q: pcf(sm[0], q), ValueError, "shadow_map"),
    (lambda sm, q: pcf(sm, q[:, :2]), ValueError, "uvz"),
    (lambda sm, q: pcf(sm.int(), q), TypeError, "shadow_map"),
    (lambda sm, q: pcf(sm, q.double()), TypeError, "shadow_map"),
    (lambda sm, q: pcf(sm[:1], q), ValueError, "batch"),
    (lambda sm, q: pcf(sm, q, size=1), ValueError, "size"),
    (lambda sm, q: pcf(sm, q, size=4.0), TypeError, "size"),
    (lambda sm, q: pcf(sm, q, kernel="box"), ValueError, "kernel"),
    (lambda sm, q: pcf(sm, q, kernel="gaussian", sigma=0.0), ValueError, "sigma"),
    (lambda sm, q: pcf(sm, q, kernel="gaussian", sigma=-1.0), ValueError, "sigma"),
    (lambda sm, q: pcf(sm, q, size=4, weights=torch.ones(4, 4)), ValueError, "weights"),
    (lambda sm, q: pcf(sm, q, size=4, weights="gaussian"), TypeError, "weights"),
    (lambda sm, q: pcf(sm, q, size=3, weights=[[1.0, "a"], [1.0, 1.0]]), TypeError, "weights"),
    (lambda sm, q: pcf(sm, q, size=4, weights=[[1.0]]), ValueError, "weights"),
    (lambda sm, q: pcf(sm, q, size=3, weights=-torch.ones(2, 2)), ValueError, "weights"),
    (lambda sm, q: pcf(sm, q, method="fast"), ValueError, "method"),
    (lambda sm, q: pcf(sm, q, depth_bias=math.nan), ValueError, "depth_bias"),
    (lambda sm, q: pcf(sm, q, skip="yes"), TypeError, "skip"),
    (lambda sm, q: PCF(size=0), ValueError, "size"),
])
def test_bad_input(call, exc, word):
    with pytest.raises(exc, match=word):
        call(torch.rand(2, 1, 8, 8), torch.rand(2, 3, 4, 4))
