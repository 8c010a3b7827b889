"""scenarios/navigation_authors_qp.yaml builds the authors' ego CBF-QP (issue 14, part 2).

The authors' QP, as restated in the reference notes (2.1, 2.6), written out here in numpy:

    pd = p - p_j, vd = v - v_j, c = pd + vd dt
    h_j      = pd.vd / |pd| + sqrt(a_brake max(|pd| - D_s, 0))
    h_next_j = c.vd / |c| + sqrt(a_brake max(|c| - D_s, 0)) + (c dt / |c|) . u
    rows     h_next_j(u) - (1 - gamma) h_j + s >= 0,  s >= 0 (one shared slack)
             B_v u + A_v x0 in [-v_max, v_max]^2 (err model: v - kd v*v dt, (ka |v| + 1) dt)
             u in [-a_max, a_max]^2
    minimise 1/2 |B_v u + A_v x0 - v_nom,1|^2 + 1/2 1e9 s^2

On states recorded from the variant's own episodes, the filter's barrier rows equal these to
1e-12, its velocity constraints (each affine in one input, so folded into that step's input
bounds) equal the velocity rows intersected with the input box to 1e-12, and its input equals
the exact optimum of this QP (by active-set enumeration) wherever that optimum needs no slack.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController, episode_seeds
from asrl_cli.safety.filter import NOMINAL_SAFE

DT, D_S, A_BRAKE, A_MAX, V_MAX = 0.1, 5.0, 6.4, 8.0, 6.0
KD_ERR, KA_ERR = 0.04, 0.1  # the authors' CBF model (notes 2.1)
KD, KA = 0.06, 0.08  # the true model; ours drags kd v|v|
SLACK_WEIGHT = 1e9


def authors_rows(x0, others, gamma):
    """(G, r) with rows G [u; s] >= r: barrier rows, velocity rows, input box, s >= 0."""
    p, v = x0[:2], x0[2:]
    rows, rhs = [], []
    for xj in others:
        pd, vd = p - xj[:2], v - xj[2:]
        c = pd + vd * DT
        h = pd @ vd / np.linalg.norm(pd) + np.sqrt(A_BRAKE * max(np.linalg.norm(pd) - D_S, 0))
        h0 = c @ vd / np.linalg.norm(c) + np.sqrt(A_BRAKE * max(np.linalg.norm(c) - D_S, 0))
        rows.append([*(c * DT / np.linalg.norm(c)), 1.0])
        rhs.append((1 - gamma) * h - h0)
    a_v = v - KD_ERR * v * v * DT
    b_v = (KA_ERR * np.linalg.norm(v) + 1) * DT
    for i in range(2):
        e = np.eye(2)[i]
        rows += [[*(b_v * e), 0.0], [*(-b_v * e), 0.0]]  # velocity rows
        rhs += [-V_MAX - a_v[i], -V_MAX + a_v[i]]
        rows += [[*e, 0.0], [*(-e), 0.0]]  # input box
        rhs += [-A_MAX, -A_MAX]
    rows.append([0.0, 0.0, 1.0])
    rhs.append(0.0)
    return np.array(rows), np.array(rhs), a_v, b_v


def solve_exactly(p_diag, q, g, r):
    """min 1/2 z' diag(p) z + q' z  s.t.  G z >= r, by enumerating active sets (strictly
    convex: the first point meeting the KKT conditions is the optimum)."""
    n, m = len(q), len(r)
    for k in range(n + 1):
        for act in combinations(range(m), k):
            ga = g[list(act)]
            kkt = np.block([[np.diag(p_diag), -ga.T], [ga, np.zeros((k, k))]])
            if np.linalg.matrix_rank(kkt) < n + k:
                continue
            sol = np.linalg.solve(kkt, np.concatenate([-q, r[list(act)]]))
            z, lam = sol[:n], sol[n:]
            if np.all(g @ z >= r - 1e-9) and np.all(lam >= -1e-9):
                return z
    raise AssertionError("no KKT point")


def _record(episodes: int = 6):
    """Every ego filter call of a few seeded episodes: state, rows at the linearisation point,
    the QP's target input, the MPC input, the result."""
    over = ["safety.class_k.gamma=fixed", "safety.class_k.value=0.3", "world.n_agents=7"]
    env = env_from_compiled(compile_file("navigation_authors_qp", over))
    inner, controller = env.unwrapped, BuiltinController(env)
    calls = []
    solve_sqp = inner.filter.solve_sqp

    def recording(target, rows_at, gamma, iterations, fallback=None, box=None, **kw):
        ep_lo, ep_hi = inner.filter._episode_box  # the filter intersects the two
        lo, hi = np.maximum(box[0], ep_lo), np.minimum(box[1], ep_hi)
        u_lin = np.clip(target, lo, hi)
        rows = [np.array(a, copy=True) for a in rows_at(u_lin)]
        res = solve_sqp(target, rows_at, gamma, iterations, fallback=fallback, box=box, **kw)
        ep = inner.ep
        calls.append((ep.x.copy(), u_lin, rows, (lo, hi), inner.work.u_nom0.copy(), res, gamma[0]))
        return res

    inner.filter.solve_sqp = recording
    for seed in episode_seeds(3, episodes):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, term, trunc, _ = env.step(controller.act(obs))
            done = term or trunc
    return inner, calls


