"""Compile the HDAO row kernel for the H100 (sm_90) on a machine without a GPU, with Triton's own
compiler and ptxas, and report compile time, registers, spill stack and SASS instruction count.

    python scripts/compile_report.py [--normals] [--warps 8] [--maxnreg N] [--rings 4] [--keys] [--reduced] [--no-addmax] [--opcodes]
    python scripts/compile_report.py --pcf [--pcf-size 8] [--pcf-vector 4|2|0] [--pcf-row-fence F] [--pcf-inside N | --pcf-no-inside] [--opcodes] [--sass F] [--ttgir F]

1920x1080, the default kernel scale, skipping compiled in (it is a run-time flag).
"""

import argparse
import importlib
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import triton
from triton.backends.compiler import GPUTarget

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from torch_hdao import reduced  # noqa: E402
from torch_hdao import triton_kernels as TK  # noqa: E402
from torch_hdao.pattern import default_kernel_scale  # noqa: E402

pcf_module = importlib.import_module("torch_hdao.pcf")  # the module, not the function torch_hdao exports

FLOATS = {"bias32", "accept", "reject", "accept_hi", "accept_lo", "reject_hi", "reject_lo", "accept_angle", "norm", "intensity"}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--normals", action="store_true", help="two sources and the early-rejection test")
    ap.add_argument("--warps", type=int, default=TK.HDAO_ROWS_WARPS)
    ap.add_argument("--maxnreg", type=int, default=None,
                    help="register cap (default: the module's, HDAO_MAXNREG or with --pcf PCF_MAXNREG; 0: none)")
    ap.add_argument("--rings", type=int, default=4)
    ap.add_argument("--keys", action="store_true", help="the valley test on order keys (HDAO_KEYS)")
    ap.add_argument("--reduced", action="store_true", help="precision='reduced': the packed 16-bit valley test")
    ap.add_argument("--no-addmax", action="store_true", help="the key test without the fused add-max (HDAO_ADDMAX)")
    ap.add_argument("--opcodes", action="store_true", help="also count the SASS opcodes (the pair loop's mix)")
    ap.add_argument("--sass", type=Path, default=None, help="write the SASS to this file")
    ap.add_argument("--ttgir", type=Path, default=None, help="write Triton's GPU IR (the layouts) to this file")
    ap.add_argument("--pcf", action="store_true",
                    help="pcf_fused instead: the Gaussian (--pcf-size) with skipping and a depth bias, the module's layout")
    ap.add_argument("--pcf-vector", type=int, default=TK.PCF_VECTOR,
                    help="with --pcf: the footprint rows' vector loads (PCF_VECTOR: 4, 2, or 0 for one load a texel)")
    ap.add_argument("--pcf-row-fence", type=int, default=TK.PCF_ROW_FENCE, help="with --pcf: PCF_ROW_FENCE")
    ap.add_argument("--pcf-size", type=int, default=8, help="with --pcf: the Gaussian's N")
    ap.add_argument("--pcf-inside", type=int, default=TK.PCF_INSIDE,
                    help="with --pcf: PCF_INSIDE, the largest N whose interior footprints are read unclamped")
    ap.add_argument("--pcf-no-inside", action="store_true", help="with --pcf: every footprint clamped (PCF_INSIDE off)")
    args = ap.parse_args()
    TK.PCF_VECTOR, TK.PCF_ROW_FENCE, TK.PCF_INSIDE = args.pcf_vector, args.pcf_row_fence, \
        0 if args.pcf_no_inside else args.pcf_inside
    if args.maxnreg is not None:
        TK.HDAO_MAXNREG = TK.PCF_MAXNREG = args.maxnreg or None
    if args.pcf:
        kernel, constexprs, pointers, attrs, options = pcf_kernel(args.pcf_size)
    else:
        kernel, constexprs, pointers, attrs, options = rows_kernel(args)
    names = kernel.arg_names
    signature = {n: "constexpr" if n in constexprs else pointers.get(n, "fp32" if n in FLOATS else "i32") for n in names}
    attrs = {(names.index(n),): [["tt.divisibility", 16]] for n in attrs}
    t0 = time.time()
    compiled = triton.compile(triton.compiler.ASTSource(fn=kernel, signature=signature, constexprs=constexprs,
                                                        attrs=attrs), target=GPUTarget("cuda", 90, 32), options=options)
    seconds = time.time() - t0
    tool = os.path.join(os.path.dirname(triton.__file__), "backends", "nvidia", "bin", "cuobjdump")
    with tempfile.NamedTemporaryFile(suffix=".cubin") as f:
        f.write(compiled.asm["cubin"])
        f.flush()
        usage = subprocess.run([tool, "-res-usage", f.name], capture_output=True, text=True, check=True).stdout
        sass = subprocess.run([tool, "-sass", f.name], capture_output=True, text=True, check=True).stdout
    regs, stack = re.findall(r"REG:(\d+).*?STACK:(\d+)", usage)[0]
    count = len(re.findall(r"^\s+/\*[0-9a-f]+\*/\s+\S", sass, flags=re.M))
    what = f"pcf_fused {args.pcf_size}x{args.pcf_size} Gaussian, vector {args.pcf_vector}" if args.pcf else f"rings {args.rings}, {'normals' if args.normals else 'depth only'}"
    print(f"{what}, {options['num_warps']} warps: compile {seconds:.1f} s "
          f"(Triton {triton.__version__}; 0 s means its cache), {regs} registers, {stack} bytes of stack, "
          f"{count} SASS instructions")
    if args.sass:
        args.sass.write_text(sass)
    if args.ttgir:
        args.ttgir.write_text(compiled.asm["ttgir"])
    if args.opcodes:
        ops = re.findall(r"^\s+/\*[0-9a-f]+\*/\s+(?:@!?U?P\w+\s+)?([A-Z][A-Z0-9_]*(?:\.[A-Z0-9_]+)*)", sass, flags=re.M)
        hist = Counter(op.split(".")[0] for op in ops)
        print(" ".join(f"{k}:{v}" for k, v in hist.most_common()))


