"""Every Triton kernel configuration compiles for the H100 (sm_90) with the real compiler, on a
machine without a GPU: the interpreter checks the kernels' arithmetic but accepts code that the
compiler rejects, and cannot see register spills (the first HDAO kernel spilled 14 KB a thread).
"""

import os
import re
import subprocess

import pytest

triton = pytest.importorskip("triton", reason="Triton is in the dev extra; without it the CUDA kernels cannot be checked")

from triton.backends.compiler import GPUTarget  # noqa: E402

from torch_hdao import triton_kernels as TK  # noqa: E402
from torch_hdao.pattern import default_kernel_scale  # noqa: E402

TARGET = GPUTarget("cuda", 90, 32)
FLOATS = {"accept", "reject", "accept_hi", "accept_lo", "reject_hi", "reject_lo", "accept_angle", "norm", "intensity", "normal_scale", "near_far", "span", "near", "bias32"}


def _compile(fn, constexprs, pointers, num_warps, divisible=(), maxnreg=None):
    """Compile as a launch would: 16-byte aligned pointers, and the integers in ``divisible``
    multiples of 16 (as Triton specialises them), so the vector loads are the real ones; with
    ``maxnreg``, under that register cap."""
    names = fn.arg_names
    # Constexprs left out keep their defaults, as in a launch that does not pass them.
    constexprs = {**{p.name: p.default for p in fn.params if p.is_constexpr and p.has_default}, **constexprs}
    signature = {n: "constexpr" if n in constexprs else pointers.get(n, "fp32" if n in FLOATS else "i32") for n in names}
    attrs = {(names.index(n),): [["tt.divisibility", 16]] for n in (*pointers, *divisible)}
    src = triton.compiler.ASTSource(fn=fn, signature=signature, constexprs=constexprs, attrs=attrs)
    options = {"num_warps": num_warps, "enable_fp_fusion": False}
    if maxnreg:
        options["maxnreg"] = maxnreg
    return triton.compile(src, target=TARGET, options=options)


def _stack_bytes(compiled) -> int:
    """The local stack a thread needs (spills), from cuobjdump's resource usage."""
    tool = os.path.join(os.path.dirname(triton.__file__), "backends", "nvidia", "bin", "cuobjdump")
    if not os.path.exists(tool):
        pytest.skip("Triton's bundled cuobjdump is missing")
    path = f"/tmp/torch_hdao_kernel_{os.getpid()}.cubin"
    with open(path, "wb") as f:
        f.write(compiled.asm["cubin"])
    usage = subprocess.run([tool, "-res-usage", path], capture_output=True, text=True, check=True).stdout
    os.remove(path)
    return max(int(v) for v in re.findall(r"STACK:(\d+)", usage))


# The default row-strip kernel in full; the v2 tile kernel (HDAO_LAYOUT="tile") at ring 1 only, to
# keep this file's compiles near a minute.
# Both valley tests of the row kernel: on floats and on order keys (HDAO_KEYS); and
# precision="reduced" (qscale 2**11: the packed 16-bit test's inline asm, the float64 tile test).
@pytest.mark.parametrize("layout, rings, sources, reject, skip, keys, qscale", [
    ("rows", 4, 1, False, True, False, 0.0), ("rows", 4, 2, True, True, False, 0.0),
    ("rows", 1, 1, False, False, False, 0.0), ("tile", 1, 2, True, True, False, 0.0),
    ("rows", 4, 1, False, True, True, 0.0), ("rows", 4, 2, True, True, True, 0.0),
    ("rows", 4, 1, False, True, True, 2048.0), ("rows", 4, 2, True, True, True, 2048.0)])
