"""NativeFunction: compiled batch evaluation must agree with casadi's own, on both paths."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from asrl_cli.model import native
from asrl_cli.model.native import NativeFunction

TOL = 1e-12


def drag_step() -> ca.Function:
    """x+ = x + dt*f(x, u, theta): a point mass with quadratic drag, theta = (kd, ka, dt)."""
    x, u, th = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("theta", 3)
    p, v = x[:2], x[2:]
    kd, ka, dt = th[0], th[1], th[2]
    speed = ca.norm_2(v)
    f = ca.vertcat(v, -kd * v * speed + (ka * speed + 1) * u)
    return ca.Function("step", [x, u, th], [x + dt * f, p], ["x", "u", "theta"], ["xn", "p"])


def step_jacobian() -> ca.Function:
    """d x+ / d(x, u): 4x6 with structural zeros, so the generated code writes only nonzeros."""
    step = drag_step()
    x, u, th = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("theta", 3)
    jac = ca.jacobian(step(x, u, th)[0], ca.vertcat(x, u))
    return ca.Function("step_jac", [x, u, th], [jac])


def barrier() -> ca.Function:
    """Scalar h(x_ego, x_other, (a, Ds)) and a matrix (2x2) input, to cover both layouts."""
    xe, xo, q, m = ca.SX.sym("xe", 4), ca.SX.sym("xo", 4), ca.SX.sym("q", 2), ca.SX.sym("m", 2, 2)
    dp, dv = xe[:2] - xo[:2], xe[2:] - xo[2:]
    dist = ca.norm_2(dp)
    h = ca.dot(dp, dv) / ca.fmax(dist, 1e-6) + ca.sqrt(q[0] * ca.fmax(dist - q[1], 0))
    return ca.Function("h", [xe, xo, q, m], [h, ca.mtimes(m, dp)])


def mx_wrapper() -> ca.Function:
    """An MX Function calling an SX one: the generated code then has a nested call."""
    step = drag_step()
    x, u, th = ca.MX.sym("x", 4), ca.MX.sym("u", 2), ca.MX.sym("theta", 3)
    xn = step(x, u, th)[0]
    return ca.Function("mx_step", [x, u, th], [step(xn, u, th)[0]])


def random_inputs(fn: ca.Function, n: int, shared: set[int], seed: int = 0) -> list[np.ndarray]:
    """One (n, numel) array per input, (numel,) for shared ones; positive keeps sqrt real."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(fn.n_in()):
        size = fn.numel_in(i)
        out.append(rng.uniform(0.1, 2.0, size if i in shared else (n, size)))
    return out


def casadi_reference(fn: ca.Function, inputs: list[np.ndarray], n: int) -> list[np.ndarray]:
    """Item by item through casadi itself, flattened column-major like NativeFunction's rows."""
    rows: list[list[np.ndarray]] = [[] for _ in range(fn.n_out())]
    for k in range(n):
        args = []
        for i, a in enumerate(inputs):
            vec = a if a.ndim == 1 else a[k]
            args.append(ca.DM(vec.reshape(fn.size2_in(i), fn.size1_in(i)).T))
        for j, res in enumerate(fn.call(args)):
            rows[j].append(np.asarray(res.full()).ravel(order="F"))
    return [np.array(r).reshape(n, -1) for r in rows]


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    """A private library cache; the tests using it need gcc (CI has it)."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    return tmp_path / "native"


@pytest.fixture(autouse=True)
def fresh_warnings(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test sees the one-time fallback warning afresh."""
    monkeypatch.setattr(native, "_warned", set())
    monkeypatch.delenv("ASRL_NATIVE", raising=False)


CASES = {
    "step": (drag_step, {2}),  # theta shared by all items
    "jacobian": (step_jacobian, {2}),
    "barrier": (barrier, {2, 3}),
    "mx": (mx_wrapper, set()),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("n", [1, 3, 17])
def test_batch_matches_casadi(case: str, n: int, cache: Path) -> None:
    make, shared = CASES[case]
    fn = make()
    nf = NativeFunction(fn, cache_dir=cache)
    assert nf.is_native, nf.fallback_reason
    inputs = random_inputs(fn, n, shared)
    got = nf.batch(*inputs)
    want = casadi_reference(fn, inputs, n)
    assert [g.shape for g in got] == [(n, r * c) for r, c in nf.out_shapes]
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=0, atol=TOL)


def test_jacobian_structural_zeros_are_written(cache: Path) -> None:
    fn = step_jacobian()
    assert fn.sparsity_out(0).nnz() < fn.numel_out(0)  # the case this guards
    nf = NativeFunction(fn, cache_dir=cache)
    inputs = random_inputs(fn, 5, {2})
    buf = np.full((5, 24), np.nan)  # anything not written stays NaN
    nf.batch(*inputs, out=[buf])
    np.testing.assert_allclose(buf, casadi_reference(fn, inputs, 5)[0], rtol=0, atol=TOL)
    mats = nf.as_matrices(buf, 0)
    assert mats.shape == (5, 4, 6)
    np.testing.assert_array_equal(mats[:, :2, 4:], 0.0)  # dp/du: structurally zero