def rows_kernel(args):
    """hdao_rows at 1920x1080 as _hdao_recipe builds it: (kernel, constexprs, pointer types, the
    arguments divisible by 16, options)."""
    sources = 2 if args.normals else 1
    plan = TK._hdao_plan(1080, 1920, args.rings, default_kernel_scale(1080, 1920), sources, 32, TK.HDAO_ROWS_VECTOR)
    constexprs = dict(WP=plan["wp"], R=plan["r"], CENTRE=plan["centre"], SOURCES=sources, REJECT=args.normals,
                      REJECT_PAIRS=plan["reject_pairs"], APRON_BLOCKS=plan["apron_blocks"], T=32, FENCE=TK.HDAO_FENCE,
                      GROUPS=plan["groups"], ASM=TK.HDAO_ASM, KEYS=args.keys,
                      BOUNDS=TK._bounds_layout(plan, 32) if TK.HDAO_BOUNDS else None,
                      FACTORS=TK.HDAO_FACTORS and args.normals,
                      QSCALE=2.0 ** reduced.step_log2(0.00312, 0.43) if args.reduced else 0.0,
                      ADDMAX=TK.HDAO_ADDMAX and not args.no_addmax)
    pointers = {"src_ptr": "*fp32", "normal_ptr": "*fp32", "out_ptr": "*fp32", "flag_ptr": "*i8"}
    options = {"num_warps": args.warps, "enable_fp_fusion": False}
    if TK.HDAO_MAXNREG:
        options["maxnreg"] = TK.HDAO_MAXNREG
    # As a launch specialises them: aligned pointers, the scratch strides multiples of 16.
    return TK._kernels()[4], constexprs, pointers, (*pointers, "plane", "copy_stride", "source_stride"), options


def pcf_kernel(size: int = 8):
    """pcf_fused as _pcf_recipe builds it for pcf(size=size, kernel="gaussian", depth_bias=2e-4) on a GPU,
    for a contiguous map, receivers and output."""
    W, _, _, factors = pcf_module._standard_filter(size, "gaussian", None)
    recipe = TK._pcf_recipe(W, factors, 2e-4, True, TK.pcf_layout(), False)
    # A launch on contiguous tensors: Triton specialises integer arguments equal to 1, so the
    # innermost strides are constants (a footprint texel an immediate offset from its row).
    constexprs = dict(recipe["fused_meta"], sm_x=1, su_x=1, so_x=1)
    options = {"num_warps": constexprs.pop("num_warps")}
    if "maxnreg" in constexprs:
        options["maxnreg"] = constexprs.pop("maxnreg")
    pointers = {"map_ptr": "*fp32", "uvz_ptr": "*fp32", "out_ptr": "*fp32", "count_ptr": "*i32", "bounds_ptr": "*fp32",
                "bias64_ptr": "*fp64"}
    return TK._kernels()[3], constexprs, pointers, tuple(pointers), options


if __name__ == "__main__":
    main()
