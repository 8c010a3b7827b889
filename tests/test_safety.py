"""Guarantees of the safety layer: forward invariance where the QP is feasible, OD-CBF limits,
the exact batched projection, and the hand-derived barrier of the paper."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from asrl_cli.envs.factory import compile_file
from asrl_cli.envs.navigation import NavigationEnv
from asrl_cli.model.native import NativeFunction
from asrl_cli.safety.filter import EXACT, NOMINAL_SAFE, SafetyFilter
from asrl_cli.safety.small_qp import build_projection


def _nav(*overrides: str):
    return compile_file("navigation", list(overrides))


def _filter(compiled, rows: int, mode: str = "fixed", penalty: float = 1e4) -> SafetyFilter:
    ck = compiled.spec.safety.class_k
    return SafetyFilter(
        compiled.model.nu,
        np.zeros(rows, dtype=int),
        1,
        mode=mode,
        gamma_range=tuple(ck.range),
        decay_penalty=penalty,
        slack_penalty=100.0,
        policy="slack",
    )


def test_barrier_value_and_jacobian_match_the_paper_equation():
    compiled = _nav()
    b = compiled.ego_plan.barriers[0]
    xe = np.array([1.0, 2.0, 0.5, -1.0])  # p, v of the ego
    xo = np.array([9.0, -4.0, -0.3, 0.7])
    d_s, a_brake = 5.0, 6.4
    dp, dv = xe[:2] - xo[:2], xe[2:] - xo[2:]
    dist = np.linalg.norm(dp)
    expected = dp @ dv / dist + np.sqrt(a_brake * (dist - d_s))
    theta_b = b.params({"D_s": d_s, "a_brake": a_brake})
    assert float(b.value_fn(xe, xo, theta_b)) == pytest.approx(expected, rel=1e-12)

    # d h / d v_ego = dp / |dp| (the sqrt term does not depend on v); d h / d p_ego by hand:
    jac = ca.Function(
        "j",
        [b.value_fn.sx_in(0)],
        [ca.jacobian(b.value_fn(b.value_fn.sx_in(0), xo, theta_b), b.value_fn.sx_in(0))],
    )
    grad = np.asarray(jac(xe)).ravel()
    e = dp / dist
    d_dot_dp = (dv - e * (e @ dv)) / dist
    d_sqrt_dp = 0.5 * a_brake / np.sqrt(a_brake * (dist - d_s)) * e
    np.testing.assert_allclose(grad[:2], d_dot_dp + d_sqrt_dp, rtol=1e-10)
    np.testing.assert_allclose(grad[2:], e, rtol=1e-10)


def test_row_gradient_is_exact_for_the_double_integrator():
    """h(f(x, u)) is affine in u for the braking barrier: the linearised row is exact."""
    compiled = _nav()
    b = compiled.ego_plan.barriers[0]
    assert b.affine_in_u
    rng = np.random.default_rng(1)
    theta = compiled.model.param_defaults
    xe, xo = np.array([[0.0, 0.0, 2.0, 1.0]]), np.array([[8.0, 3.0, -1.0, 0.0]])
    tb = b.param_defaults[None]
    u0 = np.zeros((1, 2))
    h, hn, g = b.rows_batch(xe, u0, xo, tb, theta[None], theta[None])
    for _ in range(5):
        u = rng.uniform(-8, 8, size=(1, 2))
        _, hn_u, _ = b.rows_batch(xe, u, xo, tb, theta[None], theta[None])
        assert hn_u[0] == pytest.approx(hn[0] + g[0] @ u[0], abs=1e-9)


@pytest.mark.parametrize("prediction", ["zero_input", "static"])
def test_barrier_stays_nonnegative_where_the_qp_is_feasible(prediction):
    """Forward invariance (paper lemma): neighbours move exactly as the filter predicts, the
    nominal input drives the ego at them, and h >= 0 must hold on every feasible step."""
    compiled = _nav(f"safety.other_prediction={prediction}")
    model, b = compiled.model, compiled.ego_plan.barriers[0]
    rng = np.random.default_rng(7)
    k = 3  # neighbours
    filt = _filter(compiled, rows=k)
    theta = model.params({"kd": 0.04, "ka": 0.1})  # filter model == true model here
    x_lo, x_hi, u_lo, u_hi = model.bounds(theta)
    filt.set_input_bounds(u_lo, u_hi)
    tb = np.tile(b.param_defaults, (k, 1))
    th = np.tile(theta, (k, 1))
    checked = 0
    while checked < 2000:
        ego = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)])
        others = np.column_stack([rng.uniform(-25, 25, (k, 2)), rng.uniform(-2, 2, (k, 2))])
        others[:, :2] += ego[:2]
        h0 = b.values_batch(np.tile(ego, (k, 1)), others, tb)
        if np.any(h0 < 0):
            continue
        gamma = np.array([rng.uniform(0.01, 1.0)])
        for _ in range(40):
            target = others[rng.integers(k), :2]
            u_nom = 8.0 * (target - ego[:2]) / max(np.linalg.norm(target - ego[:2]), 1e-9)
            h, hn, g = b.rows_batch(
                np.tile(ego, (k, 1)), np.tile(u_nom, (k, 1)), others, tb, th, th
            )
            res = filt.solve(u_nom, h, hn, g, np.ones(k, bool), gamma)
            ego = model.step_batch(ego[None], res.u[None], theta[None])[0]
            if prediction == "zero_input":
                others = model.step_batch(others, np.zeros((k, 2)), th)
            h_new = b.values_batch(np.tile(ego, (k, 1)), others, tb)
            if not res.infeasible:
                assert np.all(h_new >= (1 - gamma[0]) * h - 1e-6), (h, h_new, res)
                assert np.all(h_new >= -1e-6)
                checked += 1
            if np.any(h_new < 0):
                break


def test_od_cbf_limits():
    """Huge decay penalty: OD-CBF equals S-CBF at the nominal gamma. Zero penalty: feasible
    whenever some gamma in the range makes S-CBF feasible."""
    compiled = _nav()
    model, b = compiled.model, compiled.ego_plan.barriers[0]
    theta = model.param_defaults
    _, _, u_lo, u_hi = model.bounds(theta)
    rng = np.random.default_rng(3)
    k = 4
    tb, th = np.tile(b.param_defaults, (k, 1)), np.tile(theta, (k, 1))
    lo, hi = compiled.spec.safety.class_k.range
    agreements = rescued = 0
    for _ in range(1500):
        ego = np.concatenate([[0.0, 0.0], rng.uniform(-6, 6, 2)])
        # Neighbours around the ego, closing in: tight enough that small gammas fail.
        angle = rng.uniform(0, 2 * np.pi, k)
        ring = rng.uniform(5.5, 9, k)[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        others = np.column_stack([ring, -0.5 * ring + rng.uniform(-2, 2, (k, 2))])
        u_nom = rng.uniform(-8, 8, 2)
        h, hn, g = b.rows_batch(np.tile(ego, (k, 1)), np.tile(u_nom, (k, 1)), others, tb, th, th)
        if np.any(h < 0):
            continue
        gamma_nom = np.array([rng.uniform(lo, 0.3)])
        active = np.ones(k, bool)
        fixed = _filter(compiled, k, "fixed")
        fixed.set_input_bounds(u_lo, u_hi)
        stiff = _filter(compiled, k, "optimal_decay", penalty=1e8)
        stiff.set_input_bounds(u_lo, u_hi)
        r_fixed = fixed.solve(u_nom, h, hn, g, active, gamma_nom)
        r_stiff = stiff.solve(u_nom, h, hn, g, active, gamma_nom)
        if not r_fixed.infeasible:
            # gamma may move by O(multiplier * h / penalty) and osqp stops at eps 1e-5.
            np.testing.assert_allclose(r_stiff.u, r_fixed.u, atol=2e-3)
            assert r_stiff.gamma[0] == pytest.approx(gamma_nom[0], abs=1e-3)
            agreements += 1
        free = _filter(compiled, k, "optimal_decay", penalty=0.0)
        free.set_input_bounds(u_lo, u_hi)
        at_max = _filter(compiled, k, "fixed")
        at_max.set_input_bounds(u_lo, u_hi)
        feasible_somewhere = not at_max.solve(u_nom, h, hn, g, active, np.array([hi])).infeasible
        r_free = free.solve(u_nom, h, hn, g, active, gamma_nom)
        if feasible_somewhere:
            assert not r_free.infeasible
            assert lo - 1e-6 <= r_free.gamma[0] <= hi + 1e-6
            rescued += r_fixed.infeasible
    assert agreements > 60
    assert rescued > 0  # some states where the nominal gamma fails but OD-CBF finds one


def test_batched_projection_is_exact_against_osqp():
    """The others' exact enumeration solver equals osqp on random 2-input projection QPs."""
    rng = np.random.default_rng(11)
    n, m = 200, 5
    u0 = rng.uniform(-6, 6, (n, 2))
    g = rng.normal(size=(n, m, 2))
    b = rng.uniform(-4, 1, (n, m))
    used = np.ones((n, m))
    used[:, -1] = 0.0  # an unused row
    lo, hi = np.full((n, 2), -4.0), np.full((n, 2), 4.0)
    project = NativeFunction(build_projection(2, m))
    u, feasible = project.batch(u0, g.reshape(n, 2 * m), b, used, lo, hi)
    feasible = feasible[:, 0] > 0.5
    for i in range(n):
        f = SafetyFilter(
            2,
            np.zeros(m, int),
            1,
            mode="fixed",
            gamma_range=(0.01, 1.0),
            decay_penalty=0.0,
            slack_penalty=1e4,
            policy="slack",
            eps_abs=1e-8,
            eps_rel=1e-8,
            max_iter=100000,
        )
        f.set_input_bounds(lo[i], hi[i])
        active = used[i] > 0
        # Encode rows g u >= b as barrier rows with gamma = 1, h = 0: grad u >= b - offset.
        res = f.solve(
            u0[i],
            np.zeros(m),
            np.where(active, -b[i], 0.0) + g[i] @ np.clip(u0[i], lo[i], hi[i]),
            g[i],
            active,
            np.array([1.0]),
        )
        if feasible[i]:
            assert not res.infeasible
            np.testing.assert_allclose(u[i], res.u, atol=1e-4)
        else:
            assert res.infeasible


