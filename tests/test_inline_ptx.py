"""The kernels' inline PTX, run on the CPU by ``tests/ptx.py`` and checked against what each
snippet stands for: the ``ASM=False`` branch beside it (which the interpreter tests run) and the
float definition of the test it implements. Without this the asm ran only on a GPU.

The strings are read from ``torch_hdao/triton_jit.py`` itself, so an edit to one is what runs here;
a snippet added without a case below fails ``test_every_inline_asm_has_a_case``.
"""

import numpy as np
import pytest
import torch

import ptx
from torch_hdao import reduced

CALLS = ptx.inline_asm_calls()


def _call(function: str, contains: str = "") -> dict:
    found = [c for c in CALLS if c["function"] == function and contains in c["asm"]]
    assert len(found) == 1, f"{function} {contains!r}: {len(found)} inline asm calls"
    return found[0]


# (function, a substring telling its snippets apart): one case each below.
CASES = [("_valley", ""), ("_valley_keys", "add.u32 db"), ("_valley_keys", "mad.lo.u32 db"), ("_valley_packed", ""),
         ("_fence", ""), ("_add_if_lit", "")]


def test_every_inline_asm_has_a_case():
    covered = sorted(_call(f, s)["line"] for f, s in CASES)
    assert covered == [c["line"] for c in CALLS], "an inline asm snippet of triton_jit.py has no case here"


def _special_floats(rng, n):
    """float32 values with the edge cases mixed in: both zeros, infinities, NaN, subnormals, and
    values that repeat (so that equal compares occur)."""
    pool = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-45, -1e-45, 1.0, 2.0, 1e30, -3.5], np.float32)
    x = rng.standard_normal(n).astype(np.float32) * np.float32(4)
    pick = rng.random(n) < 0.25
    x[pick] = rng.choice(pool, pick.sum())
    repeat = rng.random(n) < 0.25
    x[repeat] = rng.choice(x[:32], repeat.sum())
    return x


def _u32(rng, n):
    """uint32 patterns, half of them near 0 and 2**32 (the unsigned wrap)."""
    x = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    near = rng.random(n) < 0.5
    x[near] = (rng.integers(-40, 40, near.sum())).astype(np.int64).astype(np.uint32)
    return x


def _units(rng, n):
    return (rng.random(n) * 20).astype(np.float32)


def test_valley_float(fresh_seed):
    """_valley: + weight where max(a, b) <= alpha and min(a, b) >= rho, NaN failing (the branch
    beside it, with min/max propagating NaN)."""
    rng = np.random.default_rng(fresh_seed)
    n = 20000
    units, a, b, alpha, rho = _units(rng, n), *(_special_floats(rng, n) for _ in range(4))
    w = np.full(n, 0.29104, np.float32)
    call = _call("_valley")
    (got,) = ptx.run(call["asm"], call["constraints"], [units, a, b, alpha, rho, w], seed=fresh_seed)
    with np.errstate(invalid="ignore"):
        ok = (np.maximum(a, b) <= alpha) & (np.minimum(a, b) >= rho)  # numpy's max/min propagate NaN
    expected = units + np.where(ok, w, np.float32(0))
    np.testing.assert_array_equal(got, expected.view(np.uint32))
    assert 0.02 < ok.mean() < 0.95  # (~8%: the thresholds enclose both texels)


