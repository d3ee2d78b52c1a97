"""The benchmark tool: its ground truth, its metrics and its output."""

import json
import math

import pytest
import torch

from torch_hdao import bench, groundtruth, hdao, metrics, scenes, ssao


@pytest.mark.parametrize("d, h", [(0.25, 1.0), (1.0, 1.0), (2.0, 0.5)])
def test_ground_truth_wall(d, h):
    """A point on the ground at distance d from the foot of an infinitely long wall of height h is
    occluded by 0.5 (1 - d / sqrt(d^2 + h^2)) under cosine weighting."""
    wall = scenes.Box((-1e5, 2.0, 0.0), (1e5, 2.05, h))
    p = torch.tensor([[0.0, 2.0 - d, 0.0]], dtype=torch.float64)
    n = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    rays = 4096
    occluded = 1 - groundtruth.ao_at_points(p, n, [wall], rays=rays).item()
    want = 0.5 * (1 - d / math.sqrt(d * d + h * h))
    assert abs(occluded - want) < 4 * math.sqrt(want * (1 - want) / rays) + 1e-3


def test_ground_truth_open_sky_and_max_distance():
    p = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    n = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    wall = scenes.Box((-1e5, 2.0, 0.0), (1e5, 2.05, 1.0))
    assert groundtruth.ao_at_points(p, n, [], rays=256).item() == 1.0
    assert groundtruth.ao_at_points(p, n, [wall], rays=256, max_distance=1.5).item() == 1.0  # wall 2 away
    assert groundtruth.monte_carlo_rmse(torch.full((4,), 0.5), 100) == pytest.approx(0.05)


def test_metrics_on_known_inputs():
    a = torch.tensor([0.0, 0.0, 1.0, 1.0])
    b = torch.tensor([3.0, 4.0, 1.0, 1.0])
    assert metrics.rmse(a, b) == pytest.approx(math.sqrt((9 + 16) / 4))
    assert metrics.mae(a, b) == pytest.approx(7 / 4)
    assert metrics.max_abs(a, b) == 4.0
    assert metrics.max_abs(torch.tensor([math.nan]), torch.tensor([1.0])) == math.inf
    img = torch.rand(1, 1, 32, 32, generator=torch.Generator().manual_seed(0))
    assert metrics.ssim(img, img) == pytest.approx(1.0)
    assert metrics.ssim(img, 1 - img) < 0.5
    assert metrics.ssim(img, torch.full_like(img, img.mean().item())) < 0.2


def test_ssao_baseline_shape_and_range():
    s = scenes.render(48, 64, seed=0)
    ao = ssao.ssao(s.camera_z, s.intrinsics, samples=16)
    assert ao.shape == (1, 1, 48, 64) and bool(((ao >= 0) & (ao <= 1)).all())
    assert (ao < 1).any()


def test_pareto_front():
    pts = [(1.0, 5.0), (2.0, 1.0), (3.0, 3.0), (0.5, 9.0)]
    assert sorted(bench.pareto_front(pts)) == [0, 1, 3]


def test_quick_writes_well_formed_output(tmp_path):
    out = tmp_path / "bench"
    assert bench.main(["--quick", "--out", str(out), "--cache", str(tmp_path / "cache")]) == 0
    records = json.loads((out / "results.json").read_text())
    for name in ("results.csv", "results.md"):
        assert (out / name).stat().st_size > 0
    assert list(out.glob("pareto_*.png"))
    keys = {"op", "variant", "rings", "size", "normals", "kernel", "dtype", "shape", "device", "compiled",
            "time_ms", "peak_mem_mb", "err_vs_exact", "rmse_vs_gt", "mae_vs_gt", "ssim_vs_gt"}
    assert all(keys <= set(r) for r in records)
    ran = [r for r in records if r["time_ms"] is not None]
    sweep = [r for r in ran if r.get("sweep") == "active_fraction"]
    assert {r["skip"] for r in sweep} == {True, False} and len({r["active_fraction"] for r in sweep}) >= 3
    assert {r["skip"] for r in ran if r.get("sweep") == "scattered_tiles"} == {True, False}
    with_normals = [r for r in ran if r.get("sweep") == "normals"]
    assert {r["skip"] for r in with_normals} == {True, False} and all(r["normals"] for r in with_normals)
    assert bench.main(["--summary", str(out)]) == 0
    assert "| with normals |" in (out / "summary.md").read_text()
    ran = [r for r in ran if not r.get("sweep")]
    assert {r["variant"] for r in ran if r["op"] == "hdao"} == {"shift", "index", "unfold"}
    # Every engine in float32 and half precision; quick compiles the shift engine.
    assert {(r["variant"], r["dtype"]) for r in ran if r["op"] == "hdao"} == {
        (e, d) for e in ("shift", "index", "unfold") for d in ("float32", "float16")}
    assert {r["variant"] for r in ran if r["op"] == "hdao" and r["compiled"]} == {"shift"}
    assert all(r["first_call_ms"] > 0 for r in ran)
    assert {r["variant"] for r in ran if r["op"] == "pcf"} == {"reference", "decomposed", "gather", "fused"}
    assert {r["op"] for r in ran} == {"hdao", "pcf", "ssao", "baseline"}
    for r in ran:
        assert r["time_ms"] > 0 and r["peak_mem_mb"] >= 0
        if r["op"] in ("hdao", "pcf"):
            assert r["err_vs_exact"] is not None and r["err_vs_exact"] < 1e-3
        if r["op"] == "hdao":  # flips are counted beyond the output dtype's rounding
            assert r["differing_above"] == max(1e-5, torch.finfo(getattr(torch, r["dtype"])).eps)
            assert r["differing_fraction"] < 1e-3  # a 1e-5 bar counts float16 rounding: 0.3-1% of pixels
        if r["op"] in ("hdao", "ssao"):
            assert 0 <= r["rmse_vs_gt"] <= 1 and 0 <= r["mae_vs_gt"] <= 1 and -1 <= r["ssim_vs_gt"] <= 1
    hd = [r for r in ran if r["op"] == "hdao" and r["dtype"] == "float32"]
    assert all(r["gt_own_rmse"] < 0.005 for r in hd)
    # --resume keeps every record of a finished run and measures nothing again.
    assert bench.main(["--quick", "--out", str(out), "--cache", str(tmp_path / "cache"), "--resume"]) == 0
    again = json.loads((out / "results.json").read_text())
    assert [r["time_ms"] for r in again] == [r["time_ms"] for r in records]
    assert json.loads((out / "meta.json").read_text())["complete"] is True


