"""A small PTX interpreter for the kernels' inline assembly, so that the CPU suite runs it.

The interpreter runs the kernels with ``ASM=False`` (it cannot execute PTX), so the inline asm of
``triton_jit.py`` only ever ran on a GPU. This module executes exactly the strings of the source
(read with :func:`inline_asm_calls`), one lane per array element, with the PTX ISA's semantics for
the few instructions they use, written from the ISA's text rather than from the kernels:

- integers are ``.u32``/``.s32``/``.b32`` bit patterns, wrapping modulo 2**32; ``.u16x2`` works
  on the two 16-bit halves apart, the first half the low one;
- ``.f32`` arithmetic rounds to nearest even; compares are ordered (false where either side is
  NaN); ``max.NaN``/``min.NaN`` give NaN where either side is NaN;
- ``setp.cmp.f16x2 p|q, a, b``: ``p`` compares the low halves, ``q`` the high ones (as LLVM's
  NVPTX back end lowers a ``<2 x half>`` compare: element 0, the low half, to the first
  predicate), with subnormal halves kept (no ``.ftz``);
- a guarded instruction (``@p``) leaves its destinations as they were where ``p`` is false.

Registers a snippet reads before writing hold random bits, so a result that depends on them shows.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).resolve().parent.parent / "torch_hdao" / "triton_jit.py"


def inline_asm_calls(path: Path = SOURCE) -> list[dict]:
    """Every ``tl.inline_asm_elementwise`` call of ``path``: its asm and constraint strings and the
    function it is in, in source order."""
    calls = []
    for fn in ast.walk(ast.parse(path.read_text())):
        if not isinstance(fn, ast.FunctionDef):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "inline_asm_elementwise":
                asm, constraints = (ast.literal_eval(a) for a in node.args[:2])
                calls.append(dict(function=fn.name, asm=asm, constraints=constraints, line=node.lineno))
    return sorted(calls, key=lambda c: c["line"])


def _split_operands(text: str) -> list[str]:
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "{[":
            depth += 1
        elif ch in "}]":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        out.append(cur.strip())
    return out


def _f32(bits):
    return np.asarray(bits, dtype=np.uint32).view(np.float32)


def _bits(floats):
    return np.asarray(floats, dtype=np.float32).view(np.uint32)


def _halves(bits):
    bits = np.asarray(bits, dtype=np.uint32)
    return bits & 0xFFFF, bits >> 16


def _join(lo, hi):
    return (np.asarray(lo, dtype=np.uint32) & 0xFFFF) | ((np.asarray(hi, dtype=np.uint32) & 0xFFFF) << 16)


_CMP = {"lt": np.less, "le": np.less_equal, "gt": np.greater, "ge": np.greater_equal, "eq": np.equal,
        "ne": np.not_equal}


def _compare(cmp: str, kind: str, a, b):
    if kind in ("u32", "b32"):
        return _CMP[cmp](a, b)
    if kind == "s32":
        return _CMP[cmp](a.view(np.int32), b.view(np.int32))
    if kind == "f32":
        x, y = _f32(a), _f32(b)
        ordered = ~(np.isnan(x) | np.isnan(y))
        return ordered & _CMP[cmp](x, y)
    raise NotImplementedError(f"setp/set type {kind}")


def run(asm: str, constraints: str, inputs: list, seed: int = 0) -> list[np.ndarray]:
    """Execute ``asm`` lane by lane. ``inputs`` are the operands after the outputs, as arrays of one
    length: floats as float32, integers as their 32-bit (``r``) patterns.
    Returns the outputs as uint32 patterns."""
    kinds = constraints.split(",")
    n_out = sum(k.startswith("=") for k in kinds)
    if len(inputs) != len(kinds) - n_out:
        raise ValueError(f"{len(kinds) - n_out} inputs expected, got {len(inputs)}")
    if any(k != "r" for k in kinds[n_out:]):  # a 64-bit ("l") operand would be cut to 32 bits below
        raise NotImplementedError(f"input constraints {constraints!r}: only 32-bit registers ('r')")
    n = len(np.asarray(inputs[0]))
    rng = np.random.default_rng(seed)
    regs: dict[str, np.ndarray] = {}
    for i in range(n_out):
        regs[f"${i}"] = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    for i, value in enumerate(inputs):
        value = np.asarray(value)
        if value.dtype == np.float32:
            value = value.view(np.uint32)
        regs[f"${n_out + i}"] = value.astype(np.uint32)
    preds: dict[str, np.ndarray] = {}

    def read(op: str) -> np.ndarray:
        if op in regs:
            return regs[op]
        if re.fullmatch(r"-?(0x[0-9a-fA-F]+|\d+)", op):
            return np.full(n, int(op, 0) & 0xFFFFFFFF, dtype=np.uint32)
        raise KeyError(f"operand {op!r} read before it was declared")

    body = asm.strip()
    if body.startswith("{") and body.endswith("}"):
        body = body[1:-1]
    for statement in filter(None, (s.strip() for s in body.split(";"))):
        if statement.startswith(".reg"):
            _, kind, names = statement.split(None, 2)
            for name in (s.strip() for s in names.split(",")):
                if kind == ".pred":
                    preds[name] = np.zeros(n, dtype=bool)
                else:
                    regs[name] = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
            continue
        guard = np.ones(n, dtype=bool)
        m = re.match(r"@(!?)(\w+)\s+(.*)", statement)
        if m:
            guard = ~preds[m.group(2)] if m.group(1) else preds[m.group(2)]
            statement = m.group(3)
        opcode, _, rest = statement.partition(" ")
        ops = _split_operands(rest)
        parts = opcode.split(".")
        name = parts[0]

        def write(dest: str, value) -> None:
            if dest not in regs:
                raise KeyError(f"destination {dest!r} was not declared")
            regs[dest] = np.where(guard, np.asarray(value).astype(np.uint32), regs[dest])

        def write_pred(dest: str, value) -> None:
            preds[dest] = np.where(guard, value, preds[dest])

        if name == "mov" and parts[1] == "b32":
            write(ops[0], read(ops[1]))
        elif name in ("add", "max", "min") and parts[-1] == "u16x2":
            (alo, ahi), (blo, bhi) = _halves(read(ops[1])), _halves(read(ops[2]))
            f = {"add": lambda x, y: (x + y) & 0xFFFF, "max": np.maximum, "min": np.minimum}[name]
            write(ops[0], _join(f(alo, blo), f(ahi, bhi)))
        elif name == "add" and parts[1] in ("u32", "s32"):
            write(ops[0], (read(ops[1]).astype(np.uint64) + read(ops[2])) & 0xFFFFFFFF)
        elif name == "mad" and parts[1:] == ["lo", "u32"]:
            a, b, c = (read(o).astype(np.uint64) for o in ops[1:])
            write(ops[0], (a * b + c) & 0xFFFFFFFF)
        elif name in ("max", "min") and parts[1] == "u32":
            write(ops[0], (np.maximum if name == "max" else np.minimum)(read(ops[1]), read(ops[2])))
        elif name in ("max", "min") and parts[1:] == ["NaN", "f32"]:
            x, y = _f32(read(ops[1])), _f32(read(ops[2]))
            r = (np.maximum if name == "max" else np.minimum)(x, y)  # numpy's propagate NaN
            write(ops[0], _bits(r))
        elif name == "add" and parts[1] == "f32":
            write(ops[0], _bits(_f32(read(ops[1])) + _f32(read(ops[2]))))
        elif name == "fma" and parts[1:] == ["rn", "f32"]:
            a, b, c = (_f32(read(o)).astype(np.float64) for o in ops[1:])
            product = a * b  # exact in float64
            total = product + c
            # Rounded once to float32 only where the float64 sum is exact; elsewhere refuse.
            if not np.all(np.isnan(total) | (total - product == c) | np.isinf(total)):
                raise NotImplementedError("fma.rn.f32 whose float64 sum rounds: not emulated")
            write(ops[0], _bits(total.astype(np.float32)))
        elif name == "setp" and parts[-1] == "f16x2":
            p, q = ops[0].split("|")
            a, b = (np.stack(_halves(read(o))).astype(np.uint16).view(np.float16) for o in ops[1:3])
            r = ~(np.isnan(a) | np.isnan(b)) & _CMP[parts[1]](a, b)
            write_pred(p, r[0])
            write_pred(q, r[1])
        elif name == "setp":
            write_pred(ops[0], _compare(parts[1], parts[2], read(ops[1]), read(ops[2])))
        elif name == "set" and parts[2] == "and" and parts[3:] == ["f32", "f32"]:
            ok = _compare(parts[1], "f32", read(ops[1]), read(ops[2])) & preds[ops[3]]
            write(ops[0], _bits(np.where(ok, 1.0, 0.0)))
        else:
            raise NotImplementedError(f"PTX {statement!r}")
    return [regs[f"${i}"] for i in range(n_out)]