def test_env_filter_diagnostics_and_infeasibility_policy():
    compiled = _nav(
        "safety.class_k.gamma=fixed", "safety.class_k.value=0.2", "safety.infeasible.policy=brake"
    )
    env = NavigationEnv(compiled)
    env.reset(seed=4, options={"n_agents": 7})
    for _ in range(20):
        _, _, term, trunc, info = env.step(np.zeros(0, dtype=np.float32))
        solved = ("solved", "solved inaccurate", NOMINAL_SAFE, EXACT)
        assert info["qp_status"] in solved or info["fallback"]
        assert info["h"].shape == (6,) and info["slack"].shape == (6,)
        assert np.all(info["gamma"] == 0.2)
        if info["qp_infeasible"]:
            assert info["fallback"] == info["qp_infeasible"]
        if term or trunc:
            break


def test_lq_mpc_equals_the_condensed_least_squares_solution():
    """The Riccati recursion gives the same first input as solving the stacked problem."""
    from asrl_cli.behaviours.mpc import build_lq_mpc

    compiled = _nav()
    model = compiled.model
    horizon = 6
    mpc = NativeFunction(build_lq_mpc(model, horizon))
    theta = model.param_defaults
    rng = np.random.default_rng(0)
    q = np.array([10.0, 10.0, 1.0, 1.0])
    r = 0.02
    for _ in range(5):
        x0 = np.concatenate([rng.uniform(0, 30, 2), rng.uniform(-4, 4, 2)])
        goal = np.concatenate([rng.uniform(0, 30, 2), [0.0, 0.0]])
        u_riccati = mpc.batch(x0, goal, theta, q, np.array([r]))[0][0]
        # Oracle: linearise numerically at (x0, 0) and solve the stacked least squares.
        eps = 1e-6
        f0 = model.step_batch(x0[None], np.zeros((1, 2)), theta[None])[0]
        a = np.column_stack(
            [
                (model.step_batch((x0 + eps * e)[None], np.zeros((1, 2)), theta[None])[0] - f0)
                / eps
                for e in np.eye(4)
            ]
        )
        b = np.column_stack(
            [
                (model.step_batch(x0[None], (eps * e)[None], theta[None])[0] - f0) / eps
                for e in np.eye(2)
            ]
        )
        c = f0 - a @ x0
        rows, rhs = [], []
        for k in range(1, horizon + 1):  # x_k = A^k x0 + sum_j A^(k-1-j) (B u_j + c)
            m_k = np.zeros((4, 2 * horizon))
            free = np.linalg.matrix_power(a, k) @ x0
            for j in range(k):
                ak = np.linalg.matrix_power(a, k - 1 - j)
                m_k[:, 2 * j : 2 * j + 2] = ak @ b
                free = free + ak @ c
            rows.append(np.sqrt(q)[:, None] * m_k)
            rhs.append(np.sqrt(q) * (goal - free))
        rows.append(np.sqrt(r) * np.eye(2 * horizon))
        rhs.append(np.zeros(2 * horizon))
        u_ls = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0][:2]
        np.testing.assert_allclose(u_riccati, u_ls, rtol=1e-4, atol=1e-4)