@pytest.mark.parametrize("twin_add", ["add.u32 db", "mad.lo.u32 db"])
def test_valley_keys(fresh_seed, twin_add):
    """_valley_keys (both forms): + weight where max.u32(a * one - kr, b * one - kr) < count, as
    the branch beside it computes; and, on keys of floats, exactly where rho <= a, b <= alpha."""
    rng = np.random.default_rng(fresh_seed)
    n = 20000
    call = _call("_valley_keys", twin_add)
    units, w, one = _units(rng, n), np.full(n, 0.17365, np.float32), np.ones(n, np.uint32)
    a, b, nkr, count = (_u32(rng, n) for _ in range(4))
    (got,) = ptx.run(call["asm"], call["constraints"], [units, a, b, nkr, count, one, w], seed=fresh_seed)
    da, db = (a.astype(np.uint64) + nkr) & 0xFFFFFFFF, (b.astype(np.uint64) + nkr) & 0xFFFFFFFF
    ok = np.maximum(da, db) < count
    np.testing.assert_array_equal(got, (units + np.where(ok, w, np.float32(0))).view(np.uint32))
    assert 0.05 < ok.mean() < 0.95

    # On floats: order-preserving keys (torch_hdao.reduced's, the kernel's _key) and the interval
    # of _key_interval, written again here from its comment (count = key(alpha) - key(rho) + 1,
    # 0 if none). The expected sums come from the float compares alone.
    def key(x):
        return reduced._key(torch.from_numpy(x)).numpy().astype(np.int32)

    fa, fb = _special_floats(rng, n), _special_floats(rng, n)
    # Thresholds as _thresholds makes them: a zero alpha is +0, a zero rho is -0 (the extreme
    # zeros that pass: both zeros pass or neither).
    alpha, rho = np.abs(_special_floats(rng, n)), -np.abs(_special_floats(rng, n))
    swap = rng.random(n) < 0.3
    alpha[swap], rho[swap] = rho[swap], alpha[swap]  # empty intervals too
    alpha[alpha == 0], rho[rho == 0] = np.float32(0.0), np.float32(-0.0)
    ka, kr = key(alpha).astype(np.int64), key(rho).astype(np.int64)
    valid = ~np.isnan(alpha) & ~np.isnan(rho) & (ka >= kr)
    count = np.where(valid, ka - kr + 1, 0).astype(np.uint32)
    nkr = (-kr).astype(np.uint32)
    (got,) = ptx.run(call["asm"], call["constraints"],
                     [units, key(fa).view(np.uint32), key(fb).view(np.uint32), nkr, count, one, w], seed=fresh_seed)
    with np.errstate(invalid="ignore"):
        ok = (fa >= rho) & (fa <= alpha) & (fb >= rho) & (fb <= alpha)
    np.testing.assert_array_equal(got, (units + np.where(ok, w, np.float32(0))).view(np.uint32))
    assert 0.02 < ok.mean() < 0.95


def test_valley_packed(fresh_seed):
    """_valley_packed: per 16-bit lane (low lane: the first sum), + weight where
    max((a - lo) mod 2**16, (b - lo) mod 2**16) < count, counts up to COUNT_LIMIT (the
    definition in torch_hdao.reduced); the asm compares the clamped lanes as float16."""
    rng = np.random.default_rng(fresh_seed)
    n = 40000
    call = _call("_valley_packed")

    def lanes():
        x = rng.integers(0, 2**16, (2, n))
        small = rng.random((2, n)) < 0.5  # near the wrap and the float16 subnormals
        x[small] = rng.integers(-1100, 1100, small.sum()) % 2**16
        return x

    a, b, nlo = lanes(), lanes(), lanes()
    count = rng.integers(0, reduced.COUNT_LIMIT + 1, (2, n))
    edge = rng.random((2, n)) < 0.3
    count[edge] = rng.choice([0, 1, 2, 1023, 1024, reduced.COUNT_LIMIT], edge.sum())
    word = lambda x: (x[0] | (x[1] << 16)).astype(np.uint32)  # noqa: E731
    u_lo, u_hi, w = _units(rng, n), _units(rng, n), np.full(n, 0.5, np.float32)
    inputs = [u_lo, u_hi, word(a), word(b), word(nlo), word(count), w]
    got_lo, got_hi = ptx.run(call["asm"], call["constraints"], inputs, seed=fresh_seed)
    lo = -nlo % 2**16  # the lanes hold -lo
    ok = np.maximum((a - lo) % 2**16, (b - lo) % 2**16) < count
    np.testing.assert_array_equal(got_lo, (u_lo + np.where(ok[0], w, np.float32(0))).view(np.uint32))
    np.testing.assert_array_equal(got_hi, (u_hi + np.where(ok[1], w, np.float32(0))).view(np.uint32))
    assert 0.05 < ok[0].mean() < 0.95 and 0.05 < ok[1].mean() < 0.95


def test_fence_is_the_identity(fresh_seed):
    rng = np.random.default_rng(fresh_seed)
    x = _special_floats(rng, 1000)
    call = _call("_fence")
    (got,) = ptx.run(call["asm"], call["constraints"], [x], seed=fresh_seed)
    np.testing.assert_array_equal(got, x.view(np.uint32))


