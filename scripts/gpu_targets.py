"""Issue 7's targets on CUDA, with the baselines in the same run (median of CUDA-event timings,
``torch_hdao.bench.measure``).

    python scripts/gpu_targets.py [--sweep] [--json OUT.json] [--parts hdao,baselines,pcf,skip,reduced,sources,quads] [--exact-apron]
        [--pcf-layouts 128:0:4,128:8:4]

``--sweep`` first times the Triton engine's build variants (tile or row-strip kernel, inline-asm
valley test, warps, register cap) at 1920x1080 ring 4 and keeps the fastest for the rest of the run.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import hdao, lights, pcf, scenes  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402
from torch_hdao.bench import active_fraction_depth, measure, noise_tiles_depth, scattered_tiles_depth  # noqa: E402


def timed(fn, repeats=50):
    """Median microseconds of ``fn`` by CUDA events: the benchmark's own measurement."""
    return measure(fn, torch.device("cuda"), repeats, 0.0)[1] * 1e3


def host_time(fn, calls=200):
    """Microseconds of host time per call of ``fn``, without synchronising between calls."""
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    host = (time.perf_counter() - t0) / calls * 1e6
    torch.cuda.synchronize()
    return host


def pipelined_time(fn, calls=50):
    """Microseconds a call over ``calls`` back-to-back calls between two CUDA events, with no
    synchronisation between them: where the host keeps ahead of the GPU, the GPU's time a call
    (as a loop of calls, or a harness that does not wait for each, sees it)."""
    fn()
    torch.cuda.synchronize()
    a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    a.record()
    for _ in range(calls):
        fn()
    b.record()
    torch.cuda.synchronize()
    return a.elapsed_time(b) / calls * 1e3


def do_bench_time(fn):
    """Triton's ``do_bench`` (an L2 flush before each call, CUDA events, the median) in
    microseconds: how a Triton user would time it. None where this Triton lacks it."""
    try:
        from triton.testing import do_bench

        return do_bench(fn, return_mode="median") * 1e3
    except Exception as exc:  # a measurement aid only
        print(f"do_bench failed: {type(exc).__name__}: {exc}", flush=True)
        return None


def graph_time(fn, repeats=50):
    """Median time of ``fn`` replayed as a CUDA graph: the call without its host cost (what the
    GPU needs), or None when it cannot be captured."""
    try:
        stream = torch.cuda.Stream()
        stream.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(stream):
            for _ in range(3):
                fn()
        torch.cuda.current_stream().wait_stream(stream)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            fn()
    except Exception as exc:  # a measurement aid only
        print(f"graph capture failed: {type(exc).__name__}: {exc}", flush=True)
        return None
    return timed(graph.replay, repeats)


def set_variant(variant):
    """Set triton_kernels' build settings: (layout, camera-Z copies of that layout, tile-kernel
    warps, fence, asm, row-kernel warps, register cap[, order keys[, block bounds[, factors from hdao_sources[,
    fused add-max]]]])."""
    layout, vector, TK.HDAO_WARPS, TK.HDAO_FENCE, TK.HDAO_ASM, TK.HDAO_ROWS_WARPS, TK.HDAO_MAXNREG = variant[:7]
    TK.HDAO_KEYS = variant[7] if len(variant) > 7 else TK.HDAO_KEYS
    TK.HDAO_BOUNDS = variant[8] if len(variant) > 8 else TK.HDAO_BOUNDS
    TK.HDAO_FACTORS = variant[9] if len(variant) > 9 else TK.HDAO_FACTORS
    TK.HDAO_ADDMAX = variant[10] if len(variant) > 10 else TK.HDAO_ADDMAX
    TK.HDAO_LAYOUT = layout
    if layout == "rows":
        TK.HDAO_ROWS_VECTOR = vector
    else:
        TK.VECTOR = vector