def test_racing_opponent_barrier_stays_nonnegative_where_feasible():
    """The racing opponent barrier (not affine in (a, beta)): with SQP refinement, against an
    opponent that drives straight as predicted, h >= 0 on every step whose final rows meet the
    CBF condition exactly (>= 2000 steps)."""
    compiled = compile_file("racing_2opp")
    model = compiled.filter_model
    b = next(b for b in compiled.ego_plan.barriers if b.name == "opponent")
    assert not b.affine_in_u
    theta = model.param_defaults
    _, _, u_lo, u_hi = model.bounds(theta)
    filt = SafetyFilter(
        2,
        np.zeros(1, int),
        1,
        mode="fixed",
        gamma_range=(0.01, 1.0),
        decay_penalty=0.0,
        slack_penalty=100.0,
        policy="slack",
    )
    filt.set_input_bounds(u_lo, u_hi)
    rng = np.random.default_rng(5)
    checked = 0
    while checked < 2000:
        ego = np.array([0.0, 0.0, 0.0, rng.uniform(2, 7), 0.0, 0.0])
        opp = np.array(
            [
                rng.uniform(2, 6),
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.3, 0.3),
                rng.uniform(0, 3),
                0.0,
                0.0,
            ]
        )
        tb = b.param_defaults
        if b.values_batch(ego, opp, tb)[0] < 0:
            continue
        gamma = np.array([rng.uniform(0.05, 1.0)])
        for _ in range(30):

            def rows_at(u, ego=ego, opp=opp, tb=tb):
                h, hn, g = b.rows_batch(ego, u, opp, tb, theta, theta)
                return h, hn, g, np.ones(1, bool)

            u_nom = np.array([9.0, 0.0])  # full throttle into the car ahead
            res = filt.solve_sqp(u_nom, rows_at, gamma, iterations=8)
            h, h_exact, _, _ = rows_at(res.u)
            ego = model.step_batch(ego[None], res.u[None], theta[None])[0]
            opp = model.step_batch(opp[None], np.zeros((1, 2)), theta[None])[0]
            h_new = b.values_batch(ego, opp, tb)[0]
            np.testing.assert_allclose(h_new, h_exact[0], atol=1e-9)  # prediction is exact
            if not res.infeasible and h_exact[0] >= (1 - gamma[0]) * h[0] - 1e-6:
                assert h_new >= -1e-6
                checked += 1
            if h_new < 0:
                break