def test_add_if_lit(fresh_seed):
    """_add_if_lit: acc + weight where zc <= tex (a NaN on either side never lights)."""
    rng = np.random.default_rng(fresh_seed)
    n = 20000
    acc, zc, tex, weight = _units(rng, n), _special_floats(rng, n), _special_floats(rng, n), _units(rng, n)
    call = _call("_add_if_lit")
    (got,) = ptx.run(call["asm"], call["constraints"], [acc, zc, tex, weight], seed=fresh_seed)
    with np.errstate(invalid="ignore"):
        lit = zc <= tex
    np.testing.assert_array_equal(got, np.where(lit, acc + weight, acc).view(np.uint32))
    assert 0.05 < lit.mean() < 0.95


def test_the_interpreter_on_answers_worked_by_hand():
    """tests/ptx.py itself, on instructions whose answers follow from the PTX ISA by hand."""
    u = lambda *v: np.array(v, np.uint32)  # noqa: E731
    f = lambda *v: np.array(v, np.float32)  # noqa: E731
    run = lambda asm, c, *ins: ptx.run(asm, c, list(ins))  # noqa: E731
    # 16-bit lanes wrap apart: 0xFFFF + 1 is 0 in the low lane, with no carry into the high one.
    assert run("add.u16x2 $0, $1, $2;", "=r,r,r", u(0x0001FFFF), u(0x00010001))[0][0] == 0x00020000
    assert run("max.u16x2 $0, $1, $2;", "=r,r,r", u(0x8000_0001), u(0x0001_8000))[0][0] == 0x8000_8000
    # 32-bit integers wrap; mad.lo keeps the low word of the product.
    assert run("add.u32 $0, $1, $2;", "=r,r,r", u(0xFFFFFFFF), u(2))[0][0] == 1
    assert run("mad.lo.u32 $0, $1, $2, $3;", "=r,r,r,r", u(0x10000), u(0x10001), u(5))[0][0] == 0x10005
    # Unsigned and signed compares differ on the top bit; float compares with NaN are false.
    lt = "{ .reg .pred p; setp.lt.%s p, $1, $2; mov.b32 $0, 0; @p mov.b32 $0, 1; }"
    assert run(lt % "u32", "=r,r,r", u(1), u(0x80000000))[0][0] == 1
    assert run(lt % "s32", "=r,r,r", u(1), u(0x80000000))[0][0] == 0
    nan = f(np.nan)
    assert run(lt % "f32", "=r,r,r", nan, f(1))[0][0] == 0 and run(lt % "f32", "=r,r,r", f(-0.0), f(0.0))[0][0] == 0
    # set.and gives 1.0f (0x3F800000) or 0.0f; the low half is the first f16x2 predicate.
    both = "{ .reg .pred p; setp.ne.b32 p, $3, 0; set.le.and.f32.f32 $0, $1, $2, p; }"
    assert list(run(both, "=r,r,r,r", f(1, 1, 3), f(2, 2, 2), u(1, 0, 1))[0]) == [0x3F800000, 0, 0]
    halves = ("{ .reg .pred p, q; setp.lt.f16x2 p|q, $1, $2; mov.b32 $0, 0; @p add.u32 $0, $0, 1; "
              "@q add.u32 $0, $0, 2; }")
    # low halves: subnormal 0x0001 < 0x0002; high halves: 0x3C00 (1.0) < 0x3800 (0.5) is false.
    assert run(halves, "=r,r,r", u(0x3C00_0001), u(0x3800_0002))[0][0] == 1
    assert np.isnan(run("max.NaN.f32 $0, $1, $2;", "=r,r,r", f(1), nan)[0].view(np.float32)[0])
    assert run("fma.rn.f32 $0, $1, $2, $3;", "=r,r,r,r", f(1), f(0.25), f(2))[0].view(np.float32)[0] == 2.25
    # A register read before any write holds random bits: a snippet that relied on one shows.
    a, b = (ptx.run("{ .reg .b32 t; mov.b32 $0, t; }", "=r,r", [u(0)], seed=s)[0][0] for s in (1, 2))
    assert a != b