def test_hdao_kernels_compile_without_spills(layout, rings, sources, reject, skip, keys, qscale):
    h, w = 1080, 1920
    vector = TK.HDAO_ROWS_VECTOR if layout == "rows" else TK.VECTOR
    plan = TK._hdao_plan(h, w, rings, default_kernel_scale(h, w), sources, 32, vector)
    sources_k, ao_k, _, _, rows_k = TK._kernels()
    ptr = "*fp32"
    # The block bounds of the row kernel's tile test, as _hdao_recipe lays them out.
    bounds = layout == "rows" and TK.HDAO_BOUNDS
    shift, nsy, nsx = TK._bounds_grid(plan) if bounds else (0, 1, 1)
    factors = layout == "rows" and TK.HDAO_FACTORS and reject  # the rejection factors from hdao_sources
    quads = layout == "rows" and TK.HDAO_QUAD_MINIMA and not qscale  # the quad-minima test (exact test only)
    compiled = _compile(sources_k, dict(WP=plan["wp"], R=plan["r"], V=vector, CONVENTION=0, SOURCES=sources,
                                        PER_BATCH=False, BY=8, BX=128, KEYS=keys, NSY=nsy, NSX=nsx, SHIFT=shift,
                                        FACTORS=factors, REJECT_PAIRS=plan["reject_pairs"], QSCALE=qscale,
                                        RB=TK.HDAO_SOURCES_ROWS, QUAD_MINIMA=quads and skip),
                        {"depth_ptr": ptr, "normal_ptr": ptr, "consts_ptr": ptr, "out_ptr": ptr}, 4)
    assert _stack_bytes(compiled) <= 256
    common = dict(WP=plan["wp"], R=plan["r"], CENTRE=plan["centre"], SOURCES=sources, REJECT=reject,
                  REJECT_PAIRS=plan["reject_pairs"], APRON_BLOCKS=plan["apron_blocks"], T=32, FENCE=TK.HDAO_FENCE)
    if layout == "rows":  # skipping is a run-time flag of the row kernel (skip_tiles)
        kernel, constexprs, warps = rows_k, dict(common, GROUPS=plan["groups"], ASM=TK.HDAO_ASM, KEYS=keys,
                                                 BOUNDS=TK._bounds_layout(plan, 32) if bounds else None,
                                                 FACTORS=factors, QSCALE=qscale, ADDMAX=TK.HDAO_ADDMAX,
                                                 QUADS=plan["quads"] if quads else None,
                                                 QUADS_FIRST=plan["quads_first"]), \
            TK.HDAO_ROWS_WARPS
        maxnreg = TK.HDAO_MAXNREG  # the row kernel's register cap, as _hdao_recipe passes it
    else:
        kernel, constexprs, warps = ao_k, dict(common, PAIRS=plan["table"], SKIP=skip), TK.HDAO_WARPS
        maxnreg = None
    compiled = _compile(kernel, constexprs, {"src_ptr": ptr, "normal_ptr": ptr, "out_ptr": ptr, "flag_ptr": "*i8"},
                        warps, divisible=("plane", "copy_stride", "source_stride"), maxnreg=maxnreg)
    # A small stack is the division's slow path; the unfenced kernel needed kilobytes.
    assert _stack_bytes(compiled) <= 256


@pytest.mark.parametrize("size, separable, tile_x, inside", [(8, True, 0, True), (5, False, 0, True),
                                                              (8, True, 8, False), (8, True, 16, True)])
def test_pcf_kernels_compile(size, separable, tile_x, inside):
    _, _, bounds_k, fused_k, _ = TK._kernels()
    ptr = "*fp32"
    _compile(bounds_k, dict(BLOCK=TK.PCF_SKIP_BLOCK, PER_PROGRAM=32), {"map_ptr": ptr, "bounds_ptr": ptr}, 4)
    taps = tuple(tuple(0.5 for _ in range(size + 1)) for _ in range(size + 1))
    factors = (0.0, *([0.5] * (size - 1)), 0.0)
    compiled = _compile(fused_k, dict(SIZE=size, TAPS=taps, GX=factors, GY=factors, SEPARABLE=separable, INV_TOTAL=0.1,
                                      HAS_BIAS=True, SKIP=True, SKIP_BLOCK=TK.PCF_SKIP_BLOCK, SKIP_SPAN=2, BLOCK=TK.PCF_BLOCK,
                                      TX=tile_x, ASM=True, INSIDE=inside),
                        {"map_ptr": ptr, "uvz_ptr": ptr, "out_ptr": ptr, "count_ptr": "*i32", "bounds_ptr": ptr,
                         "bias64_ptr": "*fp64"}, TK.PCF_WARPS)
    assert _stack_bytes(compiled) <= 256