def kernel_times(fn):
    """Per-kernel CUDA time (us) of one call, from the profiler."""
    from torch.profiler import ProfilerActivity, profile

    fn()
    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        for _ in range(10):
            fn()
        torch.cuda.synchronize()
    out = {}
    for e in prof.key_averages():
        if e.device_type.name == "CUDA" or getattr(e, "self_device_time_total", 0) > 0:
            total = getattr(e, "self_device_time_total", None) or getattr(e, "self_cuda_time_total", 0)
            if total > 0:
                out[e.key[:60]] = round(total / 10, 1)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sweep", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--parts", default="hdao,baselines,pcf,skip,reduced", help="comma-separated subset to run")
    ap.add_argument("--exact-apron", action="store_true",
                    help="the row kernel's tile test on each tile's exact apron, not on block bounds (HDAO_BOUNDS)")
    ap.add_argument("--pcf-layouts", default="",
                    help="comma-separated pcf_fused layouts to time first, BLOCK:TILE_X:WARPS[:MAXNREG[:INSIDE]] "
                         "(TILE_X 0: raster order; MAXNREG 0: none; INSIDE, PCF_INSIDE: the largest N unclamped "
                         "inside the map, 0 none)")
    args = ap.parse_args()
    if args.exact_apron:
        TK.HDAO_BOUNDS = False
    dev = torch.device("cuda")
    rows = []
    s = scenes.render(1080, 1920, seed=0)
    d1 = s.depth.to(dev)
    n1 = s.normals.to(dev)
    d8, n8 = d1.expand(8, -1, -1, -1).contiguous(), n1.expand(8, -1, -1, -1).contiguous()
    kw = dict(near=s.near, far=s.far)

    def add(name, fn, repeats=50, **extra):
        # "us": each call timed alone (synchronised, as bench.measure does); "pipelined_us":
        # back-to-back calls; "do_bench_us": triton.testing.do_bench. Only the Triton rows get
        # the last two (the baselines take milliseconds a call).
        us = timed(fn, repeats)
        row = {"case": name, "us": round(us, 1), **extra}
        if "triton" in name:
            row["pipelined_us"] = round(pipelined_time(fn), 1)
            bench = do_bench_time(fn)
            row["do_bench_us"] = None if bench is None else round(bench, 1)
        rows.append(row)
        print(f"{name:72s} {us:10.1f} us  pipelined {row.get('pipelined_us')}  do_bench {row.get('do_bench_us')}",
              flush=True)
        return us

    parts = set(args.parts.split(","))
    want = hdao(d1, engine="shift", skip=False, **kw)
    want_n = hdao(d1, normals=n1, engine="shift", skip=False, **kw)
    if args.sweep and "hdao" in parts:
        # (layout, vector, tile-kernel warps, fence, asm, rows-kernel warps, register cap)
        variants = [("tile", 2, 8, 8, True, 8, None), ("rows", 1, 8, 8, True, 8, None), ("rows", 2, 8, 8, True, 8, None)]
        best = None
        for variant in variants:
            set_variant(variant)
            row = {"case": f"sweep {variant} ring4 b1 skip=False"}
            try:
                t0 = time.time()
                row["exact"] = torch.equal(hdao(d1, engine="triton", skip=False, **kw), want)
                row["exact_normals"] = torch.equal(hdao(d1, normals=n1, engine="triton", skip=False, **kw), want_n)
                row["compile_s"] = round(time.time() - t0, 1)
                kern = kernel_times(lambda: hdao(d1, engine="triton", skip=False, **kw))
                kern_n = kernel_times(lambda: hdao(d1, normals=n1, engine="triton", skip=False, **kw))
                row["kernels_us"], row["kernels_normals_us"] = kern, kern_n
                row["call_us"] = round(timed(lambda: hdao(d1, engine="triton", **kw)), 1)
                us = sum(t for k, t in kern.items() if k.startswith("hdao_"))
                if row["exact"] and row["exact_normals"] and (best is None or us < best[0]):
                    best = (us, variant)
            except Exception as exc:  # a variant this Triton cannot build
                row["error"] = f"{type(exc).__name__}: {exc}"[:300]
            rows.append(row)
            print(row, flush=True)
        if best is None:
            raise SystemExit("no variant built and matched the shift engine")
        set_variant(best[1])
        rows.append({"case": "best variant", "variant": best[1]})
        print(rows[-1], flush=True)

    if parts & {"quads", "sources", "hdao", "skip", "reduced"}:  # a PCF-only run builds no HDAO kernel
        assert torch.equal(hdao(d1, engine="triton", **kw), want)
        assert torch.equal(hdao(d1, normals=n1, engine="triton", **kw), want_n)
    if "quads" in parts:
        quads_part(add, d1, n1, d8, kw, want, want_n, rows)
    if "sources" in parts:
        sources_part(add, d1, n1, d8, kw, want, want_n, rows)
    if "hdao" in parts:
        hdao_part(add, d1, n1, d8, kw, rows)
    if "pcf" in parts:
        if args.pcf_layouts:
            pcf_layouts(args.pcf_layouts, s, dev, rows)
        pcf_part(add, s, dev, rows)
    # The HDAO baselines after PCF: torch.compile's build takes minutes, and a call cut off by the
    # device's limit in it (session 35's H100 at 365 s) then still has every target's row.
    if "baselines" in parts:
        baselines_part(add, d1, kw)
    if "skip" in parts:
        skip_part(dev, rows)
    if "reduced" in parts:
        reduced_part(add, d1, n1, d8, kw, rows)
    result = {"device": torch.cuda.get_device_name(), "torch": torch.__version__, "triton": __import__("triton").__version__,
              "date": time.strftime("%Y-%m-%d"), "rows": rows}
    print(json.dumps(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


def hdao_part(add, d1, n1, d8, kw, rows):
    add("hdao ring4 depth b1 triton skip=True (default)", lambda: hdao(d1, engine="triton", **kw))
    add("hdao ring4 depth b1 triton skip=False", lambda: hdao(d1, engine="triton", skip=False, **kw))
    add("hdao ring4 depth b8 triton skip=True", lambda: hdao(d8, engine="triton", **kw), 20)
    add("hdao ring4 depth b8 triton skip=False", lambda: hdao(d8, engine="triton", skip=False, **kw), 20)
    add("hdao ring4 normals b1 triton skip=True", lambda: hdao(d1, normals=n1, engine="triton", **kw))
    add("hdao ring4 normals b1 triton skip=False", lambda: hdao(d1, normals=n1, engine="triton", skip=False, **kw))
    for name, fn in [("depth b1", lambda: hdao(d1, engine="triton", **kw)),
                     ("normals b1", lambda: hdao(d1, normals=n1, engine="triton", **kw))]:
        host = host_time(fn)
        rows.append({"case": f"host time per call, {name} (no sync)", "us": round(host, 1)})
        print(rows[-1], flush=True)
    for name, fn in [("depth b1 skip=True", lambda: hdao(d1, engine="triton", **kw)),
                     ("depth b1 skip=False", lambda: hdao(d1, engine="triton", skip=False, **kw)),
                     ("depth b8 skip=True", lambda: hdao(d8, engine="triton", **kw)),
                     ("normals b1 skip=True", lambda: hdao(d1, normals=n1, engine="triton", **kw))]:
        us = graph_time(fn)
        rows.append({"case": f"hdao ring4 {name} triton as a CUDA graph", "us": None if us is None else round(us, 1)})
        print(rows[-1], flush=True)
    rows.append({"case": "kernels ring4 depth b1 skip=False", "kernels_us": kernel_times(lambda: hdao(d1, engine="triton", skip=False, **kw))})
    rows.append({"case": "kernels ring4 normals b1 skip=True", "kernels_us": kernel_times(lambda: hdao(d1, normals=n1, engine="triton", **kw))})
    print(rows[-2], rows[-1], flush=True)


def sources_part(add, d1, n1, d8, kw, want, want_n, rows):
    """hdao_sources' rows a step (HDAO_SOURCES_ROWS): 8 (v10, the bounds reduced over the
    program's 8 x 128 texels) against the module's default, in the same run: exactness, kernel
    times, calls and CUDA graphs, depth only, with normals and at batch 8."""
    default = TK.HDAO_SOURCES_ROWS
    for rows_a_step in dict.fromkeys((8, default)):
        TK.HDAO_SOURCES_ROWS = rows_a_step
        tag = f"sources rows {rows_a_step}"
        exact = (torch.equal(hdao(d1, engine="triton", **kw), want),
                 torch.equal(hdao(d1, normals=n1, engine="triton", **kw), want_n))
        for name, fn, reps in [("depth b1", lambda: hdao(d1, engine="triton", **kw), 50),
                               ("normals b1", lambda: hdao(d1, normals=n1, engine="triton", **kw), 50),
                               ("depth b8", lambda: hdao(d8, engine="triton", **kw), 20)]:
            add(f"hdao ring4 {name} triton skip=True, {tag}", fn, reps)
            us = graph_time(fn)
            rows.append({"case": f"hdao ring4 {name} skip=True, {tag}, as a CUDA graph", "exact": exact,
                         "us": None if us is None else round(us, 1), "kernels_us": kernel_times(fn)})
            print(rows[-1], flush=True)
    TK.HDAO_SOURCES_ROWS = default


def quads_part(add, d1, n1, d8, kw, want, want_n, rows):
    """The quad-minima test (HDAO_QUAD_MINIMA) on against off, in the same run: exactness, the
    tiles whose pairs ran, calls, CUDA graphs and kernel times, depth only, with normals and at
    batch 8 on the built-in scene, and depth only on the noise-tiles scene (every tile the block
    bounds keep holds valleys there: the test's pure cost)."""
    default = TK.HDAO_QUAD_MINIMA
    noise = noise_tiles_depth(0.3, 1080, 1920).float().to(d1.device)
    want_noise = hdao(noise, engine="shift", skip=False, **kw)
    for quads in dict.fromkeys((default, False)):  # the default first: main() compiled it already
        TK.HDAO_QUAD_MINIMA = quads
        tag = f"quad minima {quads}"
        exact = (torch.equal(hdao(d1, engine="triton", **kw), want),
                 torch.equal(hdao(d1, normals=n1, engine="triton", **kw), want_n),
                 torch.equal(hdao(noise, engine="triton", **kw), want_noise))
        for name, fn, reps in [("depth b1", lambda: hdao(d1, engine="triton", **kw), 50),
                               ("normals b1", lambda: hdao(d1, normals=n1, engine="triton", **kw), 50),
                               ("depth b8", lambda: hdao(d8, engine="triton", **kw), 20),
                               ("noise tiles depth b1", lambda: hdao(noise, engine="triton", **kw), 50)]:
            add(f"hdao ring4 {name} triton skip=True, {tag}", fn, reps)
            us = graph_time(fn)
            rows.append({"case": f"hdao ring4 {name} skip=True, {tag}, as a CUDA graph", "exact": exact,
                         "us": None if us is None else round(us, 1), "kernels_us": kernel_times(fn)})
            print(rows[-1], flush=True)
        for name, d, n in [("depth b1", d1, None), ("normals b1", d1, n1), ("noise tiles depth b1", noise, None)]:
            _, st = hdao(d, normals=n, engine="triton", return_stats=True, **kw)
            rows.append({"case": f"tiles computed, {name}, {tag}", "tiles_computed": st.tiles_computed,
                         "tiles_total": st.tiles_total})
            print(rows[-1], flush=True)
    TK.HDAO_QUAD_MINIMA = default


def reduced_part(add, d1, n1, d8, kw, rows):
    """precision="reduced" against the exact Triton engine in the same run: call, CUDA graph and
    kernels, depth only, with normals and at batch 8; and how far its AO lies from the exact one."""
    for name, d, n, reps in [("depth b1", d1, None, 50), ("normals b1", d1, n1, 50), ("depth b8", d8, None, 20)]:
        for precision in ("exact", "reduced"):
            fn = lambda d=d, n=n, p=precision: hdao(d, normals=n, engine="triton", precision=p, **kw)  # noqa: E731
            add(f"hdao ring4 {name} triton precision={precision}", fn, reps)
            us = graph_time(fn)
            rows.append({"case": f"hdao ring4 {name} precision={precision} as a CUDA graph",
                         "us": None if us is None else round(us, 1), "kernels_us": kernel_times(fn)})
            print(rows[-1], flush=True)
        exact = hdao(d, normals=n, engine="triton", **kw)
        red = hdao(d, normals=n, engine="triton", precision="reduced", **kw)
        rows.append({"case": f"reduced vs exact AO, {name}", "max_abs": float((red - exact).abs().max()),
                     "differing_fraction": float(((red - exact).abs() > 1e-5).float().mean()),
                     "only_darker": bool((red <= exact).all())})
        print(rows[-1], flush=True)


def baselines_part(add, d1, kw):
    add("hdao ring4 depth b1 shift eager skip=False", lambda: hdao(d1, engine="shift", skip=False, **kw), 10)
    add("hdao ring4 depth b1 shift eager skip=True", lambda: hdao(d1, engine="shift", **kw), 10)
    comp = torch.compile(hdao, fullgraph=True, dynamic=False)
    add("hdao ring4 depth b1 shift torch.compile", lambda: comp(d1, engine="shift", **kw), 20)
    add("hdao ring4 depth b1 unfold eager skip=False", lambda: hdao(d1, engine="unfold", skip=False, **kw), 5)


# The PCF target's filter: 8x8 Gaussian, with the bias its scene needs.
PCF_TARGET = dict(size=8, kernel="gaussian", depth_bias=2e-4)


def pcf_inputs(s, dev):
    """The PCF target's inputs for scene ``s`` on ``dev``: the default light's 2048 x 2048 shadow
    map and the receivers' light-space uvz."""
    light = scenes.default_light_view_proj()
    sm = scenes.render_shadow_map(s, light, size=2048).to(dev)
    return sm, lights.light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, light).to(dev)


def pcf_part(add, s, dev, rows):
    # PCF 8x8 Gaussian at 1920x1080 receivers.
    sm, uvz = pcf_inputs(s, dev)
    pk = PCF_TARGET
    err = float((pcf(sm, uvz, method="triton", **pk) - pcf(sm, uvz, method="gather", skip=False, **pk)).abs().max())
    rows.append({"case": "pcf 8x8 triton vs gather skip=False, max abs", "err": err})
    print(rows[-1], flush=True)
    add("pcf 8x8 gaussian triton skip=True", lambda: pcf(sm, uvz, method="triton", **pk))
    add("pcf 8x8 gaussian triton skip=False", lambda: pcf(sm, uvz, method="triton", skip=False, **pk))
    us = graph_time(lambda: pcf(sm, uvz, method="triton", **pk))
    rows.append({"case": "pcf 8x8 gaussian triton skip=True as a CUDA graph", "us": None if us is None else round(us, 1)})
    print(rows[-1], flush=True)
    add("pcf 8x8 gaussian gather eager", lambda: pcf(sm, uvz, method="gather", **pk), 10)
    rows.append({"case": "kernels pcf 8x8 triton skip=True", "kernels_us": kernel_times(lambda: pcf(sm, uvz, method="triton", **pk))})
    print(rows[-1], flush=True)


def set_pcf_layout(layout):
    """BLOCK:TILE_X:WARPS[:MAXNREG[:INSIDE]] into PCF_BLOCK, PCF_TILE_X, PCF_WARPS, PCF_MAXNREG (0:
    none) and PCF_INSIDE; the fields left out keep the module's values. (Session 40 took out
    PCF_VECTOR and PCF_ROW_FENCE, the fourth and sixth fields before.)"""
    fields = [int(f) for f in layout.split(":")]
    if len(fields) > 5:
        raise SystemExit(f"--pcf-layouts: {layout} has more than 5 fields")
    TK.PCF_BLOCK, TK.PCF_TILE_X, TK.PCF_WARPS = fields[:3]
    if len(fields) > 3:
        TK.PCF_MAXNREG = fields[3] or None
    if len(fields) > 4:
        TK.PCF_INSIDE = fields[4]


def pcf_layouts(layouts, s, dev, rows):
    """pcf_fused's layouts (set_pcf_layout): each one's kernel times and call,
    and whether its output is the first layout's bit for bit; the fastest exact one is kept for
    the rest of the run."""
    sm, uvz = pcf_inputs(s, dev)
    pk = PCF_TARGET
    want = pcf(sm, uvz, method="gather", skip=False, **pk)
    best = first = None
    defaults = TK.PCF_MAXNREG, TK.PCF_INSIDE
    for layout in layouts.split(","):
        TK.PCF_MAXNREG, TK.PCF_INSIDE = defaults
        set_pcf_layout(layout)
        got = pcf(sm, uvz, method="triton", **pk)
        first = got if first is None else first
        err = float((got - want).abs().max())
        kern = kernel_times(lambda: pcf(sm, uvz, method="triton", **pk))
        fused = sum(t for k, t in kern.items() if k.startswith("pcf_fused"))
        rows.append({"case": f"pcf 8x8 gaussian layout {layout} skip=True", "err": err,
                     "equals_first_layout": bool(torch.equal(got, first)), "kernels_us": kern,
                     "call_us": round(timed(lambda: pcf(sm, uvz, method="triton", **pk)), 1),
                     "graph_us": graph_time(lambda: pcf(sm, uvz, method="triton", **pk))})
        print(rows[-1], flush=True)
        if err < 1e-6 and (best is None or fused < best[0]):
            best = (fused, layout)
    if best is None:
        raise SystemExit("no PCF layout matched the gather method within 1e-6")
    TK.PCF_MAXNREG, TK.PCF_INSIDE = defaults
    set_pcf_layout(best[1])
    rows.append({"case": "pcf best layout", "layout": best[1]})
    print(rows[-1], flush=True)


def skip_part(dev, rows):
    # Skipping against the active fraction (1920x1080, ring 4, depth only): the bench's columns,
    # scattered-tiles and noise-tiles scenes; then the shift engine on the scattered tiles.
    scenes_ = [(f"columns {frac}", active_fraction_depth(frac, 1080, 1920)) for frac in (0.1, 0.3, 0.5, 1.0)]
    scenes_ += [("scattered tiles", scattered_tiles_depth(0.3, 1080, 1920)), ("noise tiles", noise_tiles_depth(0.3, 1080, 1920))]
    for name, depth in scenes_:
        dd = depth.float().to(dev)
        _, st = hdao(dd, return_stats=True)
        assert torch.equal(hdao(dd, engine="triton"), hdao(dd, engine="triton", skip=False))
        on = timed(lambda: hdao(dd, engine="triton"))
        off = timed(lambda: hdao(dd, engine="triton", skip=False))
        g_on = graph_time(lambda: hdao(dd, engine="triton"))
        g_off = graph_time(lambda: hdao(dd, engine="triton", skip=False))
        by_on = {k: t for k, t in kernel_times(lambda: hdao(dd, engine="triton")).items() if k.startswith("hdao_")}
        by_off = {k: t for k, t in kernel_times(lambda: hdao(dd, engine="triton", skip=False)).items()
                  if k.startswith("hdao_")}
        k_on, k_off = sum(by_on.values()), sum(by_off.values())
        rows.append({"case": f"skip sweep {name} active={st.active_fraction:.2f}", "skip_us": round(on, 1), "full_us": round(off, 1),
                     "ratio": round(on / off, 3), "kernels_skip_us": round(k_on, 1), "kernels_full_us": round(k_off, 1),
                     "kernel_ratio": round(k_on / k_off, 3), "kernels_skip": by_on, "kernels_full": by_off,
                     "graph_ratio": None if g_on is None or g_off is None else round(g_on / g_off, 3)})
        print(rows[-1], flush=True)
        print(f"skip sweep {name}: active tiles {st.active_fraction:.2f}: skip {on:.1f} us, full {off:.1f} us, "
              f"ratio {on / off:.2f}", flush=True)
    dd = scenes_[4][1].float().to(dev)
    _, st = hdao(dd, engine="shift", return_stats=True)
    assert torch.equal(hdao(dd, engine="shift"), hdao(dd, engine="shift", skip=False))
    on, off = timed(lambda: hdao(dd, engine="shift")), timed(lambda: hdao(dd, engine="shift", skip=False))
    rows.append({"case": f"skip sweep scattered tiles, shift engine, pixels computed {st.computed_fraction:.3f}",
                 "skip_us": round(on, 1), "full_us": round(off, 1), "ratio": round(on / off, 3)})
    print(rows[-1], flush=True)


if __name__ == "__main__":
    main()
