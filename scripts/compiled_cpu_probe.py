"""What a compiled CPU kernel would do for HDAO (session 39): the valley sums of ring 4, depth only,
as a Numba loop over rows of pixels, against the shift engine in the same process, and what skipping
would then cost. Numba is not a dependency of the package: ``pip install numba`` first.

The kernel tests each distinct pair of texels once per pixel, the spec's comparisons on one float32
subtraction each, and adds the pair's integer weight units, so its sums are the shift engine's bit
for bit (checked first). It runs on runs of tiles (``TILE_SIZE``) along a row of tiles: whole rows of
the image for skip=False, the runs of active tiles (``hdao_skip.active_tiles``, the torch engines'
exact tile test) for skip=True. Everything around the sums (camera Z, padding, the epilogue) is the
torch code of ``hdao``. Timings: median of ``--calls`` wall-clock calls, alternated.

    python scripts/compiled_cpu_probe.py [--shape 1080x1920] [--scenes noise,s6,sph,sph2,scene] [--calls 9]
"""

import argparse
import inspect
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

try:
    import numba
except ImportError:
    sys.exit("compiled_cpu_probe.py needs Numba: pip install numba")

from skip_ratio import SCENES  # noqa: E402
from torch_hdao import hdao  # noqa: E402
from torch_hdao import hdao_engines as E  # noqa: E402
from torch_hdao import hdao_skip as S  # noqa: E402
from torch_hdao.depth import camera_z  # noqa: E402
from torch_hdao.pattern import default_kernel_scale, distinct_pairs, valley_pairs  # noqa: E402


@numba.njit(parallel=True, boundscheck=False)
def _units_on_runs(src, mdx, mdy, tdx, tdy, weights, reach, accept, reject, runs, tile, h, w, out):
    """Valley units of the pixels of each run (image, tile row, first tile, end tile) of tiles.
    The indices are unsigned so that Numba drops its negative-index wraparound and LLVM vectorises
    the innermost loop over a row's pixels."""
    for t in numba.prange(runs.shape[0]):
        img = runs[t, 0]
        y0 = runs[t, 1] * tile
        x0 = runs[t, 2] * tile
        y1 = min(y0 + tile, h)
        x1 = min(runs[t, 3] * tile, w)
        nx = x1 - x0
        plane = src[img]
        row = np.empty(nx, dtype=np.int32)
        for y in range(y0, y1):
            row[:] = 0
            cy = np.uintp(y + reach)
            cx = x0 + reach
            for p in range(mdx.shape[0]):
                ay = np.uintp(y + reach + mdy[p])
                by = np.uintp(y + reach + tdy[p])
                ax = cx + mdx[p]
                bx = cx + tdx[p]
                weight = weights[p]
                for i in range(nx):
                    c = plane[cy, np.uintp(cx + i)]
                    da = c - plane[ay, np.uintp(ax + i)]
                    db = c - plane[by, np.uintp(bx + i)]
                    ok = (np.int32(da > accept) & np.int32(da < reject) & np.int32(db > accept)
                          & np.int32(db < reject))
                    row[np.uintp(i)] += weight * ok
            for i in range(nx):
                out[img, y, x0 + i] = row[i]


def _runs(active: torch.Tensor) -> np.ndarray:
    """The runs of consecutive active tiles along each row of tiles: (image, row, start, end)."""
    a = active.to(torch.int8)
    edges = torch.diff(torch.nn.functional.pad(a, (1, 1)), dim=2)
    starts = (edges == 1).nonzero()
    ends = (edges == -1).nonzero()
    return torch.cat([starts, ends[:, 2:]], 1).numpy().astype(np.int64)


# hdao's own defaults, so that the probe's call is hdao's default call.
_DEFAULT = {name: p.default for name, p in inspect.signature(hdao).parameters.items()}