@pytest.mark.parametrize("mode", ["fixed", "optimal_decay"])
def test_nominal_safe_shortcut_equals_the_qp_optimum(mode):
    """solve_sqp returns clip(u_nom) without osqp exactly when that input meets every row, and
    the QP solved anyway lands on the same input; otherwise it solves."""
    rng = np.random.default_rng(5)
    m, skipped, solved = 4, 0, 0
    lo, hi = np.array([-2.0, -1.0]), np.array([2.0, 1.0])
    for _ in range(150):
        f = SafetyFilter(
            2,
            np.zeros(m, int),
            1,
            mode=mode,
            gamma_range=(0.01, 1.0),
            decay_penalty=10.0,
            slack_penalty=1e4,
            policy="slack",
            eps_abs=1e-8,
            eps_rel=1e-8,
            max_iter=100000,
        )
        f.set_input_bounds(lo, hi)
        u_nom = rng.uniform(-3, 3, 2)
        g, h = rng.normal(size=(m, 2)), rng.uniform(0.0, 1.0, m)
        active = rng.uniform(size=m) < 0.8
        u_ref = np.clip(u_nom, lo, hi)
        offset = rng.uniform(-1.0, 4.0, m)
        rows = (h, offset + g @ u_ref, g, active)  # affine rows: h_next(u) = offset + g u
        gamma = np.array([0.3])
        res = f.solve_sqp(u_nom, lambda u, r=rows: r, gamma, iterations=0)
        qp = f.solve(u_nom, *rows, gamma)
        meets = np.all((rows[1] >= 0.7 * h) | ~active)
        assert (res.status == NOMINAL_SAFE) == meets
        if meets:
            skipped += 1
            np.testing.assert_array_equal(res.u, u_ref)
            np.testing.assert_allclose(qp.u, u_ref, atol=1e-5)
            assert not res.infeasible and res.slack.max() == 0.0
        else:
            solved += 1
            np.testing.assert_allclose(res.u, qp.u, atol=1e-6)
    assert skipped > 20 and solved > 20


