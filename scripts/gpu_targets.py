"""Issue 7's targets on CUDA, with the baselines in the same run (median of CUDA-event timings).

    python scripts/gpu_targets.py > targets.txt
"""

import json
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import hdao, pcf, scenes  # noqa: E402
from torch_hdao.bench import active_fraction_depth  # noqa: E402


def timed(fn, repeats=50):
    for _ in range(3):
        fn()
    torch.cuda.synchronize()
    times = []
    for _ in range(repeats):
        a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        a.record()
        fn()
        b.record()
        torch.cuda.synchronize()
        times.append(a.elapsed_time(b) * 1e3)
    return statistics.median(times)


def main():
    dev = torch.device("cuda")
    rows = []
    s = scenes.render(1080, 1920, seed=0)
    d1 = s.depth.to(dev)
    n1 = s.normals.to(dev)
    d8, n8 = d1.expand(8, -1, -1, -1).contiguous(), n1.expand(8, -1, -1, -1).contiguous()

    def add(name, fn, repeats=50):
        us = timed(fn, repeats)
        rows.append({"case": name, "us": us})
        print(f"{name:70s} {us:10.1f} us", flush=True)

    kw = dict(near=s.near, far=s.far)
    add("hdao ring4 depth b1 triton skip=True (default)", lambda: hdao(d1, engine="triton", **kw))
    add("hdao ring4 depth b1 triton skip=False", lambda: hdao(d1, engine="triton", skip=False, **kw))
    add("hdao ring4 depth b8 triton skip=True", lambda: hdao(d8, engine="triton", **kw), 20)
    add("hdao ring4 depth b8 triton skip=False", lambda: hdao(d8, engine="triton", skip=False, **kw), 20)
    add("hdao ring4 normals b1 triton skip=True", lambda: hdao(d1, normals=n1, engine="triton", **kw))
    add("hdao ring4 normals b1 triton skip=False", lambda: hdao(d1, normals=n1, engine="triton", skip=False, **kw))
    add("hdao ring4 depth b1 shift eager skip=False", lambda: hdao(d1, engine="shift", skip=False, **kw), 10)
    add("hdao ring4 depth b1 shift eager skip=True", lambda: hdao(d1, engine="shift", **kw), 10)
    comp = torch.compile(hdao, fullgraph=True, dynamic=False)
    add("hdao ring4 depth b1 shift torch.compile", lambda: comp(d1, engine="shift", **kw), 20)
    add("hdao ring4 depth b1 unfold eager skip=False", lambda: hdao(d1, engine="unfold", skip=False, **kw), 5)
    # Kernel alone (the valley sums), to separate it from the torch prologue and epilogue.
    from torch_hdao import hdao_engines as E
    from torch_hdao.depth import camera_z
    from torch_hdao.pattern import default_kernel_scale, valley_pairs
    from torch_hdao.triton_kernels import valley_units_triton
    z = camera_z(d1, s.near, s.far, dtype=torch.float32)[:, 0]
    pairs = valley_pairs(4, default_kernel_scale(1080, 1920))
    acc, rej = torch.tensor(0.00312, device=dev), torch.tensor(0.43, device=dev)
    add("valley-sum kernel alone b1 (no skip)", lambda: valley_units_triton([z], pairs, acc, rej, None, E.TILE_SIZE))
    # PCF 8x8 Gaussian at 1920x1080 receivers.
    light = scenes.default_light_view_proj()
    sm = scenes.render_shadow_map(s, light, size=2048).to(dev)
    from torch_hdao import lights
    uvz = lights.light_space_uvz(s.camera_z, s.intrinsics, s.cam_to_world, light).to(dev)
    add("pcf 8x8 gaussian triton skip=True", lambda: pcf(sm, uvz, size=8, kernel="gaussian", depth_bias=2e-4, method="triton"))
    add("pcf 8x8 gaussian triton skip=False", lambda: pcf(sm, uvz, size=8, kernel="gaussian", depth_bias=2e-4, method="triton", skip=False))
    add("pcf 8x8 gaussian gather eager", lambda: pcf(sm, uvz, size=8, kernel="gaussian", depth_bias=2e-4, method="gather"), 10)
    # Skipping against the active fraction (1920x1080, ring 4, depth only).
    for frac in (0.1, 0.3, 0.5, 1.0):
        dd = active_fraction_depth(frac, 1080, 1920).float().to(dev)
        _, st = hdao(dd, return_stats=True)
        on = timed(lambda: hdao(dd, engine="triton"))
        off = timed(lambda: hdao(dd, engine="triton", skip=False))
        rows.append({"case": f"skip sweep active={st.active_fraction:.2f}", "skip_us": on, "full_us": off, "ratio": on / off})
        print(f"skip sweep: active tiles {st.active_fraction:.2f}: skip {on:.1f} us, full {off:.1f} us, ratio {on / off:.2f}", flush=True)
    print(json.dumps({"device": torch.cuda.get_device_name(), "torch": torch.__version__, "rows": rows}))


if __name__ == "__main__":
    main()
