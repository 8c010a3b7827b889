"""Linear MPC towards a target state, solved for many agents at once in closed form.

Each agent's model is linearised at its current state (A, B and an offset c, frozen over the
horizon, as the authors' MPC freezes A, B at the current velocity), and the finite-horizon cost
    sum_{k=1..N} (x_k - x_goal)' Q (x_k - x_goal) + sum_{k=0..N-1} u_k' R u_k
is minimised over the stacked inputs U by one batched linear solve. The input bounds are then
applied by saturation. This drops the authors' state and input constraints from the QP (the
robots' QPs are tiny and this form is exact for the unconstrained problem); the result is a
nominal, potentially unsafe action, which is what the safety filter is there to correct.
"""

from __future__ import annotations

import numpy as np


def lq_mpc_first_input(
    x0: np.ndarray,
    x_lin_next: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    x_goal: np.ndarray,
    q_diag: np.ndarray,
    r: float,
    horizon: int,
) -> np.ndarray:
    """First input of the unconstrained LQ-MPC for n agents.

    :param x0: current states (n, nx).
    :param x_lin_next: model step at (x0, u=0), (n, nx): fixes the affine offset c.
    :param a: state jacobians (n, nx, nx). :param b: input jacobians (n, nx, nu).
    :param x_goal: target states (n, nx). :param q_diag: diagonal of Q (nx,).
    :param r: input weight (R = r I). :param horizon: N.
    :return: u_0 for every agent, (n, nu), before saturation.
    """
    n, nx = x0.shape
    nu = b.shape[2]
    c = x_lin_next - np.einsum("nij,nj->ni", a, x0)  # x+ = A x + B u + c around u = 0
    # Powers A^k and free response x_k = A^k x0 + sum_{i<k} A^i c.
    a_pow = np.empty((horizon + 1, n, nx, nx))
    a_pow[0] = np.eye(nx)
    for k in range(1, horizon + 1):
        a_pow[k] = a_pow[k - 1] @ a
    free = np.empty((horizon, n, nx))
    x, drift = x0, np.zeros_like(x0)
    for k in range(horizon):
        drift = np.einsum("nij,nj->ni", a, drift) + c
        free[k] = np.einsum("nij,nj->ni", a_pow[k + 1], x0) + drift
        x = free[k]
    # Gamma[k, j] = A^(k-j) B for j <= k: effect of u_j on x_{k+1}.
    ab = np.einsum("knij,njm->knim", a_pow[:horizon], b)  # (N, n, nx, nu)
    k_idx, j_idx = np.meshgrid(np.arange(horizon), np.arange(horizon), indexing="ij")
    lag = np.clip(k_idx - j_idx, 0, None)
    blocks = ab[lag] * (k_idx >= j_idx)[:, :, None, None, None]  # (N, N, n, nx, nu)
    gamma = blocks.transpose(2, 0, 3, 1, 4).reshape(n, horizon * nx, horizon * nu)
    q_bar = np.tile(q_diag, horizon)
    err = (free - x_goal[None]).transpose(1, 0, 2).reshape(n, horizon * nx)
    gq = gamma * q_bar[None, :, None]
    hess = np.einsum("nki,nkj->nij", gamma, gq) + r * np.eye(horizon * nu)
    grad = np.einsum("nki,nk->ni", gq, err)
    u = -np.linalg.solve(hess, grad[..., None])[..., 0]
    return u[:, :nu]
