"""The constrained linear MPC of the authors' navigation robots (notes 2.5), as an option.

`nominal: {constrained: true}`: the same model, linearisation and cost as mpc.py's Riccati
MPC, but with the model's input bounds on every planned input and its state bounds on every
predicted state, so the first input is planned within them instead of saturated afterwards.
The horizon is condensed (states eliminated): with U = [u_0 .. u_{N-1}],

    X = [x_1 .. x_N] = Phi x0 + Gamma U + C              (x+ = A x + B u + c around (x0, 0))
    min  U' (Gamma' Q Gamma + R) U + 2 (Phi x0 + C - X_goal)' Q Gamma U
    s.t. u_lo <= U <= u_hi,   x_lo <= Phi x0 + Gamma U + C <= x_hi

One casadi Function (compiled to C) builds every robot's QP data in one call; each robot has
its own osqp problem, set up once per episode and updated in place each step. The authors'
MPC also bounds positions to [-20, 100] m, a box no episode reaches; here only the model's
bounds apply. Where osqp does not solve a QP, the robot uses the unconstrained first input
saturated (the authors' robot applies u = 0 and skips its safety filter, notes 2.5).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from asrl_cli.model.dynamics import CompiledModel
from asrl_cli.model.native import NativeFunction

OSQP_INFTY = 1e30
SOLVED = {osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE}


def build_condensed_mpc(model: CompiledModel, horizon: int) -> ca.Function:
    """(x0, x_goal, theta, q_diag, r) -> (H (triu, column-major), f, Gamma, offset, x1_free):
    the QP min 1/2 U' H U + f' U with the predicted states Gamma U + offset (x_1 .. x_N
    stacked), and x1_free = the part of x_1 that does not depend on U."""
    nx, nu, n = model.nx, model.nu, horizon
    x0 = ca.SX.sym("x0", nx)
    goal = ca.SX.sym("goal", nx)
    theta = ca.SX.sym("theta", len(model.param_names))
    q_diag = ca.SX.sym("q", nx)
    r = ca.SX.sym("r")
    u_lin = ca.SX.sym("u_lin", nu)
    step = model.step_fn(x0, u_lin, theta)
    zero = ca.SX.zeros(nu)
    a = ca.substitute(ca.jacobian(step, x0), u_lin, zero)
    b = ca.substitute(ca.jacobian(step, u_lin), u_lin, zero)
    c = ca.substitute(step, u_lin, zero) - a @ x0
    # Row block k holds x_{k+1}: its block j <= k is A^(k-j) B, built from the block above.
    blocks = [[None] * n for _ in range(n)]
    offset, x_free = [], x0
    for k in range(n):
        x_free = a @ x_free + c
        offset.append(x_free)
        for j in range(n):
            if j < k:
                blocks[k][j] = a @ blocks[k - 1][j]
            else:
                blocks[k][j] = b if j == k else ca.SX.zeros(nx, nu)
    gamma = ca.vertcat(*[ca.horzcat(*row) for row in blocks])
    offset = ca.vertcat(*offset)
    q_bar = ca.diag(ca.repmat(q_diag, n, 1))
    h = 2 * (gamma.T @ q_bar @ gamma + r * ca.SX.eye(nu * n))
    f = 2 * gamma.T @ q_bar @ (offset - ca.repmat(goal, n, 1))
    h_triu = ca.vertcat(*[h[: j + 1, j] for j in range(nu * n)])  # osqp's P: upper triangle
    return ca.Function(
        "condensed_mpc",
        [x0, goal, theta, q_diag, r],
        [h_triu, f, ca.vec(gamma), offset, offset[:nx]],
        ["x0", "goal", "theta", "q", "r"],
        ["h_triu", "f", "gamma", "offset", "x1_free"],
    )


class ConstrainedMpc:
    """One robot role's constrained MPC: compiled QP data for all its robots, one osqp each."""

    def __init__(self, model: CompiledModel, horizon: int):
        self.model, self.horizon = model, horizon
        self.fn = NativeFunction(build_condensed_mpc(model, horizon))
        self.n_u, self.n_x = model.nu * horizon, model.nx * horizon
        self.solvers: list[osqp.OSQP] = []

    def reset(self, x_lo: np.ndarray, x_hi: np.ndarray, u_lo: np.ndarray, u_hi: np.ndarray):
        """Forget the last episode's problems; bounds per robot (rows of x_lo, ...). Each
        robot's osqp is set up at its first solve, so its scaling sees real data."""
        self.lower = np.hstack([np.tile(x_lo, self.horizon), np.tile(u_lo, self.horizon)])
        self.upper = np.hstack([np.tile(x_hi, self.horizon), np.tile(u_hi, self.horizon)])
        np.clip(self.lower, -OSQP_INFTY, OSQP_INFTY, out=self.lower)
        np.clip(self.upper, -OSQP_INFTY, OSQP_INFTY, out=self.upper)
        self._eye = np.eye(self.n_u)
        self.u_lo, self.u_hi = np.asarray(u_lo, float), np.asarray(u_hi, float)
        self.solvers = [None] * len(x_lo)

    def _setup(self, p_triu, q, a_dense, lower, upper) -> osqp.OSQP:
        n_u = self.n_u
        rows, cols = np.triu_indices(n_u)
        order = np.lexsort((rows, cols))  # column by column: casadi's order of h_triu
        p = sp.csc_matrix((p_triu, (rows[order], cols[order])), shape=(n_u, n_u))
        a = sp.csc_matrix(np.ones_like(a_dense))  # every entry stored: the values change
        a.data[:] = a_dense.ravel(order="F")
        solver = osqp.OSQP()
        # No polishing: osqp prints a line whenever it finds nothing to polish (no bound
        # active, most steps); eps 1e-6 is far below the authors' osqp defaults (1e-3).
        solver.setup(
            p, q, a, lower, upper, verbose=False, warm_starting=True, polishing=False,
            eps_abs=1e-6, eps_rel=1e-6, max_iter=4000,
        )  # fmt: skip
        return solver

    def solve(self, x, goal, theta, q, r, fallback: np.ndarray, out: np.ndarray):
        """First inputs of every robot into `out` (rows); `fallback` rows where osqp fails.
        Returns the predicted next states x_1 (rows), from the applied first inputs."""
        h, f, gamma, offset, x1_free = self.fn.batch(x, goal, theta, q, r)
        nu, n_u, n_x = self.model.nu, self.n_u, self.n_x
        x1 = np.empty_like(x)
        for i, solver in enumerate(self.solvers):
            g = gamma[i].reshape(n_u, n_x).T  # casadi's column-major Gamma
            a_dense = np.vstack([g, self._eye])
            shift = np.concatenate([offset[i], np.zeros(n_u)])
            lower, upper = self.lower[i] - shift, self.upper[i] - shift
            if solver is None:
                solver = self.solvers[i] = self._setup(h[i], f[i], a_dense, lower, upper)
            else:
                solver.update(Px=h[i], q=f[i], Ax=a_dense.ravel(order="F"), l=lower, u=upper)
            res = solver.solve(raise_error=False)
            ok = res.info.status_val in SOLVED and np.isfinite(res.x).all()
            # ADMM meets the bounds to its tolerance: the input box is held exactly
            out[i] = np.clip(res.x[:nu], self.u_lo[i], self.u_hi[i]) if ok else fallback[i]
            x1[i] = x1_free[i] + g[: self.model.nx, :nu] @ out[i]
        return x1
