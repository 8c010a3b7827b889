"""The compiled SQP stage gives the filter's numpy/osqp results: the same statuses and inputs
(up to rounding), and it hands every call it cannot decide back to that path."""

from __future__ import annotations

import collections

import casadi as ca
import numpy as np
import pytest

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController
from asrl_cli.safety.filter import EXACT, NOMINAL_SAFE, SafetyFilter, _exact_projection

N_DISCS = 3


def _disc_rows() -> ca.Function:
    """A robot at x (2-D) stepping x + 0.1 u, kept out of discs at the 'others' positions with
    radius params[0]: h_next is quadratic in u, so the filter needs its SQP iterations."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    xo, theta = ca.SX.sym("X_others", 2 * N_DISCS), ca.SX.sym("theta", 1)
    to, params = ca.SX.sym("Theta", N_DISCS), ca.SX.sym("params", 1)
    hs, hns, grads = [], [], []
    for j in range(N_DISCS):
        q = xo[2 * j : 2 * j + 2]
        nxt = x + 0.1 * u
        hs.append(ca.sumsqr(x - q) - params[0] ** 2)
        hns.append(ca.sumsqr(nxt - q) - params[0] ** 2)
        grads.append(ca.jacobian(hns[-1], u))
    grad = ca.vertcat(*grads)
    return ca.Function(
        "rows", [x, u, xo, theta, to, params], [ca.vertcat(*hs), ca.vertcat(*hns), grad.T]
    )


def _disc_filter(staged: bool, rows: ca.Function) -> SafetyFilter:
    f = SafetyFilter(
        2,
        np.zeros(N_DISCS, int),
        1,
        mode="fixed",
        gamma_range=(0.01, 1.0),
        decay_penalty=0.0,
        slack_penalty=1e4,
        policy="slack",
        input_weights=np.array([1.0, 4.0]),
    )
    if staged:
        f.attach_stage(rows)
    f.set_input_bounds(np.array([-3.0, -2.0]), np.array([3.0, 2.0]))
    return f


def test_stage_equals_the_numpy_path_on_nonlinear_rows():
    """Random disc problems (some infeasible, some with NaN positions): every status and input
    of the staged filter equals the numpy/osqp filter's."""
    rows = _disc_rows()
    numeric = rows.expand()
    rng = np.random.default_rng(3)
    staged, plain = _disc_filter(True, rows), _disc_filter(False, rows)
    assert staged.stage is not None and staged.stage.fn.is_native
    statuses = collections.Counter()
    theta, theta_o = np.zeros(1), np.zeros(N_DISCS)  # the rows read no params
    for trial in range(400):
        x = rng.uniform(-1, 1, 2)
        discs = rng.uniform(-2, 2, 2 * N_DISCS)
        if trial % 50 == 7:
            discs[0] = np.nan  # non-finite data: both take the failure path
        radius = np.array([rng.uniform(0.2, 0.8)])
        active = rng.uniform(size=N_DISCS) < 0.85
        staged.stage.bind(x, discs, theta, theta_o, radius, active.astype(float))

        def rows_at(u, x=x, discs=discs, radius=radius, active=active):
            h, hn, g = (np.asarray(v) for v in numeric(x, u, discs, theta, theta_o, radius))
            return h.ravel(), hn.ravel(), g.T.copy(), active

        u_nom = rng.uniform(-4, 4, 2)
        gamma = np.array([rng.uniform(0.05, 1.0)])
        got = staged.solve_sqp(u_nom, rows_at, gamma, iterations=6)
        want = plain.solve_sqp(u_nom, rows_at, gamma, iterations=6)
        assert got.status == want.status
        statuses[got.status] += 1
        np.testing.assert_allclose(got.u, want.u, atol=1e-8)
        np.testing.assert_allclose(got.h, want.h, atol=1e-12)
        np.testing.assert_array_equal(got.active, want.active)
        assert got.infeasible == want.infeasible and got.fallback == want.fallback
    # the sample reaches every branch: skip, exact, osqp (infeasible), failure (NaN)
    assert statuses[NOMINAL_SAFE] > 30 and statuses[EXACT] > 30
    assert statuses["non-finite barrier data"] == 8
    assert sum(v for k, v in statuses.items() if k not in (NOMINAL_SAFE, EXACT)) >= 8 + 10


@pytest.mark.parametrize(
    ("scenario", "gamma"), [("racing_2opp", 0.2), ("racing_2opp", 0.8), ("navigation", 0.3)]
)
def test_env_filter_takes_the_stage_and_matches_the_numpy_path(scenario, gamma):
    """In the racing and navigation envs each filter call is solved both ways on the same
    rows: same status, same input to 1e-9."""
    compiled = compile_file(
        scenario, ["safety.class_k.gamma=fixed", f"safety.class_k.value={gamma}"]
    )
    env = env_from_compiled(compiled)
    controller = BuiltinController(env)
    filt = env.unwrapped.filter
    assert filt.stage is not None
    solve_sqp = filt.solve_sqp
    counts = collections.Counter()

    def both(u_nom, rows_at, g, iterations, fallback=None, **kw):  # kw: the step's box
        stage, filt.stage = filt.stage, None
        want = solve_sqp(u_nom, rows_at, g, iterations, fallback=fallback, **kw)
        filt.stage = stage
        got = solve_sqp(u_nom, rows_at, g, iterations, fallback=fallback, **kw)
        assert got.status == want.status
        np.testing.assert_allclose(got.u, want.u, atol=1e-9)
        counts[got.status] += 1
        return got

    filt.solve_sqp = both
    obs, _ = env.reset(seed=0)
    for _ in range(150):
        obs, _, terminated, truncated, _ = env.step(controller.act(obs))
        if terminated or truncated:
            obs, _ = env.reset(seed=1)
    assert counts[EXACT] > 50 and counts[NOMINAL_SAFE] > 20, counts


def test_with_a_stage_the_separate_projection_is_never_built():
    """The racing filter decides every call with its stage (and osqp where no input meets
    the rows): the stand-alone projection, ~17 s of gcc at 12 rows, is not even looked up."""
    fixed = ["safety.class_k.gamma=fixed", "safety.class_k.value=0.5"]
    compiled = compile_file("racing_2opp", fixed)
    env = env_from_compiled(compiled)
    controller = BuiltinController(env)
    before = _exact_projection.cache_info()
    obs, _ = env.reset(seed=2)
    for _ in range(100):
        obs, _, terminated, truncated, _ = env.step(controller.act(obs))
        if terminated or truncated:
            obs, _ = env.reset(seed=3)
    after = _exact_projection.cache_info()
    assert (after.hits, after.misses) == (before.hits, before.misses)
    assert env.qp_log.solve_us  # the stage did solve QPs