def test_exact_small_qp_path_equals_osqp():
    """With 2 inputs a feasible filter QP is solved by enumeration; osqp on the same problem
    (weights included) finds the same input, and infeasible problems still go to osqp."""
    rng = np.random.default_rng(8)
    m, exact_solves, osqp_solves = 4, 0, 0
    lo, hi = np.array([-3.0, -0.5]), np.array([3.0, 0.5])
    make = lambda: SafetyFilter(  # noqa: E731
        2,
        np.zeros(m, int),
        1,
        mode="fixed",
        gamma_range=(0.01, 1.0),
        decay_penalty=0.0,
        slack_penalty=1e4,
        policy="slack",
        input_weights=np.array([1.0, 4.0]),
        eps_abs=1e-8,
        eps_rel=1e-8,
        max_iter=100000,
    )
    for _ in range(200):
        fast, ref = make(), make()
        ref._exact = None
        for f in (fast, ref):
            f.set_input_bounds(lo, hi)
        u_nom = rng.uniform(-4, 4, 2)
        g, h = rng.normal(size=(m, 2)), rng.uniform(0.0, 1.0, m)
        active = rng.uniform(size=m) < 0.8
        h_next = rng.uniform(-2.0, 1.0, m) + g @ np.clip(u_nom, lo, hi)
        gamma = np.array([0.4])
        got, want = (
            fast.solve(u_nom, h, h_next, g, active, gamma),
            ref.solve(u_nom, h, h_next, g, active, gamma),
        )
        if got.status == EXACT:
            if want.status != "solved":
                continue  # osqp stopped early (max_iter) where the enumeration is exact
            exact_solves += 1
            assert not want.infeasible
            np.testing.assert_allclose(got.u, want.u, atol=1e-5)
        else:
            osqp_solves += 1
            assert want.infeasible and got.infeasible
            np.testing.assert_allclose(got.u, want.u, atol=1e-9)
    assert exact_solves > 30 and osqp_solves > 10


def _small_filter(rows: int, **settings) -> SafetyFilter:
    """A 2-input filter, one gamma group, fixed gamma and a cheap slack unless overridden."""
    base = {
        "mode": "fixed",
        "gamma_range": (0.01, 1.0),
        "decay_penalty": 0.0,
        "slack_penalty": 100.0,
        "policy": "slack",
    }
    return SafetyFilter(2, np.zeros(rows, int), 1, **(base | settings))