def test_rows_and_solution_equal_the_authors_qp():
    inner, calls = _record()
    n_barrier = inner.filter.n_barrier
    compared = solved_same = binding = 0
    for x, u_lin, (h, h_next, grad, active), (lo, hi), u_mpc, res, gamma in calls:
        n = len(x)
        g, r, a_v, b_v = authors_rows(x[0], x[1:], gamma)
        # Barrier rows: ours are h, h_next(u_lin) and grad; the row is
        # grad u >= (1 - gamma) h - (h_next(u_lin) - grad u_lin).
        ours = slice(0, n - 1)
        np.testing.assert_allclose(grad[ours], g[: n - 1, :2], rtol=0, atol=1e-12)
        ours_rhs = (1 - gamma) * h[ours] - (h_next[ours] - grad[ours] @ u_lin)
        np.testing.assert_allclose(ours_rhs, r[: n - 1], rtol=0, atol=1e-12)
        assert active[ours].all() and not active[n - 1 :].any()
        assert len(h) == n_barrier  # the velocity constraints are input bounds, not rows
        # Velocity rows within the input box: u_i in [(-v_max - A_v x0) / b, (v_max - ...) / b].
        np.testing.assert_allclose(lo, np.maximum(-A_MAX, (-V_MAX - a_v) / b_v), atol=1e-12)
        np.testing.assert_allclose(hi, np.minimum(A_MAX, (V_MAX - a_v) / b_v), atol=1e-12)
        compared += 1
        # The solution: the authors' objective tracks the MPC's predicted next velocity.
        v = x[0, 2:]
        v_nom = v - KD * v * np.abs(v) * DT + (KA * np.linalg.norm(v) + 1) * u_mpc * DT
        # In w = (u, sqrt(1e9) s) the curvature is b_v^2 on u and 1 on the scaled slack.
        scale = np.array([1.0, 1.0, 1 / np.sqrt(SLACK_WEIGHT)])
        p_diag = np.array([b_v**2, b_v**2, 1.0])
        q = np.array([*(b_v * (a_v - v_nom)), 0.0])
        z = solve_exactly(p_diag, q, g * scale, r) * scale
        if z[2] < 1e-7 and not res.infeasible:
            # Their slack at 1e9 gives a violation of order multiplier / 1e9: u within 1e-6.
            np.testing.assert_allclose(res.u, z[:2], atol=1e-6)
            solved_same += 1
            binding += res.status != NOMINAL_SAFE
    assert compared >= 200
    assert solved_same >= 0.95 * compared
    assert binding >= 50  # steps where some row changed the input


def test_prediction_model_mistakes_are_positioned_errors():
    import pytest

    from asrl_cli.scenario.errors import ScenarioError

    cases = [
        (["agents.ego.safety.barrier_model.kz=0"], "barrier_model.kz: 'kz' is not a param"),
        (["agents.ego.safety.filter_dynamics=unicycle"], "the filter's model needs the agent's"),
        (
            ["agents.ego.safety.filter_dynamics=nowhere"],
            "filter_dynamics.model: unknown model 'nowhere'",
        ),
    ]
    for overrides, message in cases:
        with pytest.raises(ScenarioError) as err:
            compile_file("navigation", overrides)
        assert message in str(err.value)
    with pytest.raises(ScenarioError) as err:
        compile_file("racing_2opp", ["agents.ego.safety.objective=predicted_state"])
    assert "objective: racing planners predict no next state" in str(err.value)
