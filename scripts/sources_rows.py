"""hdao_sources' rows a step (``HDAO_SOURCES_ROWS``) on CUDA, in one run (session 28): for each
value, exactness against the shift engine (the built-in scene depth only and with normals, the
noise tiles), each kernel's time, the call and the CUDA graph, depth only and with normals at
1920x1080, ring 4, skip=True. With normals ``hdao_sources`` took 56.6 us on the H100 (session 27),
the largest cost of that call; more rows a step give each thread more independent loads
(more registers: 60, 96 and 140 for 1, 2 and 4 with normals, ``compile_report.py --sources``).

    python scripts/sources_rows.py [--rows 1,2,4] [--json OUT.json]
"""

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gpu_targets import graph_time, kernel_times, pipelined_time, timed  # noqa: E402

from torch_hdao import hdao, scenes  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402
from torch_hdao.bench import noise_tiles_depth  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", default="1,2,4")
    ap.add_argument("--json")
    args = ap.parse_args()
    s = scenes.render(1080, 1920, seed=0)
    d, n = s.depth.cuda(), s.normals.cuda()
    kw = dict(near=s.near, far=s.far)
    noise = noise_tiles_depth(0.3, 1080, 1920).float().cuda()
    want = hdao(d, engine="shift", skip=False, **kw)
    want_n = hdao(d, normals=n, engine="shift", skip=False, **kw)
    want_noise = hdao(noise, engine="shift", skip=False, **kw)
    default = TK.HDAO_SOURCES_ROWS
    rows = []
    for value in [int(v) for v in args.rows.split(",")] + [default]:
        TK.HDAO_SOURCES_ROWS = value
        exact = (torch.equal(hdao(d, engine="triton", **kw), want),
                 torch.equal(hdao(d, normals=n, engine="triton", **kw), want_n),
                 torch.equal(hdao(noise, engine="triton", **kw), want_noise),
                 torch.equal(hdao(d, normals=n, engine="triton", skip=False, **kw), want_n))
        for name, fn in [("depth b1", lambda: hdao(d, engine="triton", **kw)),
                         ("normals b1", lambda: hdao(d, normals=n, engine="triton", **kw))]:
            row = {"rows_a_step": value, "case": name, "exact": exact, "kernels_us": kernel_times(fn),
                   "call_us": round(timed(fn), 1), "pipelined_us": round(pipelined_time(fn), 1),
                   "graph_us": graph_time(fn)}
            rows.append(row)
            print(row, flush=True)
    TK.HDAO_SOURCES_ROWS = default
    out = {"device": torch.cuda.get_device_name(), "torch": torch.__version__, "rows": rows}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