RACING_LO, RACING_HI = np.array([-9.51, -0.22]), np.array([9.51, 0.22])  # a, beta


def _racing_qps(rng, m: int, n: int, h_next_high: float):
    """Random barrier rows shaped like the racing ones: h_next moves ~0.02 per m/s^2 of a
    and ~1 per rad of beta. Yields (u_nom, h, h_next, grad, active)."""
    lo, hi = RACING_LO, RACING_HI
    for _ in range(n):
        u_nom = rng.uniform(lo * 1.2, hi * 1.2)
        g = np.column_stack([rng.normal(0, 0.02, m), rng.normal(0, 1.0, m)])
        h, active = rng.uniform(0, 1, m), np.ones(m, bool)
        h_next = rng.uniform(-0.3, h_next_high, m) + g @ np.clip(u_nom, lo, hi)
        yield u_nom, h, h_next, g, active


@pytest.mark.parametrize("mode", ["fixed", "optimal_decay"])
def test_slacks_are_only_used_where_no_input_meets_the_rows(mode):
    """On racing-scaled QPs (a in +-9.51, beta in +-0.22) with a cheap slack (100), osqp's
    answer to a problem some input satisfies has zero slack and, at fixed gamma, is the
    exact projection; a soft solve would trade violations for input cost here."""
    rng = np.random.default_rng(1)
    lo, hi, m = RACING_LO, RACING_HI, 4
    # OD-CBF's gamma pinned to its nominal by the penalty: the same feasible set
    exact, osqp_filter = (
        _small_filter(m, decay_penalty=1e8),
        _small_filter(m, mode=mode, decay_penalty=1e8),
    )
    osqp_filter._exact = None
    for f in (exact, osqp_filter):
        f.set_input_bounds(lo, hi)
    compared, relaxed = 0, 0
    for u_nom, h, h_next, g, active in _racing_qps(rng, m, 300, h_next_high=0.5):
        gamma = np.array([0.5])
        want = exact.solve(u_nom, h, h_next, g, active, gamma)
        if want.status != EXACT:
            continue  # no input meets every row: slacks are the point
        got = osqp_filter.solve(u_nom, h, h_next, g, active, gamma)
        if got.status != "solved":
            continue  # osqp gave up (max_iter) on an ill-posed draw
        compared += 1
        if got.infeasible:  # osqp's infeasibility test can fire on a sliver of a feasible set
            relaxed += 1
            continue
        assert got.slack.max() <= 1e-6
        assert np.all(np.abs(got.u - want.u) <= 1e-3 * (hi - lo)), (got.u, want.u)
    assert compared > 25 and relaxed <= 0.05 * compared  # one soft solve: 14 of 35


def test_an_early_stopped_osqp_iterate_is_kept_only_where_it_meets_the_rows():
    """With osqp cut short (max_iter 30), a hard solve that stopped early is used where its
    iterate meets every row, and such an input meets the CBF rows; others go to the slacks."""
    rng = np.random.default_rng(4)
    lo, hi, m = RACING_LO, RACING_HI, 4
    f = _small_filter(m, max_iter=30)
    f._exact = None
    f.set_input_bounds(lo, hi)
    kept = 0
    for u_nom, h, h_next, g, active in _racing_qps(rng, m, 300, h_next_high=1.0):
        gamma = np.array([0.5])
        res = f.solve(u_nom, h, h_next, g, active, gamma)
        if "iterate meets the rows" not in res.status:
            continue
        kept += 1
        assert not res.infeasible and res.slack.max() == 0.0
        offset = h_next - g @ np.clip(u_nom, lo, hi)
        margin = (offset + g @ res.u - 0.5 * h) / np.linalg.norm(g, axis=1)
        assert margin.min() >= -10 * f.slack_tol
        assert np.all((res.u >= lo) & (res.u <= hi))
    assert kept > 10
