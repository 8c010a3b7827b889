"""Exact projection QPs for many agents with one or two inputs, solved at once with numpy.

    minimise ||u - u0||^2  subject to  G u >= b,  lo <= u <= hi

In one or two dimensions the optimum is u0, or its projection on one constraint line, or the
intersection of two constraint lines: enumerating these candidates and keeping the closest
feasible one is exact, and it vectorises over agents. The other robots' CBF filters use this
(one osqp call per robot per step would cost more than the whole simulation); the ego's filter
is the osqp problem in `filter.py`, with slacks and diagnostics.
"""

from __future__ import annotations

import numpy as np

FEAS_TOL = 1e-9


def project_batch(
    u0: np.ndarray, g: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Solve the projection QP for n agents.

    :param u0: nominal inputs (n, nu), nu in {1, 2}.
    :param g: constraint rows (n, m, nu); :param b: right-hand sides (n, m), -inf for unused rows.
    :param lo: input lower bounds (n, nu); :param hi: upper bounds (n, nu).
    :return: (u (n, nu), feasible (n,) bool). Where no input satisfies every row, u minimises
        the largest row violation among the candidates, inside the bounds.
    """
    n, nu = u0.shape
    if nu not in (1, 2):
        raise ValueError(f"project_batch handles 1 or 2 inputs, got {nu}")
    eye = np.broadcast_to(np.eye(nu), (n, nu, nu))
    rows = np.concatenate([g, eye, -eye], axis=1)  # bounds as rows
    rhs = np.concatenate([b, lo, -hi], axis=1)
    m = rows.shape[1]
    used = np.isfinite(rhs)
    rhs_f = np.where(used, rhs, 0.0)
    norm2 = np.einsum("nmi,nmi->nm", rows, rows)
    cands = [u0[:, None, :]]
    # Projection of u0 onto each constraint line.
    viol = rhs_f - np.einsum("nmi,ni->nm", rows, u0)
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.where(used & (norm2 > 0), viol / norm2, np.nan)
    cands.append(u0[:, None, :] + step[..., None] * rows)
    if nu == 2:
        i, j = np.triu_indices(m, k=1)
        gi, gj = rows[:, i], rows[:, j]  # (n, p, 2)
        det = gi[..., 0] * gj[..., 1] - gi[..., 1] * gj[..., 0]
        bi, bj = rhs_f[:, i], rhs_f[:, j]
        ok = used[:, i] & used[:, j] & (np.abs(det) > 1e-12)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(ok, (bi * gj[..., 1] - bj * gi[..., 1]) / det, np.nan)
            y = np.where(ok, (gi[..., 0] * bj - gj[..., 0] * bi) / det, np.nan)
        cands.append(np.stack([x, y], axis=-1))
    cand = np.concatenate(cands, axis=1)  # (n, c, nu)
    finite = np.all(np.isfinite(cand), axis=-1)
    cand_safe = np.where(finite[..., None], cand, 0.0)
    slack = rhs_f[:, None, :] - np.einsum("nmi,nci->ncm", rows, cand_safe)  # > 0 is violation
    slack = np.where(used[:, None, :], slack, -np.inf)
    scale = 1.0 + np.abs(rhs_f)[:, None, :]
    feasible = finite & np.all(slack <= FEAS_TOL * scale, axis=-1)
    dist = np.sum((cand_safe - u0[:, None, :]) ** 2, axis=-1)
    best = np.argmin(np.where(feasible, dist, np.inf), axis=1)
    any_feasible = feasible.any(axis=1)
    u = cand_safe[np.arange(n), best]
    if not any_feasible.all():
        # Least-violation fallback: candidates clipped into the bounds, largest violation minimal.
        clipped = np.clip(cand_safe, lo[:, None, :], hi[:, None, :])
        worst = np.max(np.where(used[:, None, :], rhs_f[:, None, :]
                                - np.einsum("nmi,nci->ncm", rows, clipped), -np.inf), axis=-1)
        worst = np.where(finite, worst, np.inf)
        pick = np.argmin(worst, axis=1)
        u = np.where(any_feasible[:, None], u, clipped[np.arange(n), pick])
    return u, any_feasible