def test_time_limit_leaves_the_rest_for_resume(tmp_path):
    out = tmp_path / "bench"
    args = ["--quick", "--out", str(out), "--cache", str(tmp_path / "cache")]
    assert bench.main(args + ["--time-limit", "0"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    first = json.loads((out / "results.json").read_text())
    assert not meta["complete"] and meta["configurations_left"] > 0 and (out / "results.partial.json").exists()
    assert first == []  # no configuration starts once the limit has passed
    assert bench.main(args + ["--resume"]) == 0
    done = json.loads((out / "results.json").read_text())
    assert len(done) == meta["configurations_left"] and json.loads((out / "meta.json").read_text())["complete"]
    assert not (out / "results.partial.json").exists()


def test_measure_pair_times_bursts_in_turn(monkeypatch):
    """measure_pair calls the two functions in turn, a burst of each a round, after one warm-up
    call each, and gives the median over the rounds of the bursts' medians' ratio (not the ratio
    of the overall medians), with each one's median over all its calls. A fake clock: the calls'
    durations change from round to round, as a drifting machine's would."""
    clock = [0.0]
    monkeypatch.setattr(bench.time, "perf_counter", lambda: clock[0])
    # seconds a call, per round (round 0 is the warm-up, round 4 the memory figure's call);
    # ratios a / b by round: 0.5, 0.25, 0.5
    durations = {"a": [0.0, 1.0, 3.0, 5.0, 0.0], "b": [0.0, 2.0, 12.0, 10.0, 0.0]}
    calls = []

    def call(name):
        def fn():
            round_ = 0 if calls.count(name) == 0 else 1 + (calls.count(name) - 1) // 3
            calls.append(name)
            clock[0] += durations[name][round_]
            return torch.tensor(float(len(calls)))
        return fn

    (first, second), ratio = bench.measure_pair((call("a"), call("b")), torch.device("cpu"), repeats=9,
                                                min_time=0.0, burst=3)
    # warm-ups, three rounds of three calls each, then one call each for the memory figure
    assert calls == ["a", "b"] + (["a"] * 3 + ["b"] * 3) * 3 + ["a", "b"]
    assert ratio == 0.5  # the overall medians' ratio would be 3 / 10
    assert (first[1], second[1]) == (3000.0, 10000.0)
    assert (first[3], second[3]) == (0.0, 0.0)  # the warm-ups' ms


def test_skip_shapes_sweep_each_size(tmp_path, capsys):
    """``--skip-shapes`` runs the skipping sweep at each size given, and the summary pairs each
    skip=True row with the skip=False row of its own size; a malformed value names the option."""
    out = tmp_path / "bench"
    args = ["--skip-only", "--skip-shapes", "1x64x96,2x48x64", "--repeats", "1", "--min-time", "0",
            "--out", str(out), "--cache", str(tmp_path / "cache")]
    assert bench.main(args) == 0
    records = [r for r in json.loads((out / "results.json").read_text()) if r.get("sweep")]
    assert {tuple(r["shape"]) for r in records} == {(1, 64, 96), (2, 48, 64)}
    for shape in ((1, 64, 96), (2, 48, 64)):
        mine = [r for r in records if tuple(r["shape"]) == shape]
        assert {r["skip"] for r in mine} == {True, False} and {r["sweep"] for r in mine} == set(bench.SKIP_SCENES)
        # Each skip=True row was timed with its skip=False row (measure_pair): both carry the ratio.
        for on in (r for r in mine if r["skip"]):
            off = [r for r in mine if not r["skip"] and r["sweep"] == on["sweep"]
                   and r["active_fraction"] == on["active_fraction"]]
            assert on["pair_ratio"] > 0 and on["pair_ratio"] in {r["pair_ratio"] for r in off}
    assert bench.main(["--summary", str(out)]) == 0
    rows = [line for line in (out / "summary.md").read_text().splitlines() if line.startswith("| [")]
    assert {line.split(" | ")[0] for line in rows} == {"| [1, 64, 96]", "| [2, 48, 64]"}
    capsys.readouterr()
    with pytest.raises(SystemExit):
        bench.main(["--skip-only", "--skip-shapes", "64x96"])
    assert "--skip-shapes" in capsys.readouterr().err


def test_scattered_tiles_scene_skips_exactly():
    """The sweep's scattered-tiles scene: some tiles skipped, output bit-identical to skip=False."""
    d = bench.scattered_tiles_depth(0.3, 192, 320).float()
    ao, stats = hdao(d, return_stats=True)
    assert 0.05 < stats.active_fraction < 0.9
    assert torch.equal(ao, hdao(d, skip=False))
    assert (ao < 1).any()


def test_noise_tiles_scene_keeps_its_tiles_whole():
    """The sweep's noise-tiles scene: the drawn tiles hold valleys nearly everywhere, so the block
    stage keeps nearly all their blocks; the wall elsewhere is skipped; output bit-identical."""
    d = bench.noise_tiles_depth(0.3, 192, 320).float()
    ao, stats = hdao(d, return_stats=True)
    assert 0.1 < stats.active_fraction < 0.6
    assert stats.computed_fraction > 0.8 * stats.active_fraction
    assert torch.equal(ao, hdao(d, skip=False))
    assert (ao < 1).mean(dtype=torch.float32) > 0.5 * stats.computed_fraction


def test_spheres_scene_has_few_valleys_on_its_slopes(monkeypatch):
    """The sweep's spheres scene: spheres in front of the wall, every one of them nearer than it
    (camera Z at most the wall's, a tenth less at a sphere's centre); few of the computed pixels
    are occluded (the creases); and with the pair test on (forced at this small size) the blocks
    computed are fewer, the output bit-identical."""
    from torch_hdao import hdao_skip as S
    from torch_hdao.depth import camera_z

    d = bench.spheres_depth(0.07, 192, 320).float()
    s = bench._scene(192, 320, 0)
    z = camera_z(d.double(), s.near, s.far)
    wall = float(z.max())
    assert float(z.min()) == pytest.approx(0.9 * wall, rel=0.02) and (z < wall).float().mean() > 0.05
    ao, stats = hdao(d, return_stats=True)
    assert torch.equal(ao, hdao(d, skip=False))
    assert 0.0 < float((ao < 1).float().mean()) < 0.25 * stats.computed_fraction
    monkeypatch.setattr(S, "_PAIR_TEST_PIXELS", 0)
    monkeypatch.setattr(S, "_PAIR_TEST_UP_TO", 2.0)
    monkeypatch.setattr(S, "_PIXELS_ALONE", 0)
    ao_tested, tested = hdao(d, return_stats=True)
    assert torch.equal(ao_tested, ao)
    assert tested.blocks_computed < stats.blocks_computed


def test_warm_shares_deal_each_compile_once():
    """--jobs: every configuration that compiles goes to exactly one worker, the longest first and
    to the least loaded; configurations that compile nothing go to none."""
    def config(variant, compiled=False, normals=False, op="hdao"):
        return bench.Config(op, variant, None, None, (1, 8, 8), torch.float32, compiled, normals=normals)

    configs = [config("shift", compiled=True), config("triton", normals=True), config("shift"),
               config("triton"), config("triton"), config("auto"), config("triton", op="pcf")]
    shares = bench._warm_shares(configs, 3, cuda=True)
    dealt = [c for share in shares for c in share]
    assert sorted(map(id, dealt)) == sorted(id(c) for c in configs if c.variant != "shift" or c.compiled)
    assert shares[0][0] is configs[0] and shares[1][0] is configs[1]  # Inductor, then the normals kernel
    loads = [sum(bench._compile_cost(c, True) for c in s) for s in shares]
    assert max(loads) == 120.0 and sorted(loads) == [60.0, 60.0, 120.0]
    # On the CPU the engine "auto" runs no Triton kernel.
    assert configs[5] not in [c for s in bench._warm_shares(configs, 3, cuda=False) for c in s]


def test_compile_workers_stop_at_the_deadline():
    """--jobs: the timed run waits for the compile workers until half of --time-limit, then stops
    the ones still compiling, so that it always has time left to time."""
    import signal
    import subprocess
    import sys
    import time

    quick = subprocess.Popen([sys.executable, "-c", "pass"])
    slow = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    bench._await_warm_workers([quick, slow], deadline=time.time() + 2.0)
    # The slow one was stopped (SIGTERM), not waited for; the quick one finished on its own.
    assert quick.returncode == 0 and slow.returncode == -signal.SIGTERM
