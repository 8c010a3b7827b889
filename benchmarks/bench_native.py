"""Per-call cost of casadi `Function.map` versus NativeFunction.batch, by batch size.

Run by hand from the repository root: `python benchmarks/bench_native.py`. It compiles into a
fresh temporary cache, so the compile times it prints are real; `--cache DIR` reuses one.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import timeit
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from asrl_cli.model.native import NativeFunction, generate_source

SIZES = (1, 6, 42, 90)


def double_integrator() -> ca.Function:
    """x = (p, v) in the plane: p+ = p + dt v, v+ = v + dt u; theta = (dt,) shared."""
    x, u, th = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("theta", 1)
    dt = th[0]
    return ca.Function("di_step", [x, u, th], [ca.vertcat(x[:2] + dt * x[2:], x[2:] + dt * u)])


def barrier_row() -> ca.Function:
    """h at the predicted next state and dh/du: one CBF constraint row of the safety filter.

    h = dot(dp, dv)/max(|dp|, 1e-6) + sqrt(a max(|dp| - Ds, 0)), dp = pe - po, dv = ve - vo;
    the ego steps with drag, pe+ = pe + dt ve, ve+ = ve + dt(-kd ve|ve| + (ka|ve| + 1) u), the
    other agent at constant velocity. theta = (kd, ka, dt, a, Ds) shared.
    """
    xe, xo, u = ca.SX.sym("xe", 4), ca.SX.sym("xo", 4), ca.SX.sym("u", 2)
    th = ca.SX.sym("theta", 5)
    kd, ka, dt, a, ds = (th[i] for i in range(5))
    pe, ve, po, vo = xe[:2], xe[2:], xo[:2], xo[2:]
    speed = ca.norm_2(ve)
    pe_n = pe + dt * ve
    ve_n = ve + dt * (-kd * ve * speed + (ka * speed + 1) * u)
    dp, dv = pe_n - (po + dt * vo), ve_n - vo
    dist = ca.norm_2(dp)
    h = ca.dot(dp, dv) / ca.fmax(dist, 1e-6) + ca.sqrt(a * ca.fmax(dist - ds, 0))
    return ca.Function("barrier_row", [xe, xo, u, th], [h, ca.jacobian(h, u)])


def inputs_for(fn: ca.Function, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Batched (n, numel) inputs, the last one (theta) shared."""
    last = fn.n_in() - 1
    return [
        rng.uniform(0.1, 1.0, fn.numel_in(i) if i == last else (n, fn.numel_in(i)))
        for i in range(fn.n_in())
    ]


def median_us(call: Callable[[], object], budget_s: float = 0.15) -> float:
    """Median over repeats of the mean per-call time, in us."""
    once = timeit.timeit(call, number=20) / 20
    number = max(20, int(budget_s / 7 / max(once, 1e-9)))
    return statistics.median(timeit.repeat(call, number=number, repeat=7)) / number * 1e6


def casadi_calls(fn: ca.Function, ins: list[np.ndarray]) -> tuple[Callable, Callable]:
    """fn.map(n) called with numpy arrays: bare, and with its results turned back into numpy."""
    mapped = fn.map(ins[0].shape[0])
    args = [a.T if a.ndim == 2 else a for a in ins]  # map wants items as columns

    def bare() -> object:
        return mapped(*args)

    def to_numpy() -> list[np.ndarray]:
        res = mapped(*args)
        return [np.asarray(r).T for r in (res if isinstance(res, tuple) else (res,))]

    return bare, to_numpy


def check(nf: NativeFunction, ins: list[np.ndarray]) -> None:
    """The native rows agree with casadi's map before anything is timed."""
    n = ins[0].shape[0]
    res = nf.fn.map(n).call([ca.DM(a.T if a.ndim == 2 else a) for a in ins])
    for j, (got, want) in enumerate(zip(nf.batch(*ins), res, strict=True)):
        rows, cols = nf.out_shapes[j]
        want = want.full().reshape(rows, n, cols).transpose(1, 2, 0).reshape(n, rows * cols)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def native_calls(nf: NativeFunction, ins: list[np.ndarray]) -> tuple[Callable, Callable]:
    """NativeFunction.batch: allocating its outputs, and into preallocated ones."""
    check(nf, ins)
    bufs = [np.empty((ins[0].shape[0], s)) for s in nf.out_sizes]
    return (lambda: nf.batch(*ins)), (lambda: nf.batch(*ins, out=bufs))


def build(fn: ca.Function, cache: Path) -> tuple[NativeFunction, float]:
    """NativeFunction and the time code generation took (gcc's is nf.compile_seconds)."""
    start = time.perf_counter()
    generate_source(fn)
    codegen_s = time.perf_counter() - start
    return NativeFunction(fn, cache_dir=cache), codegen_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, help="cache dir (default: a fresh temporary one)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run(args.cache or Path(tmp))


def run(cache: Path) -> None:
    """Print compile times, then the table."""
    rng = np.random.default_rng(0)
    header = f"{'function':12s} {'n':>3s} {'map':>8s} {'map+np':>8s} {'native':>8s}"
    header += f" {'nat out=':>8s} {'speedup':>8s}"
    rows = []
    for fn in (double_integrator(), barrier_row()):
        nf, codegen_s = build(fn, cache)
        assert nf.is_native, nf.fallback_reason
        gcc = "cached" if nf.compile_seconds is None else f"{nf.compile_seconds * 1e3:.0f} ms"
        print(f"{fn.name()}: codegen {codegen_s * 1e3:.1f} ms, gcc {gcc}")
        for n in SIZES:
            ins = inputs_for(fn, n, rng)
            bare, to_np = casadi_calls(fn, ins)
            fast, fast_out = native_calls(nf, ins)
            t = [median_us(c) for c in (bare, to_np, fast, fast_out)]
            rows.append(
                f"{fn.name():12s} {n:3d} {t[0]:8.2f} {t[1]:8.2f} {t[2]:8.2f} {t[3]:8.2f}"
                f" {t[1] / t[3]:7.0f}x"
            )
    print("\nmedian us per call (map+np: results converted back; speedup: map+np / nat out=)")
    print(header)
    print("\n".join(rows))


if __name__ == "__main__":
    main()