def test_single_call_returns_matrices(cache: Path) -> None:
    fn = barrier()
    nf = NativeFunction(fn, cache_dir=cache)
    xe, xo, q = np.array([1.0, 2, 0.5, -1]), np.array([-1.0, 0.5, 0, 0]), np.array([1.0, 0.5])
    m = np.array([[1.0, 2.0], [3.0, 4.0]])  # a (rows, cols) matrix, not column-major already
    h, mdp = nf(xe, xo, q, m)
    want = fn(xe, xo, q, m)
    assert h.shape == (1, 1) and mdp.shape == (2, 1)
    np.testing.assert_allclose(h, want[0].full(), rtol=0, atol=TOL)
    np.testing.assert_allclose(mdp, want[1].full(), rtol=0, atol=TOL)


def test_out_buffers_filled_in_place(cache: Path) -> None:
    fn = drag_step()
    nf = NativeFunction(fn, cache_dir=cache)
    x, u, th = random_inputs(fn, 6, {2})
    bufs = [np.zeros((6, 4)), np.zeros((6, 2))]
    res = nf.batch(x, u, th, out=bufs)
    assert res[0] is bufs[0] and res[1] is bufs[1]
    np.testing.assert_allclose(bufs[0], casadi_reference(fn, [x, u, th], 6)[0], atol=TOL)
    x[:] += 1.0  # same arrays, new contents: the remembered pointers must read them
    nf.batch(x, u, th, out=bufs)
    np.testing.assert_allclose(bufs[0], casadi_reference(fn, [x, u, th], 6)[0], atol=TOL)


def test_in_place_update_and_strided_views(cache: Path) -> None:
    fn = drag_step()
    nf = NativeFunction(fn, cache_dir=cache)
    x, u, th = random_inputs(fn, 4, {2})
    want = casadi_reference(fn, [x, u, th], 4)
    state = np.zeros((4, 10))
    state[:, 3:7] = x  # a row-strided view, both as input and as output
    view = state[:, 3:7]
    nf.batch(view, u, th, out=[view, np.empty((4, 2))])
    np.testing.assert_allclose(state[:, 3:7], want[0], rtol=0, atol=TOL)
    assert not state[:, :3].any() and not state[:, 7:].any()


def test_nan_propagates_like_casadi(cache: Path) -> None:
    fn = barrier()
    nf = NativeFunction(fn, cache_dir=cache)
    inputs = random_inputs(fn, 3, {2, 3})
    inputs[0][1, 0] = np.nan
    inputs[1][2, 1] = np.inf
    got = nf.batch(*inputs)
    for g, w in zip(got, casadi_reference(fn, inputs, 3), strict=True):
        np.testing.assert_allclose(g, w, rtol=0, atol=TOL, equal_nan=True)
    assert np.isnan(got[0][1, 0])


def test_all_inputs_shared(cache: Path) -> None:
    fn = drag_step()
    nf = NativeFunction(fn, cache_dir=cache)
    x, u, th = random_inputs(fn, 1, {0, 1, 2})
    assert nf.batch(x, u, th)[0].shape == (1, 4)  # n = 1 without out
    bufs = [np.empty((3, 4)), np.empty((3, 2))]
    nf.batch(x, u, th, out=bufs)  # n from out
    np.testing.assert_allclose(bufs[0], np.tile(nf(x, u, th)[0].ravel(), (3, 1)), atol=TOL)


def test_bad_buffers_rejected(cache: Path) -> None:
    nf = NativeFunction(drag_step(), cache_dir=cache)
    x, u, th = np.zeros((3, 4)), np.zeros((3, 2)), np.zeros(3)
    with pytest.raises(ValueError, match="disagree"):
        nf.batch(x, np.zeros((2, 2)), th)
    with pytest.raises(ValueError, match="input 1"):
        nf.batch(x, np.zeros((3, 3)), th)
    with pytest.raises(TypeError):
        nf.batch(x, u)
    read_only = np.zeros((3, 4))
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        nf.batch(x, u, th, out=[read_only, np.zeros((3, 2))])
    with pytest.raises(ValueError, match="shape"):
        nf.batch(x, u, th, out=[np.zeros((2, 4)), np.zeros((3, 2))])


def test_inputs_converted_when_not_float64(cache: Path) -> None:
    fn = drag_step()
    nf = NativeFunction(fn, cache_dir=cache)
    x = np.arange(12, dtype=np.int64).reshape(3, 4)
    u = np.asfortranarray(np.ones((3, 2)))  # columns contiguous, rows not
    got = nf.batch(x, u, [0.1, 0.2, 0.05])
    want = casadi_reference(fn, [x.astype(float), u, np.array([0.1, 0.2, 0.05])], 3)
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=TOL)


