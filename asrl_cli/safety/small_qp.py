"""Exact projection QPs for agents with one or two inputs, as one symbolic function.

    minimise ||u - u0||^2  subject to  G u >= b (rows where `used`),  lo <= u <= hi

In one or two dimensions the optimum is u0, or its projection on one constraint line, or the
intersection of two constraint lines: enumerating these candidates and keeping the closest
feasible one is exact. The enumeration is a fixed casadi graph, compiled to C once and run for
every reactive robot in one call (one osqp call per robot per step would cost more than the
whole simulation). The ego's filter is the osqp problem in `filter.py`, with slacks and
diagnostics; this one serves the other robots, as the authors' robots each run a CBF-QP.
Where no input satisfies every row, the result minimises the largest violation among the
candidates clipped into the bounds, and `feasible` is 0.
"""

from __future__ import annotations

from itertools import combinations

import casadi as ca

from asrl_cli.model.barriers import param_size, row_slots

FEAS_TOL = 1e-9
BIG = 1e30


def build_projection(n_inputs: int, n_rows: int) -> ca.Function:
    """(u0, G, b, used, lo, hi) -> (u, feasible).

    G is given flat and row by row (row i is G[i*n_inputs:(i+1)*n_inputs]), used is 1/0 per row.
    """
    u0 = ca.SX.sym("u0", n_inputs)
    g_in = ca.SX.sym("G", n_rows * n_inputs)
    b_in = ca.SX.sym("b", n_rows)
    used_in = ca.SX.sym("used", n_rows)
    lo, hi = ca.SX.sym("lo", n_inputs), ca.SX.sym("hi", n_inputs)
    u, feasible = projection(u0, ca.reshape(g_in, n_inputs, n_rows).T, b_in, used_in, lo, hi)
    return ca.Function(
        "project",
        [u0, g_in, b_in, used_in, lo, hi],
        [u, feasible],
        ["u0", "G", "b", "used", "lo", "hi"],
        ["u", "feasible"],
    )


def build_others_filter(
    barriers,
    model,
    n_neighbours: int,
    gamma: float,
    forms: dict | None = None,
    n_obstacles: int = 0,
) -> ca.Function:
    """One robot's whole CBF filter as one function: its barrier rows (pairwise ones against
    every neighbour slot, obstacle ones against every obstacle, single ones once; fixed gamma)
    and their exact projection. A barrier whose gamma group has a non-linear form in `forms`
    (group -> CompiledForm) uses h - alpha(h) for its rows' (1 - gamma) h.

    (x, u_nom, X_others, theta, Theta_others, params, used, lo, hi) -> (u, feasible), with
    X_others / Theta_others the neighbours' states / params row by row (n_neighbours of each,
    unused slots padded with any finite state and used = 0) and params the robot's barrier
    blocks, concatenated over `barriers` (`param_size`: obstacle barriers carry the obstacles)."""
    nx, nu, npar = model.nx, model.nu, len(model.param_names)
    x, u_nom = ca.SX.sym("x", nx), ca.SX.sym("u_nom", nu)
    xo = ca.SX.sym("X_others", n_neighbours * nx)
    theta, to = ca.SX.sym("theta", npar), ca.SX.sym("Theta_others", n_neighbours * npar)
    sizes = [param_size(b, n_obstacles) for b in barriers]
    params = ca.SX.sym("params", sum(sizes))
    used_in = ca.SX.sym("used", n_neighbours)
    lo, hi = ca.SX.sym("lo", nu), ca.SX.sym("hi", nu)
    others = (xo, to, nx, npar, n_neighbours)
    rows, rhs, used = [], [], []
    start = 0
    for b, size in zip(barriers, sizes, strict=True):
        pb = params[start : start + size]
        start += size
        form = (forms or {}).get(b.group)
        own, slots = row_slots(b, pb, x, theta, others, n_obstacles)
        for xo_j, to_j, j in slots:
            h, h_next, grad = b.row_fn(x, u_nom, xo_j, own, theta, to_j)
            rows.append(grad.T)
            kept = (1 - gamma) * h if form is None or form.linear else h - form.saturated(h, gamma)
            rhs.append(kept - h_next + ca.dot(grad, u_nom))
            used.append(ca.SX(1) if j is None else used_in[j])
    u, feasible = projection(u_nom, ca.vertcat(*rows), ca.vertcat(*rhs), ca.vertcat(*used), lo, hi)
    return ca.Function(
        "others_filter", [x, u_nom, xo, theta, to, params, used_in, lo, hi], [u, feasible]
    )


def projection(u0, g_rows, b_in, used_in, lo, hi) -> tuple[ca.SX, ca.SX]:
    """The enumeration graph: G u >= b where used, lo <= u <= hi; returns (u, feasible)."""
    n_inputs = u0.shape[0]
    if n_inputs not in (1, 2):
        raise ValueError(f"exact projection handles 1 or 2 inputs, got {n_inputs}")
    eye = ca.SX.eye(n_inputs)
    rows = ca.vertcat(g_rows, eye, -eye)
    rhs = ca.vertcat(b_in, lo, -hi)
    used = ca.vertcat(used_in, ca.SX.ones(2 * n_inputs))
    m = rows.shape[0]
    g = [rows[i, :].T for i in range(m)]

    candidates: list[tuple[ca.SX, ca.SX]] = [(u0, ca.SX(1))]  # (point, valid)
    for i in range(m):
        norm2 = ca.dot(g[i], g[i])
        safe = ca.if_else(norm2 > 1e-12, norm2, 1)
        point = u0 + (rhs[i] - ca.dot(g[i], u0)) / safe * g[i]
        candidates.append((point, used[i] * (norm2 > 1e-12)))
    if n_inputs == 2:
        for i, j in combinations(range(m), 2):
            det = g[i][0] * g[j][1] - g[i][1] * g[j][0]
            ok = used[i] * used[j] * (ca.fabs(det) > 1e-12)
            d = ca.if_else(ok, det, 1)
            x = (rhs[i] * g[j][1] - rhs[j] * g[i][1]) / d
            y = (g[i][0] * rhs[j] - g[j][0] * rhs[i]) / d
            candidates.append((ca.vertcat(x, y), ok))

    def worst_violation(point: ca.SX) -> ca.SX:
        v = [
            ca.if_else(
                used[r], rhs[r] - ca.dot(g[r], point) - FEAS_TOL * (1 + ca.fabs(rhs[r])), -BIG
            )
            for r in range(m)
        ]
        return ca.mmax(ca.vertcat(*v))

    best_u, best_score = u0, ca.SX(BIG)
    fb_u, fb_score = ca.fmin(ca.fmax(u0, lo), hi), ca.SX(BIG)
    for point, valid in candidates:
        feasible = valid * (worst_violation(point) <= 0)
        score = ca.if_else(feasible, ca.sumsqr(point - u0), BIG)
        better = score < best_score
        best_u = ca.if_else(better, point, best_u)
        best_score = ca.if_else(better, score, best_score)
        clipped = ca.fmin(ca.fmax(point, lo), hi)
        worst = ca.if_else(valid, worst_violation(clipped), BIG)
        less = worst < fb_score
        fb_u = ca.if_else(less, clipped, fb_u)
        fb_score = ca.if_else(less, worst, fb_score)
    any_feasible = best_score < BIG
    return ca.if_else(any_feasible, best_u, fb_u), any_feasible