def _first(ptx: str, pattern: str) -> int:
    found = re.search(pattern, ptx)
    return found.start() if found else -1


def test_dependent_launch_waits_before_any_memory_access():
    """PDL=True (HDAO_PDL, PCF_PDL): each kernel's first instruction touching memory comes after
    griddepcontrol.wait, so a kernel launched early reads nothing the previous one is still writing
    and writes nothing it is still reading; without PDL there is no griddepcontrol at all. Ring 1
    and N = 2 keep the compiles short."""
    h, w = 270, 480
    plan = TK._hdao_plan(h, w, 1, default_kernel_scale(h, w), 1, 32, 1)
    sources_k, _, bounds_k, fused_k, rows_k = TK._kernels()
    ptr = "*fp32"
    shift, nsy, nsx = TK._bounds_grid(plan)
    cases = [
        (sources_k, dict(WP=plan["wp"], R=plan["r"], V=1, CONVENTION=0, SOURCES=1, PER_BATCH=False, BY=8, BX=128,
                         KEYS=True, NSY=nsy, NSX=nsx, SHIFT=shift, FACTORS=False, REJECT_PAIRS=plan["reject_pairs"],
                         QSCALE=0.0, RB=1, QUAD_MINIMA=True),
         {"depth_ptr": ptr, "normal_ptr": ptr, "consts_ptr": ptr, "out_ptr": ptr}, 4),
        (rows_k, dict(WP=plan["wp"], R=plan["r"], CENTRE=plan["centre"], SOURCES=1, REJECT=False,
                      REJECT_PAIRS=plan["reject_pairs"], APRON_BLOCKS=plan["apron_blocks"], T=32, FENCE=TK.HDAO_FENCE,
                      GROUPS=plan["groups"], ASM=True, KEYS=True, BOUNDS=TK._bounds_layout(plan, 32), FACTORS=False,
                      QSCALE=0.0, ADDMAX=True, QUADS=plan["quads"], QUADS_FIRST=plan["quads_first"]),
         {"src_ptr": ptr, "normal_ptr": ptr, "out_ptr": ptr, "flag_ptr": "*i8"}, TK.HDAO_ROWS_WARPS),
        (bounds_k, dict(BLOCK=TK.PCF_SKIP_BLOCK, PER_PROGRAM=32), {"map_ptr": ptr, "bounds_ptr": ptr}, 4),
        (fused_k, dict(SIZE=2, TAPS=((0.0,) * 3,) * 3, GX=(0.0, 0.5, 0.0), GY=(0.0, 0.5, 0.0), SEPARABLE=True,
                       INV_TOTAL=1.0, HAS_BIAS=True, SKIP=True, SKIP_BLOCK=TK.PCF_SKIP_BLOCK, SKIP_SPAN=2,
                       BLOCK=TK.PCF_BLOCK, TX=16, ASM=True, INSIDE=True),
         {"map_ptr": ptr, "uvz_ptr": ptr, "out_ptr": ptr, "count_ptr": "*i32", "bounds_ptr": ptr,
          "bias64_ptr": "*fp64"}, TK.PCF_WARPS),
    ]
    for kernel, constexprs, pointers, warps in cases:
        plain = _compile(kernel, constexprs, pointers, warps).asm["ptx"]
        assert "griddepcontrol" not in plain, kernel.__name__
        ptx = _compile(kernel, dict(constexprs, PDL=True), pointers, warps).asm["ptx"]
        wait = _first(ptx, r"griddepcontrol\.wait")
        memory = _first(ptx, r"\b(ld|st|atom|red)\.(global|shared)")
        assert 0 <= wait < memory, kernel.__name__
        assert _first(ptx, r"griddepcontrol\.launch_dependents") > wait, kernel.__name__
