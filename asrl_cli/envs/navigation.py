"""The multi-robot navigation env assembled from a compiled scenario.

One env step (dt) runs, for all robots at once: the nominal MPC, the other robots' CBF filters
(exact batched projections), the ego's CBF-QP (osqp, updated in place), and the true dynamics.
One RL step repeats the decision for `frame_skip` env steps (paper: 3 x 0.1 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from asrl_cli.behaviours import registry as behaviours
from asrl_cli.behaviours.constrained_mpc import ConstrainedMpc
from asrl_cli.behaviours.mpc import build_lq_mpc
from asrl_cli.envs.contract import EnvDescription, MetricSpec, StepInfo
from asrl_cli.model.barriers import build_rows_function
from asrl_cli.model.compile import CompiledScenario, sample
from asrl_cli.model.native import NativeFunction
from asrl_cli.safety.classk import gammas
from asrl_cli.safety.filter import FilterResult, SafetyFilter, SolveLog
from asrl_cli.safety.objective import build_state_target
from asrl_cli.worlds.navigation import spawn
from asrl_cli.worlds.obstacles import Obstacles, place

ROW_FEATURES = 7  # present, dx, dy, dvx, dvy, dgx, dgy
OBSTACLE_FEATURES = 4  # present, dx, dy, r


@dataclass
class Episode:
    """Per-episode arrays (sampled at reset)."""

    n: int
    x: np.ndarray  # (n, nx)
    goals: np.ndarray  # (n, 2)
    theta: np.ndarray  # (n, np) true dynamics params
    theta_filter: np.ndarray  # (np,) the ego filter's model params
    u_lo: np.ndarray
    u_hi: np.ndarray
    x_lo: np.ndarray
    x_hi: np.ndarray
    barrier_params: dict[str, np.ndarray]  # per barrier name: (n, nb), row 0 the ego
    reactive: np.ndarray  # (n,) others that run a CBF filter
    start_distance: float
    target: np.ndarray  # (n, nx) MPC target states: goal position, zero velocity
    owners: np.ndarray  # reactive robots
    obstacles: Obstacles | None = None  # the world's static obstacles, placed at reset
    steps: int = 0
    min_distance: float = np.inf


class NavigationEnv(gym.Env):
    """Ego robot among others on a plane; action = [waypoint offset (e2e)] + [gamma per group]."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    metrics = MetricSpec(
        summary={}, headline=("success_rate", "collision_rate", "mean_length_steps")
    )
    info_type = StepInfo
    episodes = 1

    def __init__(self, compiled: CompiledScenario, render_mode: str | None = None):
        self.compiled = compiled
        spec = compiled.spec
        self.world = spec.world
        self.model = compiled.model
        self.render_mode = render_mode
        self.class_k = spec.safety.class_k
        ego = spec.agents.ego
        self.waypoint_mode = ego.nominal.target == "waypoint"
        self.filter_on = ego.safety.filter
        adaptive = self.class_k.gamma == "adaptive" and self.filter_on
        n_gamma = len(compiled.gamma_groups) if adaptive else 0
        self.action_heads = {"action": 2 if self.waypoint_mode else 0, "gamma": n_gamma}
        n_act = sum(self.action_heads.values())
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(n_act,), dtype=np.float32)
        self.k_neighbours = spec.observation.neighbours
        if self.k_neighbours is None:
            self.k_neighbours = compiled.max_agents - 1
        self.n_obstacles = len(self.world.obstacles)
        self.k_obstacles = spec.observation.obstacles
        if self.k_obstacles is None:
            self.k_obstacles = self.n_obstacles
        self.k_obstacles = min(self.k_obstacles, self.n_obstacles)
        obs_dim = 4 + ROW_FEATURES * self.k_neighbours + OBSTACLE_FEATURES * self.k_obstacles
        # Finite bounds far beyond anything reachable in an episode (robots at most ~100 m apart).
        bound = np.float32(100.0 * self.world.arena_m)
        self.observation_space = gym.spaces.Box(-bound, bound, shape=(obs_dim,), dtype=np.float32)

        # The states the world reads, by the model's roles (model/dynamics.py: Roles).
        self._p, self._v = self.model.role_slice("position"), self.model.role_slice("velocity")
        self._heading, self._speed = (
            self.model.role_slice("heading"),
            self.model.role_slice("speed"),
        )
        self.rows_per_barrier = [self._rows_of(b) for b in compiled.ego_plan.barriers]
        # The ego's bounded, actuated states (its velocity): each step's input bounds where
        # each is affine in one input (the shipped robots), else rows after the barrier rows.
        bounds = compiled.state_bounds
        self._box = bounds if bounds is not None and bounds.folds_into_box else None
        self._bounds = bounds if bounds is not None and self._box is None else None
        self.filter = SafetyFilter.for_barriers(
            spec.safety,
            self.model.nu,
            compiled.ego_plan.barriers,
            self.rows_per_barrier,
            compiled.gamma_groups,
            bound_rows=self._bounds.n_rows if self._bounds else 0,
            forms=compiled.forms,
        )
        # The ego's SQP iterations as compiled calls: every barrier row against every
        # neighbour slot (the episode's unused slots are inactive rows).
        self.filter.attach_stage(
            build_rows_function(
                compiled.ego_plan.barriers,
                compiled.filter_model,
                self.model,
                compiled.max_agents - 1,
                self.n_obstacles,
                bounds=self._bounds,
            )
        )
        # The ego's nominal MPC, compiled to C once (cached on disk across processes).
        nominal = ego.nominal
        self._mpc = NativeFunction(build_lq_mpc(self.model, nominal.horizon))
        # nominal.constrained: the bounds hold over the horizon (the Riccati input is its
        # fallback where osqp fails)
        self._constrained = (
            ConstrainedMpc(self.model, nominal.horizon) if nominal.constrained else None
        )
        self._mpc_weights = (compiled.state_weights["ego"], np.array([nominal.input_weight]))
        # The other robots' behaviour (registry name agents.others.behaviour.planner).
        others = spec.agents.others
        self.others = behaviours.make(
            others.behaviour.planner,
            behaviours.BehaviourSetup(spec=others, model=self.model, world={"compiled": compiled}),
        )
        exact = all(b.affine_in_u for b in compiled.ego_plan.barriers)
        exact = exact and (self._bounds is None or self._bounds.affine_in_u)
        self._sqp_iterations = 0 if exact else spec.safety.solver.sqp_iterations
        # objective predicted_state: the QP's target is the input with which the filter model
        # reaches the MPC's predicted next state (safety/objective.py)
        self._state_target = None
        if ego.safety.objective == "predicted_state":
            target = build_state_target(self.model, compiled.filter_model)
            self._state_target = NativeFunction(target)
        self.ep: Episode | None = None
        self.last_filter: FilterResult | None = None
        self.qp_log = SolveLog()  # ego QP solve times, for benchmarks

    def _rows_of(self, b) -> int:
        """QP rows of one barrier: one per neighbour slot, per obstacle, or one."""
        if b.pairwise:
            return self.compiled.max_agents - 1
        return self.n_obstacles if b.per_obstacle else 1

    # ------------------------------------------------------------------ reset

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        options = options or {}
        n = int(options.get("n_agents") or sample(self.world.n_agents, rng))
        if not 2 <= n <= self.compiled.max_agents:
            raise ValueError(f"n_agents must be in [2, {self.compiled.max_agents}], got {n}")
        spec, model = self.compiled.spec, self.model
        obstacles = place(self.world.obstacles, rng, sample) if self.n_obstacles else None
        starts, goals = spawn(rng, n, self.world, obstacles)
        x = np.zeros((n, model.nx))
        x[:, self._p] = starts
        if self._heading is not None:  # facing the goal
            to_goal = goals - starts
            x[:, self._heading] = np.arctan2(to_goal[:, 1], to_goal[:, 0])[:, None]
        theta = np.empty((n, len(model.param_names)))
        theta[0] = model.params({k: sample(v, rng) for k, v in spec.agents.ego.params.items()})
        for i in range(1, n):
            theta[i] = model.params(
                {k: sample(v, rng) for k, v in spec.agents.others.params.items()}
            )
        theta_filter = self.compiled.ego_plan.filter_theta(model, theta[0])
        bounds = [model.bounds(t) for t in theta]
        x_lo, x_hi, u_lo, u_hi = (np.stack([b[i] for b in bounds]) for i in range(4))
        barrier_params, reactive = self._draw_barrier_params(n, rng)
        self.filter.set_input_bounds(u_lo[0], u_hi[0])
        self.filter.reset()
        target = np.zeros_like(x)
        target[:, self._p] = goals
        owners = np.flatnonzero(reactive)
        self.ep = Episode(
            n=n,
            x=x,
            goals=goals,
            theta=theta,
            theta_filter=theta_filter,
            u_lo=u_lo,
            u_hi=u_hi,
            x_lo=x_lo,
            x_hi=x_hi,
            barrier_params=barrier_params,
            reactive=reactive,
            start_distance=float(np.linalg.norm(goals[0] - starts[0])),
            target=target,
            owners=owners,
            obstacles=obstacles,
        )
        self.ep.min_distance = float(np.min(np.linalg.norm(starts[1:] - starts[0], axis=1)))
        if self._constrained is not None:
            self._constrained.reset(x_lo[:1], x_hi[:1], u_lo[:1], u_hi[:1])
        self.work = self._workspace(self.ep)
        self._start_others(seed)
        self.last_filter = None
        return self._observe(), {"n_agents": n, "d_s_others": self._others_param("D_s")}

    def _workspace(self, ep: Episode) -> _Workspace:
        """Buffers and views reused by every step of the episode: the compiled functions then
        see the same arrays each call and skip re-binding them (a few us per array)."""
        n, nu = ep.n, self.model.nu
        u_nom = np.zeros((n, nu))
        w = _Workspace(
            u_nom=u_nom,
            u_target=np.zeros((1, nu)),
            u=np.zeros((n, nu)),
            x0=ep.x[0],
            u_nom0=u_nom[0],
            theta0=ep.theta[0],
            x_nbrs=ep.x[1:],
            theta_nbrs=ep.theta[1:],
        )
        w.mpc_view = (ep.x[0:1], ep.target[0:1], ep.theta[0:1], u_nom[0:1])
        w.ego_params = {name: rows[0] for name, rows in ep.barrier_params.items()}
        geometry = ep.obstacles.circles.ravel() if ep.obstacles is not None else np.zeros(0)
        w.obstacle_slots = ep.obstacles.circles if ep.obstacles is not None else np.zeros((0, 3))
        w.no_params = np.zeros((self.n_obstacles, 0))
        rows = self.filter.nr
        w.h, w.h_next, w.grad = np.zeros(rows), np.zeros(rows), np.zeros((rows, nu))
        w.active = np.zeros(rows, dtype=bool)
        start = 0
        for b, r in zip(self.compiled.ego_plan.barriers, self.rows_per_barrier, strict=True):
            sl = slice(start, start + (n - 1 if b.pairwise else r))
            w.active[sl] = True
            # Output views into the QP's row arrays: the compiled rows land in place.
            w.ego_row_views.append([w.h[sl, None], w.h_next[sl, None], w.grad[sl]])
            start += r
        if self._bounds is not None:  # rows of an infinite bound stay off
            sl = slice(start, rows)
            w.active[sl] = self._bounds.finite(ep.theta_filter)
            w.bound_views = [w.h[None, sl], w.h_next[None, sl], w.grad[sl].reshape(1, -1)]
        w.box = [np.zeros((1, nu)), np.zeros((1, nu)), np.zeros((1, 1))]
        if self.filter.stage is not None:
            self._bind_stage(ep, w, geometry)
        return w

    def _start_others(self, seed: int | None) -> None:
        """The other robots' behaviour starts the episode, on a view of it."""
        ep = self.ep
        self._view = behaviours.AgentsView.of(
            x=ep.x,
            theta=ep.theta,
            u_lo=ep.u_lo,
            u_hi=ep.u_hi,
            x_lo=ep.x_lo,
            x_hi=ep.x_hi,
            driven=slice(1, ep.n),
            world={
                "target": ep.target,
                "barrier_params": ep.barrier_params,
                "reactive": ep.reactive,
                "obstacles": ep.obstacles,
            },
        )
        self.others.reset(seed, self._view)

    def _draw_barrier_params(self, n: int, rng) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Barrier params per robot (row 0 the ego), and which other robots filter at all."""
        ego_plan, others_plan = self.compiled.ego_plan, self.compiled.others_plan
        params = {}
        # By name: the ego's and the others' compiled barriers differ where their prediction
        # models do (safety.filter_dynamics, barrier_model), their params do not.
        ego_b = {b.name: b for b in ego_plan.barriers}
        others_b = {b.name: b for b in others_plan.barriers}
        for name in dict.fromkeys([*ego_b, *others_b]):
            rows = np.tile((ego_b.get(name) or others_b[name]).param_defaults, (n, 1))
            if name in ego_b:
                rows[0] = ego_plan.draw(ego_b[name], rng)
            if name in others_b:
                rows[1:] = [others_plan.draw(others_b[name], rng) for _ in range(n - 1)]
            params[name] = rows
        reactive = np.zeros(n, dtype=bool)
        if others_plan.barriers:
            first = params[others_plan.barriers[0].name]
            for i in range(1, n):
                cond = others_plan.active_if
                reactive[i] = True if cond is None else bool(float(cond(first[i])))
        return params, reactive

    def _others_param(self, name: str) -> list[float]:
        """A barrier param of the other robots (e.g. their D_s), for info and rendering."""
        for b in self.compiled.others_plan.barriers:
            if name in b.param_names:
                return self.ep.barrier_params[b.name][1:, b.param_names.index(name)].tolist()
        return []

    # ------------------------------------------------------------------ step

    def step(self, action):
        if self.ep is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=float).reshape(-1)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action has shape {action.shape}, expected {self.action_space.shape}")
        n_wp = self.action_heads["action"]
        waypoint = np.clip(action[:n_wp], -1, 1) if n_wp else None
        gamma = self._gamma(action[n_wp:])
        reward, cost = 0.0, 0.0
        stats = _StepStats()
        terminated = truncated = False
        for _ in range(self.world.frame_skip):
            r, collided, reached = self._sim_step(waypoint, gamma, stats)
            reward += r
            if collided:
                cost = 1.0
            terminated = collided or reached
            truncated = self.ep.steps >= self.world.timeout_steps and not terminated
            if terminated or truncated:
                break
        info = stats.info(self.ep, collided, reached and not collided, cost, gamma)
        return self._observe(), float(reward), terminated, truncated, info

    @property
    def n_agents(self) -> int:
        return 0 if self.ep is None else self.ep.n

    def describe(self) -> EnvDescription:
        f, world = self.filter, self.world
        return EnvDescription(
            observation_size=int(self.observation_space.shape[0]),
            action_heads=dict(self.action_heads),
            rows_per_barrier=list(self.rows_per_barrier),
            qp_variables={"u": f.nu, "gamma": f.n_gvars, "slack": f.nr},
            qp_constraints=f.n_con,
            gamma_groups=[str(g) for g in self.compiled.gamma_groups],
            step_seconds=float(world.dt_s) * world.frame_skip,
            decisions_per_step=world.frame_skip,
            horizon_steps=math.ceil(world.timeout_steps / world.frame_skip),
        )

    def builtin_action(self) -> np.ndarray:
        """End-to-end action of the built-in controller: the waypoint towards the goal (zero
        when the action is a residual on that waypoint)."""
        if self.compiled.spec.agents.ego.nominal.waypoint_residual:
            return np.zeros(2)
        return self._goal_waypoint()

    def _goal_waypoint(self) -> np.ndarray:
        """The waypoint offset (in box units) towards the goal, at most one box unit away."""
        to_goal = self.ep.goals[0] - self.ep.x[0, self._p]
        dist = float(np.linalg.norm(to_goal))
        box = self.compiled.spec.agents.ego.nominal.waypoint_range_m
        return np.clip(to_goal / max(dist, 1e-9) * min(1.0, dist / box), -1.0, 1.0)

    @property
    def elapsed_s(self) -> float:
        return 0.0 if self.ep is None else self.ep.steps * self.world.dt_s

    def _gamma(self, head: np.ndarray) -> np.ndarray:
        return gammas(self.class_k, len(self.compiled.gamma_groups), head)

    def _sim_step(self, waypoint, gamma, stats: _StepStats):
        ep, w = self.ep, self.work
        self._nominal(waypoint)
        u = w.u
        u[:] = w.u_nom
        if ep.n > 1:
            u[1:] = self.others.inputs(self._view)
        res = self._filter_ego(gamma)
        u[0] = res.u
        du = res.u - w.u_nom[0]
        stats.add(res, math.sqrt(du @ du))
        u += self.world.action_noise * (self.np_random.random(u.shape) - 0.5)
        gx, gy = ep.goals[0]
        p0 = ep.x[0, self._p]
        d_before = math.hypot(p0[0] - gx, p0[1] - gy)
        self.model.native_step.batch(ep.x, u, ep.theta, out=[ep.x])  # x <- step(x), in place
        np.clip(ep.x, ep.x_lo, ep.x_hi, out=ep.x)
        ep.steps += 1
        p = ep.x[:, self._p]
        rel = p[1:] - p[0]
        closest = math.sqrt(float((rel * rel).sum(axis=1).min()))
        ep.min_distance = min(ep.min_distance, closest)
        collided = closest < self.world.collision_distance_m
        if ep.obstacles is not None and not collided:
            collided = ep.obstacles.contains(p[0])
        p0 = ep.x[0, self._p]
        d_after = math.hypot(p0[0] - gx, p0[1] - gy)
        reached = d_after < self.world.goal_tolerance_m
        return (d_before - d_after) / (ep.start_distance + 1e-6), collided, reached

    def _nominal(self, waypoint) -> None:
        """The ego's MPC input (work.u_nom[0]), before its safety filter."""
        ep, w = self.ep, self.work
        if waypoint is not None:
            nominal = self.compiled.spec.agents.ego.nominal
            if nominal.waypoint_residual:
                waypoint = np.clip(self._goal_waypoint() + waypoint, -1.0, 1.0)
            ep.target[0, self._p] = ep.x[0, self._p] + waypoint * nominal.waypoint_range_m
        x, target, theta, out = w.mpc_view
        q, r = self._mpc_weights
        self._mpc.batch(x, target, theta, q, r, out=[out])
        np.clip(out, ep.u_lo[:1], ep.u_hi[:1], out=out)
        if self._constrained is not None:
            self._constrained.solve(x, target, theta, q, r, fallback=out.copy(), out=out)

    def _bind_stage(self, ep: Episode, w: _Workspace, geometry: np.ndarray) -> None:
        """The stage's row inputs: the neighbours in max_agents - 1 slots (unused ones far
        away, their rows inactive), refreshed in place before each filter call; obstacle
        barriers carry the obstacles in their params block."""
        m, nx = self.compiled.max_agents - 1, self.model.nx
        w.slot_x = np.zeros((m, nx))
        w.slot_x[:, self._p] = 1e4
        theta_slots = np.tile(ep.theta[0], (m, 1))
        theta_slots[: ep.n - 1] = ep.theta[1:]
        barriers = self.compiled.ego_plan.barriers
        params = [
            np.concatenate([w.ego_params[b.name], geometry])
            if b.per_obstacle
            else w.ego_params[b.name]
            for b in barriers
        ]
        self.filter.stage.bind(
            w.x0,
            w.slot_x.reshape(-1),
            ep.theta_filter,
            theta_slots.reshape(-1),
            np.concatenate(params) if params else np.zeros(0),
            w.active.astype(float),
        )

    def _ego_rows(self, u_lin: np.ndarray) -> None:
        """The ego's barrier rows linearised at u_lin, written into the QP's row buffers."""
        ep, w = self.ep, self.work
        for b, out in zip(self.compiled.ego_plan.barriers, w.ego_row_views, strict=True):
            if b.per_obstacle:
                xo, to = w.obstacle_slots, w.no_params
            else:
                xo, to = (w.x_nbrs, w.theta_nbrs) if b.pairwise else (w.x0, w.theta0)
            b.rows_batch(w.x0, u_lin, xo, w.ego_params[b.name], ep.theta_filter, to, out=out)
        if self._bounds is not None:
            self._bounds.native_rows.batch(w.x0, u_lin, ep.theta_filter, out=w.bound_views)

    def _filter_ego(self, gamma: np.ndarray) -> FilterResult:
        ep, w = self.ep, self.work
        fallback = None
        if self.compiled.fallback_fn is not None:
            fallback = lambda: self.compiled.fallback_fn(ep.x[0], ep.theta[0]).full().ravel()  # noqa: E731

        def rows_at(u_lin: np.ndarray):
            self._ego_rows(u_lin)
            return w.h, w.h_next, w.grad, w.active

        if not self.filter_on:
            res = self.filter.unfiltered(w.u_nom0, rows_at)
            self.last_filter = res
            return res
        if w.slot_x is not None:
            w.slot_x[: ep.n - 1] = ep.x[1:]  # the stage's neighbour slots
        target = w.u_nom0
        if self._state_target is not None:
            out = [w.u_target]
            self._state_target.batch(w.x0, w.u_nom0, w.theta0, ep.theta_filter, out=out)
            target = w.u_target[0]

        box = None
        if self._box is not None:  # this step's input bounds from the state bounds
            self._box.native_box.batch(w.x0, ep.theta_filter, out=w.box)
            box = (w.box[0][0], w.box[1][0], w.box[2][0, 0] > 0.5)

        # SQP refinement only for barriers that are not affine in u (exact rows need none).
        res = self.filter.solve_sqp(
            target, rows_at, gamma, self._sqp_iterations, fallback=fallback, box=box
        )
        self.qp_log.record(res)
        self.last_filter = res
        return res

    # ------------------------------------------------------------------ observation

    def _observe(self) -> np.ndarray:
        ep = self.ep
        p = ep.x[:, self._p]
        v = self._planar_velocity(ep.x)
        obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        obs[0:2] = ep.goals[0] - p[0]
        obs[2:4] = v[0]
        if ep.n > 1:
            order = 1 + np.argsort(np.linalg.norm(p[1:] - p[0], axis=1))[: self.k_neighbours]
            rows = np.column_stack(
                [
                    np.ones(order.size),
                    p[order] - p[0],
                    v[order] - v[0],
                    ep.goals[order] - p[0],
                ]
            )
            obs[4 : 4 + rows.size] = rows.ravel()
        if self.k_obstacles:
            circles = ep.obstacles.circles
            gap = ep.obstacles.signed_distance(p[0])[0]
            order = np.argsort(gap)[: self.k_obstacles]
            rows = np.column_stack(
                [np.ones(order.size), circles[order, :2] - p[0], circles[order, 2]]
            )
            start = 4 + ROW_FEATURES * self.k_neighbours
            obs[start : start + rows.size] = rows.ravel()
        return obs

    def _planar_velocity(self, x: np.ndarray) -> np.ndarray:
        """Every robot's velocity in the plane: the velocity role, else speed along heading."""
        if self._v is not None:
            return x[:, self._v]
        if self._speed is not None and self._heading is not None:
            angle, speed = x[:, self._heading.start], x[:, self._speed.start]
            return speed[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        return np.zeros((x.shape[0], 2))

    # ------------------------------------------------------------------ render

    def render(self):
        if self.render_mode != "rgb_array" or self.ep is None:
            return None
        from asrl_cli.envs.render import draw_navigation

        return draw_navigation(self)


@dataclass
class _Workspace:
    """Per-episode buffers of the hot path (see NavigationEnv._workspace)."""

    u_nom: np.ndarray
    u_target: np.ndarray  # the QP's target input (objective predicted_state)
    u: np.ndarray
    x0: np.ndarray
    u_nom0: np.ndarray
    theta0: np.ndarray
    x_nbrs: np.ndarray
    theta_nbrs: np.ndarray
    mpc_view: tuple = ()  # the ego's MPC (x, target, theta, out) views
    ego_params: dict = field(default_factory=dict)
    ego_row_views: list = field(default_factory=list)
    bound_views: list = field(default_factory=list)  # the state-bound rows' outputs
    box: list = field(default_factory=list)  # the state bounds as input bounds (lo, hi, met)
    h: np.ndarray | None = None
    h_next: np.ndarray | None = None
    grad: np.ndarray | None = None
    active: np.ndarray | None = None
    slot_x: np.ndarray | None = None  # the ego stage's neighbour slots (NavigationEnv._bind_stage)
    obstacle_slots: np.ndarray | None = None  # (k, 3) obstacles, the "other" of obstacle rows
    no_params: np.ndarray | None = None  # (k, 0): obstacles have no params


class _StepStats:
    """Aggregates the ego filter's diagnostics over the env steps of one RL step."""

    def __init__(self):
        self.results: list[FilterResult] = []
        self.interventions: list[float] = []

    def add(self, res: FilterResult, intervention: float) -> None:
        self.results.append(res)
        self.interventions.append(float(intervention))

    def info(self, ep: Episode, collided: bool, success: bool, cost: float, gamma) -> dict:
        last = self.results[-1]
        h_active = last.h[last.active] if last.active.any() else np.array([np.inf])
        return {
            "cost": cost,
            "collision": collided,
            "success": success,
            "h": last.h.copy(),
            "h_min": float(h_active.min()),
            "slack": last.slack.copy(),
            "slack_max": float(max(r.slack.max(initial=0.0) for r in self.results)),
            "intervention": float(np.mean(self.interventions)),
            "qp_status": last.status,
            "qp_iterations": int(last.iterations),
            "qp_infeasible": int(sum(r.infeasible for r in self.results)),
            "qp_solves": len(self.results),
            "fallback": int(sum(r.fallback for r in self.results)),
            "gamma": np.asarray(last.gamma, dtype=float).copy(),
            "gamma_requested": np.asarray(gamma, dtype=float).copy(),
            "min_distance": ep.min_distance,
            "steps": ep.steps,
        }
