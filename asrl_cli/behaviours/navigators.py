"""Navigation's other robots as a behaviour: MPC to their goal, then their own CBF filter.

Each robot runs the linear MPC of `behaviours.mpc` (or the constrained one, with
`nominal.constrained`) towards its goal, saturated at its input bounds; the reactive ones (a
barrier of theirs and `active_if` true) then project that input with their own barriers at
their fixed gamma: the rows and the exact 2-D projection of every reactive robot in one
compiled call (`safety.small_qp`). The navigation env's view carries ``target`` (every robot's
MPC target state: goal position, zero velocity), ``barrier_params`` (per barrier, row 0 the
ego), ``reactive`` (which robots filter) and ``obstacles`` (the episode's, or None).
"""

from __future__ import annotations

import numpy as np

from asrl_cli.behaviours.constrained_mpc import ConstrainedMpc
from asrl_cli.behaviours.mpc import build_lq_mpc
from asrl_cli.behaviours.registry import AgentsView, Behaviour, BehaviourSetup
from asrl_cli.model.native import NativeFunction
from asrl_cli.safety.small_qp import build_others_filter


class MpcCbfNavigators(Behaviour):
    """MPC to the goal, filtered by the robot's own barriers (the paper's other robots)."""

    def __init__(self, setup: BehaviourSetup):
        super().__init__(setup)
        compiled, agent, model = setup.world["compiled"], setup.spec, setup.model
        self.plan = compiled.others_plan
        self.slots = compiled.max_agents - 1  # neighbour slots of each robot's filter
        self.n_obstacles = len(compiled.spec.world.obstacles)
        self._mpc = NativeFunction(build_lq_mpc(model, agent.nominal.horizon))
        # nominal.constrained: the bounds hold over the horizon (the Riccati input is its
        # fallback where osqp fails)
        self._constrained = (
            ConstrainedMpc(model, agent.nominal.horizon) if agent.nominal.constrained else None
        )
        self._weights = (compiled.state_weights["others"], np.array([agent.nominal.input_weight]))
        self._filter = (
            NativeFunction(
                build_others_filter(
                    self.plan.barriers,
                    model,
                    self.slots,
                    self.plan.gamma,
                    forms=compiled.forms,
                    n_obstacles=self.n_obstacles,
                )
            )
            if self.plan.barriers
            else None
        )

    def reset(self, seed, view: AgentsView) -> None:
        """Per-episode buffers: the compiled calls then see the same arrays every step."""
        n, rows, nu = view.n, view.driven, view.u_lo.shape[1]
        self._x, self._theta = view.x[rows], view.theta[rows]
        self._target = view.world["target"][rows]
        self._lo, self._hi = view.u_lo[rows], view.u_hi[rows]
        self._u = np.zeros((n - 1, nu))
        if self._constrained is not None:
            self._constrained.reset(view.x_lo[rows], view.x_hi[rows], self._lo, self._hi)
        owners = np.flatnonzero(view.world["reactive"])
        self._owners = owners
        self._own_rows = owners - rows.start  # rows of the reactive robots in self._u
        if owners.size == 0 or self._filter is None:
            return
        # Each reactive robot sees every other robot in a fixed number of neighbour slots;
        # unused slots point at a far-away dummy row with used = 0.
        m, nx = self.slots, view.x.shape[1]
        p = self.setup.model.role_slice("position")
        idx = np.full((owners.size, m), n, dtype=int)
        for r, i in enumerate(owners):
            nbrs = [j for j in range(n) if j != i]
            idx[r, : len(nbrs)] = nbrs
        self._nbr_idx = idx
        self._x_pad = np.zeros((n + 1, nx))
        self._x_pad[n, p] = 1e4  # the dummy neighbour
        self._nbr_x = np.zeros((owners.size, m, nx))
        self._nbr_x_flat = self._nbr_x.reshape(owners.size, m * nx)
        theta_pad = np.vstack([view.theta, view.theta[:1]])
        self._nbr_theta = theta_pad[idx].reshape(owners.size, m * theta_pad.shape[1]).copy()
        self._own_x = np.zeros((owners.size, nx))
        self._own_theta = view.theta[owners]
        obstacles = view.world["obstacles"]
        geometry = obstacles.circles.ravel() if obstacles is not None else np.zeros(0)
        params = view.world["barrier_params"]
        blocks = [
            params[b.name][owners]
            if not b.per_obstacle
            else np.hstack([params[b.name][owners], np.tile(geometry, (owners.size, 1))])
            for b in self.plan.barriers
        ]
        self._own_params = np.hstack(blocks) if blocks else np.zeros((owners.size, 0))
        self._own_used = (idx < n).astype(float)
        self._own_lo, self._own_hi = view.u_lo[owners], view.u_hi[owners]
        self._own_u, self._own_sol = np.zeros((owners.size, nu)), np.zeros((owners.size, nu))
        self._own_feasible = np.zeros((owners.size, 1))

    def inputs(self, view: AgentsView) -> np.ndarray:
        u = self._u
        q, r = self._weights
        self._mpc.batch(self._x, self._target, self._theta, q, r, out=[u])
        np.clip(u, self._lo, self._hi, out=u)
        if self._constrained is not None:
            self._constrained.solve(
                self._x, self._target, self._theta, q, r, fallback=u.copy(), out=u
            )
        if self._owners.size and self._filter is not None:
            self._project(view, u)
        return u

    def _project(self, view: AgentsView, u: np.ndarray) -> None:
        """The reactive robots' inputs projected by their filters, in place in u."""
        n = view.n
        self._x_pad[:n] = view.x
        np.take(self._x_pad, self._nbr_idx, axis=0, out=self._nbr_x)
        np.take(u, self._own_rows, axis=0, out=self._own_u)
        np.take(view.x, self._owners, axis=0, out=self._own_x)
        self._filter.batch(
            self._own_x,
            self._own_u,
            self._nbr_x_flat,
            self._own_theta,
            self._nbr_theta,
            self._own_params,
            self._own_used,
            self._own_lo,
            self._own_hi,
            out=[self._own_sol, self._own_feasible],
        )
        u[self._own_rows] = self._own_sol


__all__ = ["MpcCbfNavigators"]
