"""Linear MPC towards a target state, built symbolically from the scenario's casadi model.

Each agent's model is linearised at its current state (A, B and an offset c, frozen over the
horizon, as the authors' MPC freezes A, B at the current velocity), and the finite-horizon cost
    sum_{k=1..N} (x_k - x_goal)' Q (x_k - x_goal) + sum_{k=0..N-1} u_k' R u_k
is minimised exactly by a backward Riccati recursion with the affine term. The whole
computation is one casadi Function (compiled to C once), evaluated for all agents in one call.
It drops the authors' state and input constraints from the problem; the first input is then
saturated at the bounds. The result is a nominal, potentially unsafe action — what the safety
filter is there to correct.
"""

from __future__ import annotations

import casadi as ca

from asrl_cli.model.dynamics import CompiledModel


def build_lq_mpc(model: CompiledModel, horizon: int) -> ca.Function:
    """(x0, x_goal, theta, q_diag, r) -> u0 for one agent; batch it with NativeFunction.

    :param model: the compiled dynamics (its step function is linearised symbolically).
    :param horizon: N, the number of predicted steps.
    """
    nx, nu = model.nx, model.nu
    x0 = ca.SX.sym("x0", nx)
    goal = ca.SX.sym("goal", nx)
    theta = ca.SX.sym("theta", len(model.param_names))
    q_diag = ca.SX.sym("q", nx)
    r = ca.SX.sym("r")
    u_lin = ca.SX.sym("u_lin", nu)
    step = model.step_fn(x0, u_lin, theta)
    u_zero = ca.SX.zeros(nu)
    x_next = ca.substitute(step, u_lin, u_zero)
    a = ca.substitute(ca.jacobian(step, x0), u_lin, u_zero)
    b = ca.substitute(ca.jacobian(step, u_lin), u_lin, u_zero)
    c = x_next - a @ x0  # x+ = A x + B u + c around (x0, u = 0)
    q = ca.diag(q_diag)
    rr = r * ca.SX.eye(nu)
    # Value V_k(x) = x' P x + 2 p' x; at the end, the stage cost of x_N.
    p_mat, p_vec = q, -q @ goal
    for _ in range(horizon - 1):
        s = rr + b.T @ p_mat @ b
        w = p_mat @ c + p_vec  # gradient of V_{k+1} at the affine offset
        k_fb = ca.solve(s, b.T @ p_mat @ a)
        # Closed-loop update; the k_ff terms of the linear part cancel (K' S k = A' P B k).
        p_vec = -q @ goal + (a - b @ k_fb).T @ w
        p_mat = q + a.T @ p_mat @ (a - b @ k_fb)
    s = rr + b.T @ p_mat @ b
    u0 = -ca.solve(s, b.T @ (p_mat @ (a @ x0 + c) + p_vec))
    return ca.Function(
        "lq_mpc", [x0, goal, theta, q_diag, r], [u0], ["x0", "goal", "theta", "q", "r"], ["u0"]
    )
