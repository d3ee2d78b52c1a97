"""Benchmark: run time against error, for every engine and method, on the device it runs on.

    python -m torch_hdao.bench --quick --out out/bench       # under a minute on a 2-core CPU
    python -m torch_hdao.bench --out out/bench               # the full matrix (long on a CPU)

Writes ``results.json`` (a list of records), ``results.csv``, ``results.md`` and a plot
``pareto_<device>.png`` (time, log scale, against error, with the Pareto front) into ``--out``.

Timing: median over repeated calls after warm-up (CUDA: events after a synchronise). Memory: on
CUDA the peak of ``torch.cuda.max_memory_allocated`` above the inputs; on the CPU the peak growth
of the process's resident set, sampled every 0.2 ms (large tensors are mmap'd, so it tracks them).
Errors: ``err_vs_exact`` is the max abs difference from the float64 evaluation of the spec (HDAO
with the shift engine in float64, PCF with the reference method in float64, whose equality with the
tests' independent float64 references is what the test suite checks); AO records also have RMSE,
MAE and SSIM against ray-traced cosine-weighted AO of the built-in scene (``groundtruth.py``).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch

from . import __version__, lights, metrics, scenes
from .depth import camera_z, depth_buffer
from .groundtruth import scene_ground_truth
from .hdao import hdao
from .pcf import pcf
from .reduced import scene_flips
from .ssao import ssao

GT_RAYS = 1600
GT_DISTANCE = 0.5  # world units, about the sample's reject radius (0.43 in camera Z)


@dataclass
class Config:
    op: str
    variant: str
    fn: Callable[[], torch.Tensor]
    exact: Callable[[], torch.Tensor] | None
    shape: tuple[int, int, int]
    dtype: torch.dtype
    compiled: bool
    rings: int | None = None
    size: int | None = None
    normals: bool | None = None
    kernel: str | None = None
    gt: torch.Tensor | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    # precision="reduced": the valley flips against the exact test (torch_hdao.reduced.valley_flips)
    flips: Callable[[], dict[str, int]] | None = None
    # Two configurations of one key are timed together, in turn (measure_pair): their
    # records get "pair_ratio", the first one's time over the second's.
    pair: str | None = None


class _RssSampler:
    """Peak resident-set growth during a block (CPU memory)."""

    def __init__(self) -> None:
        self.page = os.sysconf("SC_PAGE_SIZE")

    def rss(self) -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * self.page

    def __enter__(self):
        self.base = self.peak = self.rss()
        self._stop = False

        def run():
            while not self._stop:
                self.peak = max(self.peak, self.rss())
                time.sleep(0.0002)

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self._stop = True
        self.thread.join()
        self.peak = max(self.peak, self.rss())

    @property
    def extra_mb(self) -> float:
        return (self.peak - self.base) / 2**20


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn: Callable[[], torch.Tensor], device: torch.device) -> tuple[torch.Tensor, float]:
    """One call of ``fn``: its output and ms (CUDA events on a GPU)."""
    if device.type == "cuda":
        a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        a.record()
        out = fn()
        b.record()
        torch.cuda.synchronize(device)
        return out, a.elapsed_time(b)
    t0 = time.perf_counter()
    out = fn()
    return out, (time.perf_counter() - t0) * 1e3


def _first_call(fn: Callable[[], torch.Tensor], device: torch.device) -> tuple[torch.Tensor, float]:
    """The warm-up call: its output and ms (the compilation's too, where nothing compiled ``fn``
    before)."""
    first = time.perf_counter()
    out = fn()
    _sync(device)
    return out, (time.perf_counter() - first) * 1e3


def measure(fn: Callable[[], torch.Tensor], device: torch.device, repeats: int, min_time: float
            ) -> tuple[torch.Tensor, float, float, float]:
    """(output, median ms, peak extra MB, first call's ms) of ``fn``; the first call is the warm-up
    (and the compilation, where nothing compiled it before)."""
    out, first_ms = _first_call(fn, device)
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < repeats or (time.perf_counter() - start < min_time and len(times) < 50):
        out, ms = _timed(fn, device)
        times.append(ms)
    held = [out]
    del out
    out, peak = _peak_call(fn, device, held)
    return out, statistics.median(times), peak, first_ms


def measure_pair(fns: tuple[Callable[[], torch.Tensor], Callable[[], torch.Tensor]], device: torch.device,
                 repeats: int, min_time: float, burst: int = 3
                 ) -> tuple[list[tuple[torch.Tensor, float, float, float]], float]:
    """:func:`measure` of two functions timed in turn, ``burst`` calls of one and then of the
    other a round (both warmed up first), and the median over the rounds of the first's median
    over the second's. On a machine whose speed drifts (a shared VM), a ratio of two bursts made
    back to back moves far less than one of two medians taken seconds apart; in bursts (not call
    by call), only a burst's first call runs in the caches the other function left (on the 2-core
    CPU, skip=True called straight after skip=False took 10-25% longer). Returns each one's
    (output, median ms over all its calls, peak extra MB, first call's ms), and that ratio."""
    outs, first_ms = (list(v) for v in zip(*(_first_call(fn, device) for fn in fns)))
    times: tuple[list[float], list[float]] = ([], [])
    ratios = []
    start = time.perf_counter()
    while len(times[0]) < repeats or (time.perf_counter() - start < 2 * min_time and len(times[0]) < 50):
        medians = []
        for index, (fn, ts) in enumerate(zip(fns, times)):
            round_ms = []
            for _ in range(burst):
                outs[index], ms = _timed(fn, device)
                round_ms.append(ms)
            ts.extend(round_ms)
            medians.append(statistics.median(round_ms))
        ratios.append(medians[0] / medians[1])
    results = []
    for index, (fn, ts, first) in enumerate(zip(fns, times, first_ms)):
        held = [outs[index]]
        outs[index] = None
        out, peak = _peak_call(fn, device, held)
        results.append((out, statistics.median(ts), peak, first))
    return results, statistics.median(ratios)


def _peak_call(fn: Callable[[], torch.Tensor], device: torch.device, held: list[torch.Tensor]
               ) -> tuple[torch.Tensor, float]:
    """One more call of ``fn`` and its peak extra memory (MB): CUDA's peak allocation over what
    was allocated with its last output still held, or the CPU's resident-set growth once that
    output is let go. ``held`` holds the only reference to the last output; it is emptied."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
        held.clear()
        out = fn()
        torch.cuda.synchronize(device)
        peak = (torch.cuda.max_memory_allocated(device) - base) / 2**20
    else:
        held.clear()
        with _RssSampler() as s:
            out = fn()
        peak = s.extra_mb
    return out, max(0.0, peak)


def _device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def build_configs(args: argparse.Namespace, device: torch.device, cache: Path) -> list[Config]:
    """The benchmark matrix (``--quick`` is a subset that still covers every engine and method)."""
    if args.quick:
        shapes = [(1, 144, 192)]
        rings_list, pcf_sizes = [1, 4], [2, 8]
        dtypes = [torch.float32, torch.float16]
    else:
        shapes = [(1, 480, 640), (1, 1080, 1920), (8, 480, 640)]
        rings_list, pcf_sizes = [1, 2, 3, 4], [2, 4, 8, 16]
        dtypes = [torch.float32, torch.float16, torch.bfloat16]
    hdao_engines = ["shift", "index", "unfold"] + (["triton", "triton-reduced"] if device.type == "cuda" else [])

    def compiled_modes(rings: int | None = None, size: int | None = None, normals: bool = False,
                       method: str = "", kernel: str = "", first_shape: bool = True,
                       dtype: torch.dtype = torch.float32) -> list[bool]:
        # Compiling costs seconds to tens of seconds a configuration on a CPU: --quick compiles
        # one HDAO and one PCF configuration; "all" (the default) everything everywhere (about two
        # hours on a 2-core CPU); "first-shape" every float32
        # configuration at the first shape and, in half precision, ring 4; "few" ring 4 depth only
        # and PCF 8x8 Gaussian gather at every shape (what one device call can compile).
        few = (rings == 4 and not normals) or (size == 8 and method == "gather" and kernel == "gaussian")
        if args.quick or args.compile == "few":
            return [False, True] if few else [False]
        if args.compile == "none":
            return [False]
        if args.compile == "all":
            return [False, True]
        return [False, True] if first_shape and (dtype == torch.float32 or rings == 4) else [False]

    configs: list[Config] = []
    # Every closure below binds its shape's tensors as default arguments: they run after the
    # whole matrix is built.
    for shape_index, (b, h, w) in enumerate(shapes):
        first = shape_index == 0
        scene = scenes.render(h, w, seed=0, dtype=torch.float64)
        if not args.pcf_only:  # (the ground truth, HDAO, SSAO and the blur baseline)
            gt, gt_rmse = scene_ground_truth(scene, rays=GT_RAYS, max_distance=GT_DISTANCE, cache_dir=cache)
            gt_b = gt.to(device).expand(b, 1, h, w)
            depth64 = scene.depth.to(device).expand(b, 1, h, w).contiguous()
            normals64 = scene.normals.to(device).expand(b, 3, h, w).contiguous()
            z64 = scene.camera_z.to(device).expand(b, 1, h, w).contiguous()
            k64 = scene.intrinsics.to(device).expand(b, 3, 3)
            near, far = scene.near, scene.far
            for normals in (False, True):
                for rings in rings_list:
                    exact_cache: dict[Any, torch.Tensor] = {}
                    flips = functools.partial(scene_flips, scene, rings, normals)
                    if device.type != "cuda":  # the reduced test runs on CUDA only; its flip rate anywhere
                        configs.append(Config("hdao", "reduced-flips", None, None, (b, h, w), torch.float32, False,
                                              rings=rings, normals=normals, flips=flips))

                    def exact(dtype, rings=rings, normals=normals, exact_cache=exact_cache, depth64=depth64,
                              normals64=normals64, near=near, far=far):
                        """float64 evaluation of the same (dtype-rounded) inputs: the computation's error."""
                        if dtype not in exact_cache:
                            d = depth64.to(dtype).double()
                            n = normals64.to(dtype).double() if normals else None
                            exact_cache[dtype] = hdao(d, normals=n, rings=rings, near=near, far=far, engine="shift")
                        return exact_cache[dtype]

                    for engine in hdao_engines:
                        for dtype in dtypes:
                            if engine == "triton-reduced" and dtype != torch.float32:
                                continue
                            for compiled in compiled_modes(rings=rings, normals=normals, first_shape=first, dtype=dtype):
                                if compiled and args.quick and (engine != "shift" or dtype != torch.float32):
                                    continue  # --quick compiles one engine: under a minute from cold caches
                                if compiled and engine.startswith("triton"):  # hdao refuses it under torch.compile
                                    configs.append(Config("hdao", engine, None, None, (b, h, w), dtype, compiled,
                                                          rings=rings, normals=normals,
                                                          extra={"skipped": "engine='triton' is a compiled kernel: "
                                                                 "torch.compile refuses it"}))
                                    continue
                                if engine == "unfold" and b * h * w * 160 * 4 * 6 > args.memory_limit_gb * 2**30:
                                    configs.append(Config("hdao", engine, None, None, (b, h, w), dtype, compiled, rings=rings,
                                                          normals=normals, extra={"skipped": "unfold stack over --memory-limit-gb"}))
                                    continue
                                d, n = depth64.to(dtype), normals64.to(dtype)
                                base = hdao
                                if compiled:
                                    base = torch.compile(hdao, fullgraph=True, dynamic=False)

                                reduced = engine == "triton-reduced"

                                def fn(base=base, d=d, n=n, rings=rings, normals=normals, near=near, far=far,
                                       engine="triton" if reduced else engine, precision="reduced" if reduced else "exact"):
                                    return base(d, normals=n if normals else None, rings=rings, near=near, far=far, engine=engine,
                                                precision=precision)

                                configs.append(Config("hdao", engine, fn, lambda dtype=dtype, exact=exact: exact(dtype),
                                                      (b, h, w), dtype, compiled, rings=rings,
                                                      normals=normals, gt=gt_b, extra={"gt_own_rmse": gt_rmse},
                                                      flips=flips if reduced else None))
            for samples in (8, 16, 32):
                def fn(samples=samples, z32=z64.float(), k32=k64.float()):
                    return ssao(z32, k32, samples=samples, radius=GT_DISTANCE)

                configs.append(Config("ssao", f"sphere{samples}", fn, None, (b, h, w), torch.float32, False,
                                      gt=gt_b, extra={"samples": samples, "gt_own_rmse": gt_rmse}))
            image = scene.albedo.to(device).expand(b, 3, h, w).contiguous().float()

            def blur(image=image):
                from kornia.filters import gaussian_blur2d

                return gaussian_blur2d(image, (11, 11), (2.0, 2.0))

            configs.append(Config("baseline", "kornia.gaussian_blur2d_11x11", blur, None, (b, h, w), torch.float32, False))
        # PCF on the scene's shadow map, receivers from the camera.
        light = scenes.default_light_view_proj()
        sm64 = scenes.render_shadow_map(scene, light, size=1024 if h >= 480 else 256, dtype=torch.float64).to(device)
        uvz64 = lights.light_space_uvz(scene.camera_z, scene.intrinsics, scene.cam_to_world, light).to(device)
        sm64, uvz64 = sm64.expand(b, -1, -1, -1).contiguous(), uvz64.expand(b, -1, -1, -1).contiguous()
        for size in pcf_sizes:
            for kernel in ("uniform", "gaussian"):
                exact_cache = {}

                def exact(size=size, kernel=kernel, exact_cache=exact_cache, sm64=sm64, uvz64=uvz64):
                    if "v" not in exact_cache:  # float64 on the float32 inputs the methods get
                        exact_cache["v"] = pcf(sm64.float().double(), uvz64.float().double(), size=size, kernel=kernel,
                                               depth_bias=2e-4, method="reference", skip=False)
                    return exact_cache["v"]

                methods = ["reference", "decomposed", "gather", "fused"] + (["triton"] if device.type == "cuda" else [])
                for method in methods:
                    for compiled in compiled_modes(size=size, method=method, kernel=kernel, first_shape=first):
                        if compiled and method == "triton":  # pcf refuses it under torch.compile
                            configs.append(Config("pcf", method, None, exact, (b, h, w), torch.float32, compiled,
                                                  size=size, kernel=kernel,
                                                  extra={"skipped": "method='triton' is a compiled kernel: "
                                                         "torch.compile refuses it"}))
                            continue
                        base = torch.compile(pcf, fullgraph=True, dynamic=False) if compiled else pcf

                        def fn(base=base, size=size, kernel=kernel, method=method, sm32=sm64.float(), uvz32=uvz64.float()):
                            return base(sm32, uvz32, size=size, kernel=kernel, depth_bias=2e-4, method=method)

                        configs.append(Config("pcf", method, fn, exact, (b, h, w), torch.float32, compiled, size=size,
                                              kernel=kernel))
    return configs


def augment_configs(device: torch.device, batch: int = 8, h: int = 480, w: int = 640) -> list[Config]:
    """Throughput of the augmentations beside kornia's RandomPlasmaShadow and (when installed,
    ``pip install torch-hdao[bench]``) albumentations' RandomShadow, on the same RGB-D batch."""
    import kornia.augmentation as K

    from .augment import RandomAmbientOcclusion, RandomCastShadow

    s = scenes.render(h, w, seed=0, batch=batch)
    img, z, k = s.albedo.to(device), s.camera_z.to(device), s.intrinsics.to(device)
    shape = (batch, h, w)
    ao, cs, plasma = RandomAmbientOcclusion(p=1.0), RandomCastShadow(p=1.0), K.RandomPlasmaShadow(p=1.0)
    out = [Config("augment", "torch_hdao.RandomAmbientOcclusion", lambda: ao(img, depth=z), None, shape, torch.float32, False),
           Config("augment", "torch_hdao.RandomCastShadow", lambda: cs(img, depth=z, camera_matrix=k), None, shape, torch.float32, False),
           Config("augment", "kornia.RandomPlasmaShadow", lambda: plasma(img), None, shape, torch.float32, False)]
    try:
        import albumentations as A
        import numpy as np

        shadow = A.RandomShadow(p=1.0)
        frames = [(img[i].permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8) for i in range(batch)]

        def albu():
            return torch.from_numpy(np.stack([shadow(image=f)["image"] for f in frames]))

        out.append(Config("augment", "albumentations.RandomShadow (numpy uint8)", albu, None, shape, torch.uint8, False))
    except ImportError:
        out.append(Config("augment", "albumentations.RandomShadow", None, None, shape, torch.uint8, False,
                          extra={"skipped": "albumentations not installed (pip install torch-hdao[bench])"}))
    return out


def active_fraction_depth(fraction: float, h: int, w: int, seed: int = 0) -> torch.Tensor:
    """NDC depth (1, 1, H, W) whose tile columns are the built-in scene on ``fraction`` of the
    width (structure: valleys possible) and a fronto-parallel wall elsewhere (no valley can exist)."""
    depth, hit = _scene_depth(h, w, seed)
    wall = torch.full_like(depth, float(depth[hit].median()))
    cols = int(round(fraction * w / 32)) * 32
    out = wall.clone()
    out[..., :cols] = depth[..., :cols]
    return out


def scattered_tiles_depth(probability: float, h: int, w: int, seed: int = 0) -> torch.Tensor:
    """NDC depth (1, 1, H, W): the built-in scene in 32x32 tiles drawn at random with
    ``probability``, a fronto-parallel wall elsewhere. The active tiles lie scattered (a wall tile
    beside a scene tile is active where the scene comes within the reject radius in front of the
    wall): about 30% of the tiles are active at ``probability=0.3``."""
    depth, hit = _scene_depth(h, w, seed)
    wall = torch.full_like(depth, float(depth[hit].median()))
    g = torch.Generator().manual_seed(seed)
    tiles = torch.rand(-(-h // 32), -(-w // 32), generator=g) < probability
    return torch.where(tiles.repeat_interleave(32, 0).repeat_interleave(32, 1)[:h, :w], depth, wall)


def noise_tiles_depth(probability: float, h: int, w: int, seed: int = 0) -> torch.Tensor:
    """NDC depth (1, 1, H, W): the built-in scene's median wall, with 32x32 tiles drawn at random
    with ``probability`` in which camera Z gets uniform noise of up to 0.1 (well inside the reject
    radius). Nearly every pixel of a noise tile holds a valley, so skipping's block stage drops
    nothing there: its worst case, where the work left is the tiles' fraction itself."""
    s = _scene(h, w, seed)
    wall = torch.full_like(s.depth, float(s.depth[s.hit].median()))
    z = camera_z(wall, s.near, s.far)
    g = torch.Generator().manual_seed(seed)
    tiles = torch.rand(-(-h // 32), -(-w // 32), generator=g) < probability
    noisy = z + 0.1 * torch.rand(z.shape, generator=g, dtype=z.dtype)
    noise = depth_buffer(noisy, s.near, s.far)  # back to Direct3D depth, as the scene's
    return torch.where(tiles.repeat_interleave(32, 0).repeat_interleave(32, 1)[:h, :w], noise, wall)


def spheres_depth(count: float, h: int, w: int, seed: int = 0) -> torch.Tensor:
    """NDC depth (1, 1, H, W): the built-in scene's median wall with spheres in front of it, ``count``
    a tile (at least one), centred at random, of radius 12 to 32 pixels, each bulging a tenth of
    the wall's camera Z towards the viewer (where two overlap, the nearer counts). Steep convex
    slopes, where a quad's least texel is nearer than the texels that pair up, and few valleys
    (the creases where spheres overlap or meet the wall). At ``count=0.07`` the tile stage keeps
    0.22 of the tiles at 256x256, 0.37-0.40 at 640x480 and 512x512 and 0.51 at 1920x1080 (the
    apron grows with the kernel scale, the spheres do not); the block stage leaves a fraction of
    those."""
    s = _scene(h, w, seed)
    wall = torch.full_like(s.depth, float(s.depth[s.hit].median()))
    wall_z = camera_z(wall, s.near, s.far)
    z = wall_z
    g = torch.Generator().manual_seed(seed)
    yy = torch.arange(h, dtype=z.dtype)[:, None]
    xx = torch.arange(w, dtype=z.dtype)[None, :]
    for _ in range(max(1, round(count * -(-h // 32) * -(-w // 32)))):
        cy, cx, radius = (float(v) for v in torch.rand(3, generator=g, dtype=z.dtype))
        cy, cx, radius = h * cy, w * cx, 12 + 20 * radius
        inside = ((yy - cy) ** 2 + (xx - cx) ** 2) / radius**2
        z = torch.minimum(z, wall_z * (1 - 0.1 * torch.sqrt((1 - inside).clamp(min=0))))
    return depth_buffer(z, s.near, s.far)


def _scene_depth(h: int, w: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The scene's depth and hit mask (:func:`_scene`)."""
    s = _scene(h, w, seed)
    return s.depth, s.hit


@functools.lru_cache(maxsize=4)
def _scene(h: int, w: int, seed: int) -> scenes.Scene:
    """The built-in scene in float64, rendered once per size (ray casting a 1080p scene takes
    seconds; every scene of the sweep reuses it)."""
    return scenes.render(h, w, seed=seed, dtype=torch.float64)


def skip_configs(device: torch.device, shapes: list[tuple[int, int, int]]) -> list[Config]:
    """HDAO with and without skipping against the active fraction of tiles (same inputs): depth
    only on the columns, scattered-tiles, noise-tiles and spheres scenes, and the built-in scene
    with its normals, where the early-rejection test leaves about a quarter of the tiles active."""
    configs = []
    for b, h, w in shapes:
        scenes_ = [("active_fraction", active_fraction_depth(f, h, w), None) for f in (0.1, 0.3, 0.5, 1.0)]
        scenes_.append(("scattered_tiles", scattered_tiles_depth(0.3, h, w), None))
        scenes_.append(("noise_tiles", noise_tiles_depth(0.3, h, w), None))
        scenes_.append(("spheres", spheres_depth(0.07, h, w), None))
        scene = _scene(h, w, 0)
        scenes_.append(("normals", scene.depth, scene.normals))
        for sweep, depth, normals in scenes_:
            d = depth.to(device).float().expand(b, 1, h, w).contiguous()
            n = None if normals is None else normals.to(device).float().expand(b, 3, h, w).contiguous()
            _, stats = hdao(d, normals=n, return_stats=True)
            pair = f"skip {len(configs)}"  # timed together (measure_pair)
            for skip in (True, False):
                def fn(d=d, n=n, skip=skip):
                    return hdao(d, normals=n, skip=skip)

                configs.append(Config("hdao", "auto", fn, None, (b, h, w), torch.float32, False, rings=4,
                                      normals=n is not None,
                                      extra={"skip": skip, "active_fraction": stats.active_fraction,
                                             "computed_fraction": stats.computed_fraction, "sweep": sweep},
                                      pair=pair))
    return configs


# The skipping sweep's scenes, as the summary names them.
SKIP_SCENES = {"active_fraction": "columns", "scattered_tiles": "scattered tiles", "noise_tiles": "noise tiles",
               "spheres": "spheres", "normals": "with normals"}


def _shapes(text: str) -> list[tuple[int, int, int]]:
    """``--skip-shapes``: comma-separated ``BxHxW`` sizes."""
    try:
        shapes = [tuple(int(v) for v in item.lower().split("x")) for item in text.split(",")]
    except ValueError:
        shapes = []
    if not shapes or any(len(s) != 3 or min(s) < 1 for s in shapes):
        raise argparse.ArgumentTypeError(f"expected BxHxW[,BxHxW...] with positive sizes, got {text!r}")
    return shapes


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    # Every configuration compiles its own graph of the same functions.
    torch._dynamo.config.cache_size_limit = max(torch._dynamo.config.cache_size_limit, 512)
    if hasattr(torch._dynamo.config, "recompile_limit"):
        torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 512)
    cache = Path(args.cache)
    # Workers compile while this process builds the matrix too.
    workers = _start_warm_workers(args) if args.jobs > 1 and args.warm_part is None else []
    only = args.augment_only or args.skip_only
    configs = [] if only else build_configs(args, device, cache)
    if not args.augment_only and not args.pcf_only:
        shapes = args.skip_shapes or ([(1, 144, 192)] if args.quick else [(1, 1080, 1920)])
        configs += skip_configs(device, shapes)
    if not args.quick and not args.skip_only and not args.pcf_only:
        configs += augment_configs(device)
    records = []
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        def tqdm(x, **k):
            return x
    dname = _device_name(device)
    partial = Path(args.out) / "results.partial.json"
    done: set[str] = set()
    if args.resume:
        # Continue a run cut short (a device call has a time limit): keep its records, run the rest.
        for name in ("results.partial.json", "results.json"):
            if (args.out / name).exists():
                records = json.loads((args.out / name).read_text())
                done = {_config_key(r) for r in records if r.get("device") == dname}
                records = [r for r in records if r.get("device") == dname]
                break
    started = time.time()
    args.remaining = 0
    if args.warm_part is not None:  # a --jobs worker: its share of the compiles, then done
        todo = [c for c in configs if c.fn is not None and _config_key(vars(c)) not in done]
        _warm(todo, device, *map(int, args.warm_part.split("/")))
        return []
    _await_warm_workers(workers, None if args.time_limit is None else started + args.time_limit / 2)
    paired: dict[str, tuple] = {}  # the second of a pair's measurement (measure_pair), until its turn
    for index, c in enumerate(tqdm(configs, desc="bench", unit="config")):
        if index % 10 == 0 and records:  # what a run cut short still leaves behind
            partial.parent.mkdir(parents=True, exist_ok=True)
            partial.write_text(json.dumps(records))
        if _config_key(vars(c)) in done:
            continue
        if args.time_limit is not None and time.time() - started > args.time_limit and c.pair not in paired:
            args.remaining += 1  # left for a --resume run
            continue
        rec: dict[str, Any] = dict(op=c.op, variant=c.variant, rings=c.rings, size=c.size, normals=c.normals,
                                   kernel=c.kernel, dtype=str(c.dtype).replace("torch.", ""), shape=list(c.shape),
                                   device=dname, compiled=c.compiled, time_ms=None, peak_mem_mb=None,
                                   err_vs_exact=None, rmse_vs_gt=None, mae_vs_gt=None, ssim_vs_gt=None, **c.extra)
        if c.flips is not None and c.fn is None:  # a flip count only (no reduced kernel on this device)
            rec["valley_flips"] = c.flips()
            records.append(rec)
            continue
        if c.fn is None:
            records.append(rec)
            continue
        try:
            partner = None if c.pair is None or c.pair in paired else next(
                (p for p in configs[index + 1 :] if p.pair == c.pair and _config_key(vars(p)) not in done), None)
            if c.pair in paired:  # timed with the configuration before it
                out, ms, mem, first_ms, rec["pair_ratio"] = paired.pop(c.pair)
            elif partner is not None and partner.fn is not None:
                (first, second), rec["pair_ratio"] = measure_pair((c.fn, partner.fn), device, args.repeats,
                                                                  args.min_time)
                out, ms, mem, first_ms = first
                paired[c.pair] = (*second, rec["pair_ratio"])
            else:
                out, ms, mem, first_ms = measure(c.fn, device, args.repeats, args.min_time)
        except Exception as exc:  # a configuration that cannot run here is recorded, not fatal
            rec["skipped"] = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
            records.append(rec)
            continue
        rec["time_ms"], rec["peak_mem_mb"], rec["first_call_ms"] = ms, mem, first_ms
        if c.op == "augment":
            rec["images_per_s"] = c.shape[0] / (ms / 1e3)
        if c.exact is not None:
            rec["err_vs_exact"] = metrics.max_abs(out, c.exact())
            if c.op == "hdao":
                # A threshold flip moves AO by ~1e-2; the output's own rounding (half outputs for
                # half inputs) must not count as one: the bar is the larger of 1e-5 and its epsilon.
                flip = max(1e-5, torch.finfo(out.dtype).eps)
                rec["differing_fraction"] = float(((out.double() - c.exact()).abs() > flip).double().mean())
                rec["differing_above"] = flip
        if c.flips is not None:
            rec["valley_flips"] = c.flips()
        if c.gt is not None:
            o = out[:1].double()
            g = c.gt[:1]
            rec["rmse_vs_gt"], rec["mae_vs_gt"], rec["ssim_vs_gt"] = metrics.rmse(o, g), metrics.mae(o, g), metrics.ssim(o, g)
        records.append(rec)
        del out
    return records


def _compile_cost(c: Config, cuda: bool) -> float:
    """Rough seconds a configuration's first call spends compiling (0: it compiles nothing)."""
    if c.compiled:
        return 120.0  # Inductor on a whole engine
    if c.variant.startswith("triton") or (c.variant == "auto" and c.op == "hdao" and cuda):  # auto is Triton on CUDA
        return 40.0 if c.normals else 20.0
    return 0.0


def _warm_shares(configs: list[Config], parts: int, cuda: bool) -> list[list[Config]]:
    """The compiling configurations dealt to ``parts`` workers, longest first, each to the least
    loaded (deterministic: every worker computes the same shares from the same list)."""
    shares: list[list[Config]] = [[] for _ in range(parts)]
    load = [0.0] * parts
    costly = sorted((c for c in configs if _compile_cost(c, cuda) > 0), key=lambda c: -_compile_cost(c, cuda))
    for c in costly:
        i = min(range(parts), key=load.__getitem__)
        shares[i].append(c)
        load[i] += _compile_cost(c, cuda)
    return shares


def _warm(configs: list[Config], device: torch.device, part: int, parts: int) -> None:
    """A worker's share of the warm-up: one call of each configuration, which leaves its kernels in
    the on-disk caches (Triton's, Inductor's) that the timed run reads."""
    for c in _warm_shares(configs, parts, device.type == "cuda")[part]:
        try:
            c.fn()
            _sync(device)
        except Exception as exc:  # the timed run records it
            print(f"warm-up {c.op} {c.variant}: {type(exc).__name__}", file=sys.stderr)
        if device.type == "cuda":  # the workers share the GPU's memory with each other
            torch.cuda.empty_cache()


def _await_warm_workers(workers: list[subprocess.Popen], deadline: float | None) -> None:
    """Wait for the compile workers until ``deadline`` (a ``time.time()``; None: until they
    finish), then stop those still compiling: they would slow the timed run, which compiles
    what they left (as its first calls). The timed run gets half of ``--time-limit`` at least: in
    session 6 a fresh machine's compiles took all of it, and the device call timed nothing."""
    for w in workers:
        try:
            w.wait(None if deadline is None else max(1.0, deadline - time.time()))
        except subprocess.TimeoutExpired:
            pass
    for w in workers:
        if w.poll() is None:
            w.terminate()
            w.wait()


def _start_warm_workers(args: argparse.Namespace) -> list[subprocess.Popen]:
    """Compile in ``--jobs`` processes at once: a CUDA run has ~50 Triton specialisations and a few
    Inductor graphs, ~10 minutes one after another. Each worker builds the same matrix and calls
    its share once (``_warm``); the caches on disk carry the kernels over to the timed run."""
    # One compile thread each: the workers are the parallelism.
    env = dict(os.environ, TORCHINDUCTOR_COMPILE_THREADS="1", OMP_NUM_THREADS="1")
    return [subprocess.Popen([sys.executable, "-m", "torch_hdao.bench", *args.argv, "--warm-part", f"{i}/{args.jobs}"],
                             env=env) for i in range(args.jobs)]


# The extras that tell configurations apart (the others are results or notes).
_KEY_EXTRAS = ("skip", "sweep", "active_fraction", "samples", "images")


def _config_key(c: dict[str, Any]) -> str:
    """What identifies a configuration, from a Config's fields or a record (extras flattened in)."""
    extra = c.get("extra") or c
    fields = [c["op"], c["variant"], c.get("rings"), c.get("size"), c.get("normals"), c.get("kernel"),
              str(c["dtype"]).replace("torch.", ""), list(c["shape"]), bool(c["compiled"])]
    return json.dumps(fields + sorted((k, v) for k, v in extra.items() if k in _KEY_EXTRAS), default=str)


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats in both time and error (lower is better)."""
    front = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i):
            front.append(i)
    return front


def write_outputs(records: list[dict[str, Any]], out: Path, meta: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(records, indent=1))
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    keys: list[str] = []
    for r in records:
        keys += [k for k in r if k not in keys]
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(records)
    cols = ["op", "variant", "rings", "size", "normals", "kernel", "dtype", "shape", "compiled", "time_ms",
            "peak_mem_mb", "err_vs_exact", "rmse_vs_gt", "mae_vs_gt", "ssim_vs_gt", "images_per_s"]

    def cell(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return "" if v is None else str(v)

    lines = [f"Device: {meta['device']}; {meta['date']}; torch {meta['torch']}; command `{meta['command']}`", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in records:
        lines.append("| " + " | ".join(cell(r.get(c)) for c in cols) + " |" + (f" skipped: {r['skipped']}" if r.get("skipped") else ""))
    (out / "results.md").write_text("\n".join(lines) + "\n")
    _plot(records, out, meta)


def _plot(records: list[dict[str, Any]], out: Path, meta: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    devices = sorted({r["device"] for r in records})
    for dev in devices:
        fig, axes = plt.subplots(1, 2, figsize=(13, 5))
        for ax, ops, err_key, title in [(axes[0], ("hdao", "ssao"), "rmse_vs_gt", "AO: RMSE vs ray-traced ground truth"),
                                        (axes[1], ("pcf",), "err_vs_exact", "PCF: max |error| vs float64 reference")]:
            pts, labels = [], []
            for r in records:
                if r["device"] == dev and r["op"] in ops and r.get("time_ms") and r.get(err_key) is not None:
                    pts.append((r["time_ms"], max(r[err_key], 1e-12)))
                    lab = r["variant"] + (f" r{r['rings']}" if r.get("rings") else "") + (f" N{r['size']}" if r.get("size") else "")
                    labels.append(lab + (" n" if r.get("normals") else "") + (" c" if r.get("compiled") else ""))
            if not pts:
                continue
            front = pareto_front(pts)
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=12, alpha=0.5, label="configurations")
            fp = sorted(pts[i] for i in front)
            ax.plot([p[0] for p in fp], [p[1] for p in fp], "r-o", ms=4, label="Pareto front")
            for i in front:
                ax.annotate(labels[i], pts[i], fontsize=6)
            ax.set_xscale("log")
            if err_key == "err_vs_exact":
                ax.set_yscale("log")
            ax.set_xlabel("time (ms, log)")
            ax.set_ylabel(err_key)
            ax.set_title(title, fontsize=10)
            ax.legend(fontsize=7)
        fig.suptitle(f"{dev} - {meta['date']}", fontsize=10)
        fig.tight_layout()
        safe = "".join(ch if ch.isalnum() else "_" for ch in dev)[:40].strip("_")
        fig.savefig(out / f"pareto_{safe}.png", dpi=110)
        plt.close(fig)


def summary(records: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    """Condensed markdown of a run: the tables BENCHMARKS.md quotes."""
    def f(v, d=3):
        if isinstance(v, float) and math.isfinite(v) and abs(v) >= 10**d:  # 1003, not 1e+03
            return str(round(v))
        return "" if v is None else (f"{v:.{d}g}" if isinstance(v, float) else str(v))

    def time_cells(sel: list[dict[str, Any]], variants) -> list[str]:
        """One cell per variant: eager ms, compiled ms in brackets; "skipped" when it has only
        records without a time, "-" when it has none."""
        cells = []
        for v in variants:
            eager = [r for r in sel if r["variant"] == v and not r["compiled"] and r["time_ms"]]
            comp = [r for r in sel if r["variant"] == v and r["compiled"] and r["time_ms"]]
            c = f(eager[0]["time_ms"]) if eager else ("skipped" if any(r["variant"] == v for r in sel) else "-")
            cells.append(c + (f" ({f(comp[0]['time_ms'])})" if comp else ""))
        return cells

    out = [f"Command `{meta.get('command')}`; {meta.get('device')}; {meta.get('date')}; torch {meta.get('torch')}; "
           f"ground truth {meta.get('gt_rays')} rays within {meta.get('gt_max_distance')}.", ""]
    shapes = sorted({tuple(r["shape"]) for r in records if r["op"] == "hdao" and not r.get("sweep")})
    for shape in shapes:
        out += [f"**HDAO, float32, shape {list(shape)}** (ms; compiled in brackets; err = max |AO - float64 spec|, "
                "differing = fraction of pixels off by more than 1e-5, i.e. threshold flips)", "",
                "| rings | normals | " + " | ".join(e for e in ("shift", "index", "unfold", "triton")) + " | err | differing | RMSE vs GT | SSIM vs GT |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for normals in (False, True):
            for rings in (1, 2, 3, 4):
                sel = [r for r in records if r["op"] == "hdao" and tuple(r["shape"]) == shape and r["rings"] == rings
                       and r["normals"] == normals and r["dtype"] == "float32" and not r.get("sweep")
                       and r["variant"] not in ("triton-reduced", "reduced-flips")]
                if not sel:
                    continue
                cells = time_cells(sel, ("shift", "index", "unfold", "triton"))
                ref = next((r for r in sel if r["time_ms"]), None)
                out.append(f"| {rings} | {'yes' if normals else 'no'} | " + " | ".join(cells) +
                           f" | {f(max((r['err_vs_exact'] or 0) for r in sel))} | {f(max((r.get('differing_fraction') or 0) for r in sel))}"
                           f" | {f(ref and ref['rmse_vs_gt'])} | {f(ref and ref['ssim_vs_gt'])} |")
        out.append("")
    red = [r for r in records if r["op"] == "hdao" and r["variant"] in ("triton-reduced", "reduced-flips")
           and r.get("valley_flips")]
    if red:
        out += ["**HDAO, precision='reduced'** (the Triton engine only; ms against the exact Triton engine in the "
                "same run; valley flips of the reduced test against the exact one on the first view, over every "
                "pixel, source and pair: added / exact valleys, lost, and per pair; err and differing as above, "
                "against the float64 spec)", "",
                "| shape | rings | normals | exact ms | reduced ms | ratio | valleys | added | lost | added per pair "
                "| err | differing |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sorted(red, key=lambda r: (r["shape"], r["normals"], r["rings"])):
            exact = next((e for e in records if e["op"] == "hdao" and e["variant"] == "triton" and e["shape"] == r["shape"]
                          and e["rings"] == r["rings"] and e["normals"] == r["normals"] and e["dtype"] == "float32"
                          and not e["compiled"] and e["time_ms"]), None)
            v = r["valley_flips"]
            ratio = f"{r['time_ms'] / exact['time_ms']:.2f}" if exact and r["time_ms"] else ""
            out.append(f"| {r['shape']} | {r['rings']} | {'yes' if r['normals'] else 'no'} | {f(exact and exact['time_ms'])} "
                       f"| {f(r['time_ms'])} | {ratio} | {v['valleys']} | {v['added']} ({v['added'] / max(v['valleys'], 1):.2%}) "
                       f"| {v['lost']} | {v['added'] / max(v['pairs'], 1):.2e} | {f(r['err_vs_exact'])} "
                       f"| {f(r.get('differing_fraction'))} |")
        out.append("")
    half = [r for r in records if r["op"] == "hdao" and r["dtype"] != "float32" and r["rings"] == 4 and not r.get("sweep")]
    if half:
        engines = [e for e in ("shift", "index", "unfold", "triton") if any(r["variant"] == e for r in half)]
        # Records from before the bar followed the dtype have no differing_above: theirs was 1e-5.
        bars = ", ".join(f"{d} {f(r.get('differing_above', 1e-5))}" for d, r in
                         {r["dtype"]: r for r in half if r.get("differing_fraction") is not None}.items())
        out += ["**HDAO ring 4, half-precision inputs** (widened to float32 on entry, AO returned in the input's "
                "dtype; ms, compiled in brackets; err = max |AO - float64 spec on the rounded inputs|, output "
                f"rounding included; differing = fraction of pixels off by more than {bars})", "",
                "| shape | normals | dtype | " + " | ".join(engines) + " | err | differing |",
                "|---|---|---|" + "---|" * (len(engines) + 2)]
        for shape in sorted({tuple(r["shape"]) for r in half}):
            for normals in (False, True):
                for dtype in ("float16", "bfloat16"):
                    sel = [r for r in half if tuple(r["shape"]) == shape and r["normals"] == normals and r["dtype"] == dtype]
                    if not sel:
                        continue
                    cells = time_cells(sel, engines)
                    out.append(f"| {list(shape)} | {'yes' if normals else 'no'} | {dtype} | " + " | ".join(cells) +
                               f" | {f(max((r['err_vs_exact'] or 0) for r in sel))}"
                               f" | {f(max((r.get('differing_fraction') or 0) for r in sel))} |")
        out.append("")
    ss = [r for r in records if r["op"] == "ssao" and r["time_ms"]]
    if ss:
        out += ["**Conventional SSAO (the talk's baseline) and a yardstick**", "", "| variant | shape | ms | RMSE vs GT | SSIM vs GT |", "|---|---|---|---|---|"]
        out += [f"| {r['variant']} | {r['shape']} | {f(r['time_ms'])} | {f(r['rmse_vs_gt'])} | {f(r['ssim_vs_gt'])} |" for r in ss]
        out += [f"| {r['variant']} | {r['shape']} | {f(r['time_ms'])} | | |" for r in records if r["op"] == "baseline" and r["time_ms"]]
        out.append("")
    pc = [r for r in records if r["op"] == "pcf" and r["time_ms"]]
    if pc:
        methods = sorted({r["variant"] for r in pc})
        out += ["**PCF, float32** (ms; compiled in brackets; err = max |vis - float64 reference|)", "",
                "| shape | N | kernel | " + " | ".join(methods) + " | err |", "|---|---|---|" + "---|" * (len(methods) + 1)]
        for shape in sorted({tuple(r["shape"]) for r in pc}):
            for size in sorted({r["size"] for r in pc}):
                for kernel in ("uniform", "gaussian"):
                    sel = [r for r in pc if tuple(r["shape"]) == shape and r["size"] == size and r["kernel"] == kernel]
                    if not sel:
                        continue
                    cells = time_cells(sel, methods)
                    out.append(f"| {list(shape)} | {size} | {kernel} | " + " | ".join(cells) + f" | {f(max(r['err_vs_exact'] or 0 for r in sel))} |")
        out.append("")
    sw = [r for r in records if r.get("sweep") in SKIP_SCENES and r["time_ms"]]
    if sw:
        out += ["**Skipping against the active fraction** (HDAO ring 4, engine auto; scene: the built-in scene "
                "in the leftmost columns or in scattered 32x32 tiles, or camera-Z noise in scattered tiles, a wall "
                "elsewhere, depth only; or the whole built-in scene with its normals; the ratio is the median over "
                "rounds of skip=True's median over skip=False's, timed in turn, 3 calls each a round)", "",
                "| shape | scene | active tiles | pixels computed | skip=True ms | skip=False ms | ratio |",
                "|---|---|---|---|---|---|---|"]
        for shape, sweep, frac in sorted({(tuple(r["shape"]), r["sweep"], r["active_fraction"]) for r in sw}):
            pair = [r for r in sw if tuple(r["shape"]) == shape and r["sweep"] == sweep and r["active_fraction"] == frac]
            on = next((r for r in pair if r["skip"]), None)
            off = next((r for r in pair if not r["skip"]), None)
            if on and off:
                scene = SKIP_SCENES[sweep]
                computed = on.get("computed_fraction")
                # Timed together, in turn (measure_pair), else apart (records of older runs).
                ratio = on.get("pair_ratio") or on["time_ms"] / off["time_ms"]
                out.append(f"| {on['shape']} | {scene} | {frac:.2f} | "
                           f"{'' if computed is None else f'{computed:.3f}'} | {f(on['time_ms'])} | "
                           f"{f(off['time_ms'])} | {ratio:.2f} |")
        out.append("")
    au = [r for r in records if r["op"] == "augment"]
    if au:
        out += ["**Augmentation throughput** (640x480, batch 8)", "", "| augmentation | images/s |", "|---|---|"]
        out += [f"| {r['variant']} | {f(r.get('images_per_s')) or r.get('skipped', '')} |" for r in au]
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m torch_hdao.bench", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/bench"))
    p.add_argument("--quick", action="store_true", help="a small matrix, under a minute on a 2-core CPU")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    p.add_argument("--repeats", type=int, default=None, help="timed calls per configuration (at least)")
    p.add_argument("--min-time", type=float, default=None, help="keep timing until this many seconds (max 50 calls)")
    p.add_argument("--compile", choices=["all", "first-shape", "few", "none"], default="all",
                   help="which configurations also run under torch.compile (compiling takes seconds each): all "
                        "(the whole matrix), first-shape (every float32 configuration and, in half precision, ring 4, "
                        "at 640x480), few (ring 4 depth only and PCF 8x8 Gaussian gather, every shape), none")
    p.add_argument("--augment-only", action="store_true", help="only the augmentation throughput (640x480, batch 8)")
    p.add_argument("--pcf-only", action="store_true",
                   help="only PCF, every method, size and kernel, at the matrix's shapes (with --quick its one)")
    p.add_argument("--skip-only", action="store_true",
                   help="only the skipping sweep (HDAO with and without skip=True against the active fraction)")
    p.add_argument("--skip-shapes", type=_shapes, default=None, metavar="BxHxW[,BxHxW...]",
                   help="the skipping sweep's sizes (default 1x1080x1920; --quick: 1x144x192)")
    p.add_argument("--memory-limit-gb", type=float, default=8.0, help="skip unfold configurations whose stack exceeds this")
    p.add_argument("--cache", default=os.environ.get("TORCH_HDAO_CACHE", str(Path.home() / ".cache" / "torch_hdao")),
                   help="where the ray-traced ground truth is cached")
    p.add_argument("--summary", type=Path, default=None, help="print the condensed tables of an earlier run's folder and exit")
    p.add_argument("--time-limit", type=float, default=None,
                   help="stop starting configurations after this many seconds and write what ran")
    p.add_argument("--resume", action="store_true",
                   help="keep the records already in --out (from a run cut short) and run only the rest")
    p.add_argument("--jobs", type=int, default=1,
                   help="compile the Triton and torch.compile configurations first in this many processes")
    p.add_argument("--warm-part", default=None, help=argparse.SUPPRESS)  # I/N: a --jobs worker
    args = p.parse_args(argv)
    args.argv = list(argv if argv is not None else sys.argv[1:])
    if args.summary is not None:
        records = json.loads((args.summary / "results.json").read_text())
        meta = json.loads((args.summary / "meta.json").read_text())
        text = summary(records, meta)
        (args.summary / "summary.md").write_text(text + "\n")
        print(text)
        return 0
    if args.repeats is None:
        args.repeats = 2 if args.quick else 5
    if args.min_time is None:
        args.min_time = 0.0 if args.quick else 0.5
    t0 = time.time()
    records = run(args)
    if args.warm_part is not None:
        return 0
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    meta = dict(device=_device_name(device), date=time.strftime("%Y-%m-%d"), torch=torch.__version__,
                torch_hdao=__version__, python=platform.python_version(), command="python -m torch_hdao.bench " + " ".join(args.argv),
                seconds=round(time.time() - t0, 1), gt_rays=GT_RAYS, gt_max_distance=GT_DISTANCE,
                complete=args.remaining == 0, configurations_left=args.remaining)
    write_outputs(records, args.out, meta)
    if args.remaining == 0:
        (args.out / "results.partial.json").unlink(missing_ok=True)
    else:
        (args.out / "results.partial.json").write_text(json.dumps(records))
        print(f"{args.remaining} configurations left: run again with --resume --out {args.out}")
    print(f"{len(records)} records in {meta['seconds']} s -> {args.out}/results.{{json,csv,md}}, pareto_*.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
