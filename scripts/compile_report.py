"""Compile the HDAO row kernel for the H100 (sm_90) on a machine without a GPU, with Triton's own
compiler and ptxas, and report compile time, registers, spill stack and SASS instruction count.

    python scripts/compile_report.py [--sources] [--normals] [--warps 8] [--maxnreg N] [--rings 4] [--keys] [--reduced] [--no-addmax] [--opcodes] [--branches]
    python scripts/compile_report.py --pcf [--pcf-size 8] [--pcf-inside N | --pcf-no-inside] [--opcodes] [--sass F] [--ttgir F]

1920x1080, the default kernel scale, skipping compiled in (it is a run-time flag). The launch is
the one ``hdao`` or ``pcf`` makes on contiguous tensors, captured on the CPU, and is compiled as
Triton specialises it (integers equal to 1 as constants, multiples of 16 marked so).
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

import torch  # noqa: E402

from torch_hdao import triton_kernels as TK  # noqa: E402

# The modules, not the functions torch_hdao exports under their names.
hdao_module = importlib.import_module("torch_hdao.hdao")
pcf_module = importlib.import_module("torch_hdao.pcf")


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
    ap.add_argument("--branches", action="store_true",
                    help="also list the forward branches over 50 instructions (index, target, instructions skipped)")
    ap.add_argument("--sass", type=Path, default=None, help="write the SASS to this file")
    ap.add_argument("--ttgir", type=Path, default=None, help="write Triton's GPU IR (the layouts) to this file")
    ap.add_argument("--sources", action="store_true",
                    help="hdao_sources (camera Z, the block bounds, the rejection factors) instead of hdao_rows")
    ap.add_argument("--sources-rows", type=int, default=TK.HDAO_SOURCES_ROWS,
                    help="with --sources: HDAO_SOURCES_ROWS, the rows of a program a step (1, 2, 4 or 8)")
    ap.add_argument("--pcf", action="store_true",
                    help="pcf_fused instead: the Gaussian (--pcf-size) with skipping and a depth bias, the module's layout")
    ap.add_argument("--pcf-size", type=int, default=8, help="with --pcf: the Gaussian's N")
    ap.add_argument("--pcf-inside", type=int, default=TK.PCF_INSIDE,
                    help="with --pcf: PCF_INSIDE, the largest N whose interior footprints are read unclamped")
    ap.add_argument("--pcf-no-inside", action="store_true", help="with --pcf: every footprint clamped (PCF_INSIDE off)")
    ap.add_argument("--pcf-tile-x", type=int, default=TK.PCF_TILE_X, help="with --pcf: PCF_TILE_X")
    args = ap.parse_args()
    TK.PCF_TILE_X = args.pcf_tile_x
    TK.PCF_INSIDE = 0 if args.pcf_no_inside else args.pcf_inside
    TK.HDAO_SOURCES_ROWS = args.sources_rows
    if args.maxnreg is not None:
        TK.HDAO_MAXNREG = TK.PCF_MAXNREG = args.maxnreg or None
    if args.pcf:
        kernel, constexprs, types, divisible, options = pcf_kernel(args.pcf_size)
    else:
        kernel, constexprs, types, divisible, options = rows_kernel(args, "hdao_sources" if args.sources else "hdao_rows")
    names = kernel.arg_names
    signature = {n: "constexpr" if n in constexprs else types[n] for n in names}
    attrs = {(names.index(n),): [["tt.divisibility", 16]] for n in divisible}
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
    what = "hdao_sources, " if args.sources else ""
    what += f"pcf_fused {args.pcf_size}x{args.pcf_size} Gaussian, tiles {args.pcf_tile_x} wide" if args.pcf \
        else f"rings {args.rings}, {'normals' if args.normals else 'depth only'}"
    print(f"{what}, {options['num_warps']} warps: compile {seconds:.1f} s "
          f"(Triton {triton.__version__}; 0 s means its cache), {regs} registers, {stack} bytes of stack, "
          f"{count} SASS instructions")
    if args.sass:
        args.sass.write_text(sass)
    if args.ttgir:
        args.ttgir.write_text(compiled.asm["ttgir"])
    if args.branches:
        # Instruction i of the listing, by address; a branch's target is an address.
        listing = re.findall(r"^\s+/\*([0-9a-f]+)\*/\s+([^;]*);", sass, flags=re.M)
        index = {int(a, 16): i for i, (a, _) in enumerate(listing)}
        for i, (_, text) in enumerate(listing):
            target = re.search(r"\bBRA (?:!?P\d, )?0x([0-9a-f]+)$", text.strip())
            if target and index.get(int(target.group(1), 16), i) - i > 50:
                j = index[int(target.group(1), 16)]
                print(f"branch at {i} ({text.strip()}) to {j}: skips {j - i - 1} of {len(listing)}")
    if args.opcodes:
        ops = re.findall(r"^\s+/\*[0-9a-f]+\*/\s+(?:@!?U?P\w+\s+)?([A-Z][A-Z0-9_]*(?:\.[A-Z0-9_]+)*)", sass, flags=re.M)
        hist = Counter(op.split(".")[0] for op in ops)
        print(" ".join(f"{k}:{v}" for k, v in hist.most_common()))


def _captured(call, kernel_name: str):
    """The launch of ``kernel_name`` that ``call()`` makes, captured instead of run: hdao and pcf
    on CPU tensors, with the Triton path forced and every launch recorded as (prepared, tensors)."""
    seen = []
    saved = TK.usable, TK._launch_prepared, pcf_module._resolve_method
    TK.usable = lambda device: True
    TK._launch_prepared = lambda prepared, tensors: seen.append((prepared, tensors))
    pcf_module._resolve_method = lambda *a, **k: "triton"
    try:
        call()
    finally:
        TK.usable, TK._launch_prepared, pcf_module._resolve_method = saved
        hdao_module._TRITON_CALLS.clear()
        pcf_module._TRITON_CALLS.clear()
        TK._PCF_LAUNCHERS.clear()
    found = [(p, t) for p, t in seen if p[0].__name__ == kernel_name]
    return as_launched(*found[0])


def as_launched(prepared: tuple, tensors: tuple):
    """(kernel, constexprs, argument types, arguments divisible by 16, options) as Triton
    specialises this launch: 16-byte aligned pointers; integer arguments equal to 1 become
    constants and multiples of 16 are marked so, except those the kernel keeps at run time
    (``do_not_specialize``)."""
    kernel, _, scalars, meta, _ = prepared
    names = [p.name for p in kernel.params]
    run_time = [p for p in kernel.params if not p.is_constexpr]
    constexprs = {k: v for k, v in meta.items() if k in names}
    options = {k: v for k, v in meta.items() if k not in names}
    types = {torch.float32: "*fp32", torch.float64: "*fp64", torch.int32: "*i32", torch.int8: "*i8",
             torch.float16: "*fp16", torch.bfloat16: "*bf16"}
    signature = {p.name: types[t.dtype] for p, t in zip(run_time, tensors)}
    divisible = list(signature)
    for p, value in zip(run_time[len(tensors):], scalars):
        signature[p.name] = "fp32" if type(value) is float else "i32"
        if type(value) is int and not p.do_not_specialize:
            if value == 1:
                constexprs[p.name] = 1
            elif value % 16 == 0:
                divisible.append(p.name)
    return kernel, constexprs, signature, tuple(divisible), options


def rows_kernel(args, name: str = "hdao_rows"):
    """hdao_rows (or ``name``) as ``hdao`` launches it at 1920x1080 with skipping, on contiguous float32 depth
    (and normals), with the module's settings as the flags set them."""
    TK.HDAO_ROWS_WARPS, TK.HDAO_KEYS, TK.HDAO_ADDMAX = args.warps, args.keys, TK.HDAO_ADDMAX and not args.no_addmax
    depth = torch.rand(1, 1, 1080, 1920)
    normals = torch.randn(1, 3, 1080, 1920) if args.normals else None
    return _captured(lambda: hdao_module.hdao(depth, normals=normals, near=0.1, far=100.0, rings=args.rings,
                                              engine="triton", skip=True,
                                              precision="reduced" if args.reduced else "exact"), name)


def pcf_kernel(size: int = 8):
    """pcf_fused as ``pcf(size=size, kernel="gaussian", depth_bias=2e-4)`` launches it on a
    contiguous 1024 x 1024 map and 1920 x 1080 receivers."""
    shadow_map, uvz = torch.rand(1, 1, 1024, 1024), torch.rand(1, 3, 1080, 1920)
    return _captured(lambda: pcf_module.pcf(shadow_map, uvz, size=size, kernel="gaussian", depth_bias=2e-4), "pcf_fused")


if __name__ == "__main__":
    main()