def compiled_hdao(depth, skip, tile_runs=None, near=_DEFAULT["near"], far=_DEFAULT["far"],
                  accept=_DEFAULT["accept_radius"], reject=_DEFAULT["reject_radius"], intensity=_DEFAULT["intensity"]):
    """``hdao(depth, near=near, far=far)`` (ring 4, depth only) with the sums from the kernel.
    ``tile_runs``: None for rows of the image (skip=False) or the active tiles' runs (skip=True);
    an int k cuts every row of tiles into runs of k tiles, all computed (the layout's own cost)."""
    b, _, h, w = depth.shape
    z = camera_z(depth, near, far)[:, 0]
    pairs = valley_pairs(4, default_kernel_scale(h, w))
    reach = pairs.reach
    texel_pairs, units = distinct_pairs(pairs)
    mdx, mdy, tdx, tdy = (np.array([pair[i][j] for pair in texel_pairs], np.int64) for i in (0, 1) for j in (0, 1))
    weights = np.array(units, np.int32)
    acc, rej = torch.tensor(accept), torch.tensor(reject)
    tile = S.TILE_SIZE
    th, tw = -(-h // tile), -(-w // tile)
    padded = E.pad_edge(z, reach, reach, reach, reach).contiguous()
    if skip:
        runs = _runs(S.active_tiles([z], reach, acc, rej, tile))
    else:
        step = tw if tile_runs is None else tile_runs
        runs = np.array([(i, r, x, min(x + step, tw)) for i in range(b) for r in range(th) for x in range(0, tw, step)],
                        np.int64)
    out = torch.zeros(b, h, w)
    _units_on_runs(padded.numpy(), mdx, mdy, tdx, tdy, weights, reach, np.float32(accept), np.float32(reject), runs,
                   tile, h, w, out.numpy())
    occlusion = out / torch.tensor(2.0 * pairs.total_units) * torch.tensor(intensity)
    return (1.0 - occlusion.clamp(0.0, 1.0))[:, None]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shape", default="1080x1920")
    ap.add_argument("--scenes", default="noise,s6,sph,sph2,scene")
    ap.add_argument("--calls", type=int, default=9)
    args = ap.parse_args()
    h, w = map(int, args.shape.split("x"))
    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads; torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads; {args.shape}, ring 4, depth only, float32", flush=True)

    def median(fn):
        times = []
        for _ in range(args.calls):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return sorted(times)[args.calls // 2] * 1e3

    for name in args.scenes.split(","):
        d = SCENES[name](h, w).float()
        want = hdao(d, engine="shift", skip=False)
        for skip in (False, True):
            assert torch.equal(compiled_hdao(d, skip), want), (name, skip)
        assert torch.equal(compiled_hdao(d, False, tile_runs=1), want)
        z = camera_z(d, 0.1, 1000.0)[:, 0]
        reach = valley_pairs(4, default_kernel_scale(h, w)).reach
        active = S.active_tiles([z], reach, torch.tensor(0.00312), torch.tensor(0.43), S.TILE_SIZE)
        cases = {"shift skip=False": lambda: hdao(d, engine="shift", skip=False),
                 "shift skip=True": lambda: hdao(d, engine="shift"),
                 "kernel, image rows": lambda: compiled_hdao(d, False),
                 "kernel, every tile alone": lambda: compiled_hdao(d, False, tile_runs=1),
                 "kernel, active runs": lambda: compiled_hdao(d, True)}
        times = {case: [] for case in cases}
        for _ in range(args.calls):  # the cases alternated, call by call
            for case, fn in cases.items():
                t = time.perf_counter()
                fn()
                times[case].append(time.perf_counter() - t)
        ms = {case: sorted(v)[args.calls // 2] * 1e3 for case, v in times.items()}
        print(f"{name:6s} tiles the tile test leaves {float(active.float().mean()):.3f}  " + "  ".join(f"{case} {v:.2f}" for case, v in ms.items())
              + f"  | ratio shift {ms['shift skip=True'] / ms['shift skip=False']:.3f}"
              f" kernel {ms['kernel, active runs'] / ms['kernel, image rows']:.3f}", flush=True)


if __name__ == "__main__":
    main()