def test_cache_compiles_once_per_function(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    compiles: list[Path] = []
    real = native._compile
    monkeypatch.setattr(native, "_compile", lambda src, tgt: (compiles.append(tgt), real(src, tgt)))
    first = NativeFunction(drag_step(), cache_dir=cache)
    mtime = first.library.stat().st_mtime_ns
    second = NativeFunction(drag_step(), cache_dir=cache)  # rebuilt, equal Function
    assert second.library == first.library and second.compile_seconds is None
    assert first.library.stat().st_mtime_ns == mtime
    other = NativeFunction(step_jacobian(), cache_dir=cache)
    assert other.library != first.library
    assert compiles == [first.library, other.library]
    assert sorted(p.name for p in cache.glob("*.so")) == sorted(
        [first.library.name, other.library.name]
    )


def test_fallback_when_disabled_gives_same_numbers(
    cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fn = step_jacobian()
    inputs = random_inputs(fn, 17, {2})
    fast = NativeFunction(fn, cache_dir=cache).batch(*inputs)
    monkeypatch.setenv("ASRL_NATIVE", "0")
    with pytest.warns(RuntimeWarning, match="ASRL_NATIVE=0"):
        slow_fn = NativeFunction(fn, cache_dir=cache)
    assert not slow_fn.is_native
    slow = slow_fn.batch(*inputs)
    np.testing.assert_allclose(slow[0], fast[0], rtol=0, atol=TOL)
    bufs = [np.zeros_like(fast[0])]
    assert slow_fn.batch(*inputs, out=bufs)[0] is bufs[0]
    np.testing.assert_allclose(bufs[0], fast[0], rtol=0, atol=TOL)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        NativeFunction(fn, cache_dir=cache)  # the warning is one-time
    assert not seen


@pytest.mark.parametrize("case", sorted(CASES))
def test_fallback_layout_matches_native(
    case: str, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    make, shared = CASES[case]
    fn = make()
    inputs = random_inputs(fn, 3, shared)
    fast = NativeFunction(fn, cache_dir=cache).batch(*inputs)
    monkeypatch.setenv("ASRL_NATIVE", "0")
    with pytest.warns(RuntimeWarning):
        slow = NativeFunction(fn, cache_dir=cache).batch(*inputs)
    for s, f in zip(slow, fast, strict=True):
        np.testing.assert_allclose(s, f, rtol=0, atol=TOL)


def test_fallback_without_gcc(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cache = tmp_path / "native"
    monkeypatch.setattr(native, "_compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="gcc not found"):
        nf = NativeFunction(drag_step(), cache_dir=cache)
    assert not nf.is_native and not list(cache.glob("*.so"))
    x, u, th = random_inputs(nf.fn, 2, {2})
    np.testing.assert_allclose(
        nf.batch(x, u, th)[0], casadi_reference(nf.fn, [x, u, th], 2)[0], atol=TOL
    )


def test_fallback_when_gcc_fails(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(native, "CFLAGS", (*native.CFLAGS, "--no-such-flag"))
    with pytest.warns(RuntimeWarning, match="gcc failed"):
        nf = NativeFunction(drag_step(), cache_dir=cache)
    assert not nf.is_native
    assert not list(cache.iterdir())  # no temporaries left behind


def test_heap_work_arrays(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Work arrays above the stack limit are malloc'ed: same numbers."""
    monkeypatch.setattr(native, "STACK_LIMIT_BYTES", 0)
    fn = barrier()
    nf = NativeFunction(fn, cache_dir=cache)
    assert "malloc" in nf.library.with_suffix(".c").read_text()
    inputs = random_inputs(fn, 3, {2, 3})
    for g, w in zip(nf.batch(*inputs), casadi_reference(fn, inputs, 3), strict=True):
        np.testing.assert_allclose(g, w, rtol=0, atol=TOL)


def test_empty_batch(cache: Path) -> None:
    nf = NativeFunction(drag_step(), cache_dir=cache)
    got = nf.batch(np.empty((0, 4)), np.empty((0, 2)), np.zeros(3))
    assert [g.shape for g in got] == [(0, 4), (0, 2)]


def test_unloadable_cached_library_is_rebuilt(cache: Path) -> None:
    first = NativeFunction(drag_step(), cache_dir=cache)
    broken = cache / "other"
    broken.mkdir()
    (broken / first.library.name).write_bytes(b"not a shared library")
    nf = NativeFunction(drag_step(), cache_dir=broken)
    assert nf.is_native and nf.compile_seconds is not None
    x, u, th = random_inputs(nf.fn, 2, {2})
    np.testing.assert_allclose(nf.batch(x, u, th)[0], first.batch(x, u, th)[0], rtol=0, atol=TOL)
