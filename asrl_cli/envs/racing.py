"""The multi-agent racing env assembled from a compiled racing scenario.

Timing (paper): the simulation steps every car at dt_s (100 Hz, RK4 of the scenario's car
model); planners and the ego's safety filter act every control_period_s (0.02 s); the policy
decides every rl_step_s (0.1 s). All cars are stepped together through the compiled model.

The car state carries the Frenet coordinates s (unwrapped: laps add the track length, so
progress and ranks are lap-aware) and ey, integrated by the model from the track context that
the world writes every control step, and re-projected on the track every decision to remove
the drift. Collisions are checked every control step: car-car by the separating-axis test of
the footprints, car-wall by the exact distance of the footprint to the boundaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NotRequired

import gymnasium as gym
import numpy as np

from asrl_cli.behaviours import registry as behaviours
from asrl_cli.behaviours.lattice import LatticePlanner
from asrl_cli.behaviours.local_plan import FrenetLocalPlanner
from asrl_cli.behaviours.vehicle_control import VehicleLimits
from asrl_cli.envs.contract import EnvDescription, MetricSpec, StepInfo
from asrl_cli.model.barriers import build_rows_function
from asrl_cli.model.compile import sample
from asrl_cli.model.native import NativeFunction
from asrl_cli.safety.classk import gammas
from asrl_cli.safety.filter import FilterResult, SafetyFilter, SolveLog
from asrl_cli.worlds.collision import TrackSegments, boundary_clearance, rectangles_overlap
from asrl_cli.worlds.racing_scenario import TRACK_CONTEXT, CompiledRacing

# How a race ends for the ego, exactly one per episode: it crossed the line first; the race
# ended (someone crossed the line) with the ego not first; it touched a car (checked first:
# both in one control step count as a car crash) or a wall; or time ran out.
OUTCOMES = ("won", "finished_not_first", "crashed_car", "crashed_wall", "timed_out")
PREVIEW_M = np.arange(1.0, 11.0)  # track preview points ahead of the ego, m (paper: 10 over 10 m)
CONTEXT_COLUMN = {name: i for i, name in enumerate(TRACK_CONTEXT)}
# What depends on the track: switched together when an episode draws its track (reset).
TRACK_ATTRIBUTES = (
    "track",
    "raceline",
    "segments",
    "opponents",
    "local_planner",
    *("_ds", "_n_table", "_t_heading", "_t_curv", "_t_wl", "_t_wr", "_t_rl", "_t_vrl"),
    *("_lin", "_lin_slope"),
    "_render_cache",  # rendering's boundary polylines, drawn anew for another track
)
OPP_FEATURES = 6  # present, ds, dey, dv, sin dpsi, cos dpsi
EGO_FEATURES = 6 + 2 * PREVIEW_M.size  # v, ey, sin/cos epsi, widths; curvature and raceline ahead


class RacingStepInfo(StepInfo):
    """A racing step's info: the shared keys, how the ego's race stands, and at the end of an
    episode its `episode_metrics` (the keys of `RacingEnv.metrics.summary`)."""

    wall_collision: bool
    opponent_collision: bool
    outcome: str | None  # one of OUTCOMES once the episode is over, else None
    rank: int
    episode_metrics: NotRequired[dict[str, float]]


@dataclass
class RaceState:
    n: int  # cars, the ego first
    x: np.ndarray  # (n, nx) model states, s unwrapped
    theta: np.ndarray  # (n, np) model params (track context columns rewritten each step)
    theta_filter: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    x_lo: np.ndarray
    x_hi: np.ndarray
    speed_scale: np.ndarray  # (n - 1,) opponents
    barrier_params: dict[str, np.ndarray]  # ego's, per barrier
    crashed: np.ndarray  # (n,) cars that hit a wall (stopped)
    steps: int = 0  # control steps
    rank_history: list | None = None
    finish_time_s: float = float("nan")
    wall_collision: bool = False
    opponent_collision: bool = False
    min_distance: float = np.inf


class RacingEnv(gym.Env):
    """Ego car among opponents on a track; action = [local plan (e2e)] + [gamma per group]."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    metrics = MetricSpec(
        summary={  # info["episode_metrics"] key -> summary.json key (docs/experiments.md)
            "rank": "mean_rank",
            "win": "win_rate",
            **{outcome: f"{outcome}_rate" for outcome in OUTCOMES},
            "crashed": "crashed_rate",
            "wall_collision": "wall_collision_rate",
            "opponent_collision": "opponent_collision_rate",
            "lap_completed": "lap_completion_rate",
            "lap_time_s": "mean_lap_time_s",
            "overtakes": "overtakes_per_episode",
        },
        headline=("win_rate", "collision_rate", "mean_length_steps"),
        ranked="mean_rank",
    )
    info_type = RacingStepInfo
    episodes = 1

    def __init__(self, compiled: CompiledRacing, render_mode: str | None = None):
        self.compiled = compiled
        spec = compiled.spec
        self.world = world = spec.world
        self.render_mode = render_mode
        self.model, self.opp_model = compiled.model, compiled.opponent_model
        self.class_k = spec.safety.class_k
        ego = spec.agents.ego
        self.e2e = ego.nominal.kind == "local_plan"
        self.filter_on = spec.agents.ego.safety.filter
        adaptive = self.class_k.gamma == "adaptive" and self.filter_on
        n_gamma = len(compiled.gamma_groups) if adaptive else 0
        self.action_heads = {"action": 2 if self.e2e else 0, "gamma": n_gamma}
        self.action_space = gym.spaces.Box(
            -1.0, 1.0, shape=(sum(self.action_heads.values()),), dtype=np.float32
        )
        self.max_opp = compiled.max_opponents
        # The k nearest opponents (by track distance) are observed: a policy trained with k
        # rows also drives among more cars, the barriers still cover every one of them.
        self.k_observed = spec.observation.neighbours
        if self.k_observed is None:
            self.k_observed = self.max_opp
        obs_dim = EGO_FEATURES + OPP_FEATURES * self.k_observed
        self.observation_space = gym.spaces.Box(-1e4, 1e4, shape=(obs_dim,), dtype=np.float32)
        self.sim_per_control = round(world.control_period_s / world.dt_s)
        self.control_per_rl = round(world.rl_step_s / world.control_period_s)
        self.max_steps = round(world.timeout_s / world.control_period_s)
        sl = self.model.state.slices()
        self._p = self.model.role_slice("position")
        self._psi = self.model.role_slice("heading").start
        self._v = self.model.role_slice("speed").start
        self._s = sl["s"].start if "s" in sl else None
        self._ey = sl["ey"].start if "ey" in sl else None
        # Track context columns: of the model params, and (per barrier, in reset) of the
        # barriers' params, each with its TRACK_CONTEXT index.
        used = [k for k in TRACK_CONTEXT if k in self.model.param_names]
        self._ctx_cols = np.array([self.model.param_names.index(k) for k in used], np.intp)
        self._ctx_of_model = np.array([TRACK_CONTEXT.index(k) for k in used], np.intp)
        # The filter's model may name other params than the simulator's (filter_model).
        fparams = compiled.filter_model.param_names
        used_f = [k for k in TRACK_CONTEXT if k in fparams]
        self._ctx_filter_cols = np.array([fparams.index(k) for k in used_f], np.intp)
        self._ctx_of_filter = np.array([TRACK_CONTEXT.index(k) for k in used_f], np.intp)
        self.rows_per_barrier = [
            self.max_opp if b.pairwise else 1 for b in compiled.ego_plan.barriers
        ]
        # The ego's speed bounds: each step's bounds on a where they fold into the input box
        # (the shipped cars), else rows after the barrier rows.
        bounds = compiled.state_bounds
        self._box = bounds if bounds is not None and bounds.folds_into_box else None
        self._bounds = bounds if bounds is not None and self._box is None else None
        self._box_out = [
            np.zeros((1, self.model.nu)),
            np.zeros((1, self.model.nu)),
            np.zeros((1, 1)),
        ]
        self.filter = SafetyFilter.for_barriers(
            spec.safety,
            self.model.nu,
            compiled.ego_plan.barriers,
            self.rows_per_barrier,
            compiled.gamma_groups,
            bound_rows=self._bounds.n_rows if self._bounds else 0,
            forms=compiled.forms,
        )
        # Every row of the ego in one compiled call (walls, opponents in slots, state bounds).
        rows = build_rows_function(
            compiled.ego_plan.barriers,
            compiled.filter_model,
            compiled.opponent_model,
            self.max_opp,
            bounds=self._bounds,
        )
        self._rows_fn = NativeFunction(rows)
        self.filter.attach_stage(rows)  # the SQP iterations as compiled calls of these rows
        self._footprint_diagonal = float(np.hypot(world.car_length_m, world.car_width_m))
        # The planners' vehicle limits are the cars' compiled params (the scenario's `params:`
        # included; compile requires them fixed numbers).
        self.ego_limits = VehicleLimits.of_model(self.model, ego.params)
        self._opponent_limits = VehicleLimits.of_model(self.opp_model, spec.agents.opponents.params)
        # Every track the scenario races on (world.track, or each of its choice) with what
        # depends on it (the opponents' behaviour and the ego's local planner among them),
        # built once here; reset switches to the episode's track.
        self._track_worlds = [self._track_world(*pair) for pair in compiled.tracks_and_racelines()]
        self._track_probabilities = compiled.track_probabilities
        self.__dict__.update(self._track_worlds[0])
        exact = all(b.affine_in_u for b in compiled.ego_plan.barriers)
        exact = exact and (self._bounds is None or self._bounds.affine_in_u)
        self._sqp_iterations = 0 if exact else spec.safety.solver.sqp_iterations
        self.race: RaceState | None = None
        self.last_filter: FilterResult | None = None
        self.qp_log = SolveLog()  # ego QP solve times, for benchmarks

    # ------------------------------------------------------------------ track tables

    def _track_world(self, track, raceline) -> dict:
        """Make `track` the env's track (its tables, wall segments, the opponents' behaviour
        and the ego's local planner) and return those attributes (TRACK_ATTRIBUTES), to switch
        back to it."""
        world, spec = self.world, self.compiled.spec
        nominal, opponents = spec.agents.ego.nominal, spec.agents.opponents
        self.track, self.raceline = track, raceline
        self._render_cache = None
        self._tables()
        self.segments = TrackSegments(track)
        self.opponents = behaviours.make(
            opponents.behaviour.planner,
            behaviours.BehaviourSetup(
                spec=opponents,
                model=self.opp_model,
                limits=self._opponent_limits,
                world={
                    "track": track,
                    "raceline": raceline,
                    "lidar_beams": world.lidar_beams,
                    "lidar_fov_rad": world.lidar_fov_rad,
                },
            ),
        )
        self.local_planner = FrenetLocalPlanner(
            track,
            l_min_m=nominal.lookahead_min_m,
            l_max_m=nominal.lookahead_max_m,
            l_scale_mps=nominal.lookahead_scale_mps,
            v_max_mps=nominal.v_max_mps,
            limits=self.ego_limits,
            lateral=nominal.lateral == "offset",
        )
        return {name: getattr(self, name) for name in TRACK_ATTRIBUTES}

    def _draw_track(self, rng: np.random.Generator) -> str:
        """Switch to the episode's track (a choice's draw; no draw for a single track)."""
        if self._track_probabilities is not None:
            k = int(rng.choice(len(self._track_worlds), p=self._track_probabilities))
            self.__dict__.update(self._track_worlds[k])
        return self.track.name

    def _tables(self, ds: float = 0.05) -> None:
        """Track context on a fine uniform grid: index lookups instead of spline calls in the
        hot path (widths, heading, curvature, raceline offset)."""
        track = self.track
        n = int(np.ceil(track.length / ds))
        self._ds = track.length / n
        grid = np.arange(n) * self._ds
        self._t_heading = track.heading(grid)
        self._t_curv = track.curvature(grid)
        self._t_wl, self._t_wr = track.widths(grid)
        s_rl, e_rl = track.to_frenet(self.raceline.xy)
        order = np.argsort(s_rl)
        self._t_rl = np.interp(grid, s_rl[order], e_rl[order], period=track.length)
        self._t_vrl = np.interp(grid, s_rl[order], self.raceline.v[order], period=track.length)
        self._n_table = n
        # Heading (unwrapped) and widths as piecewise-linear functions of s for the track
        # context (linear in s is exact on arcs), one knot past the end; the heading's last
        # knot adds the lap's total turn.
        heading = np.unwrap(self._t_heading)
        knots = np.column_stack([heading, self._t_wl, self._t_wr, self._t_curv])
        knots = np.vstack([knots, knots[:1]])
        knots[-1, 0] += 2 * np.pi * np.round((heading[-1] - heading[0]) / (2 * np.pi))
        self._lin, self._lin_slope = knots[:-1].copy(), np.diff(knots, axis=0)

    def _linear(self, s: np.ndarray) -> np.ndarray:
        """(len(s), 4) heading (unwrapped), left and right width, curvature, linear between
        the knots."""
        x = np.mod(s * (1.0 / self._ds), self._n_table)
        k = x.astype(np.intp)
        return self._lin[k] + self._lin_slope[k] * (x - k)[:, None]

    def _idx(self, s: np.ndarray) -> np.ndarray:
        return (np.floor(np.asarray(s) / self._ds).astype(int)) % self._n_table

    # ------------------------------------------------------------------ reset

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng, spec, world = self.np_random, self.compiled.spec, self.world
        track_name = self._draw_track(rng)  # first: the rest of the episode is on it
        options = options or {}
        n_opp = int(options.get("n_opponents", spec.agents.opponents.count))
        if not 0 <= n_opp <= self.max_opp:
            raise ValueError(f"n_opponents must be in [0, {self.max_opp}], got {n_opp}")
        n = n_opp + 1
        length = self.track.length
        front = rng.uniform(*world.start.section) * length
        gaps = rng.uniform(*world.start.gap_m, size=n - 1)
        queue = front - np.concatenate([[0.0], np.cumsum(gaps)])  # front to back
        place = {"back": n - 1, "front": 0, "random": int(rng.integers(n))}[world.start.ego]
        order = [place] + [i for i in range(n) if i != place]
        s0 = queue[order]
        sign = rng.choice([-1.0, 1.0])
        ey0 = sign * world.start.lateral_m * (-1.0) ** np.arange(n)[order]
        x = np.zeros((n, self.model.nx))
        x[:, self._p] = self.track.to_cartesian(np.mod(s0, length), ey0)
        x[:, self._psi] = self.track.heading(np.mod(s0, length))
        if self._s is not None:
            x[:, self._s], x[:, self._ey] = s0, ey0
        theta = np.empty((n, len(self.model.param_names)))
        theta[0] = self.model.params({k: sample(v, rng) for k, v in spec.agents.ego.params.items()})
        opp = spec.agents.opponents
        for i in range(1, n):
            theta[i] = self.opp_model.params({k: sample(v, rng) for k, v in opp.params.items()})
        theta_filter = self.compiled.ego_plan.filter_theta(self.model, theta[0])
        bounds = [self.model.bounds(t) for t in theta]
        x_lo, x_hi, u_lo, u_hi = (np.stack([b[i] for b in bounds]) for i in range(4))
        scale = np.array([sample(opp.behaviour.speed_scale, rng) for _ in range(n - 1)])
        if "speed_scale" in options:
            scale = np.full(n - 1, float(options["speed_scale"]))
        # The barriers' params live in one array (the fused rows function's input); each
        # barrier's entry is a view, so the track context written per barrier lands in it.
        drawn = [self.compiled.ego_plan.draw(b, rng) for b in self.compiled.ego_plan.barriers]
        self._params_all = np.concatenate(drawn) if drawn else np.zeros(0)
        params, start = {}, 0
        ctx_params, ctx_of_params = [], []
        for b, values in zip(self.compiled.ego_plan.barriers, drawn, strict=True):
            params[b.name] = self._params_all[start : start + values.size]
            for name in TRACK_CONTEXT:  # the track context the world writes into them
                if name in b.param_names:
                    ctx_params.append(start + b.param_names.index(name))
                    ctx_of_params.append(TRACK_CONTEXT.index(name))
            start += values.size
        self._ctx_params = np.array(ctx_params, np.intp)
        self._ctx_of_params = np.array(ctx_of_params, np.intp)
        self._context = np.zeros((n, len(TRACK_CONTEXT)))
        self.filter.set_input_bounds(u_lo[0], u_hi[0])
        self.filter.reset()
        self.race = RaceState(
            n=n,
            x=x,
            theta=theta,
            theta_filter=theta_filter,
            u_lo=u_lo,
            u_hi=u_hi,
            x_lo=x_lo,
            x_hi=x_hi,
            speed_scale=scale,
            barrier_params=params,
            crashed=np.zeros(n, bool),
            rank_history=[],
        )
        self._s_hint = np.mod(s0, length)
        self._views = {"x0": x[0], "x_opp": x[1:], "theta0": theta[0], "theta_opp": theta[1:]}
        m = self.max_opp
        self._opp_x = np.zeros((m, self.model.nx))
        self._opp_x[:, self._p] = 1e4  # unused opponent slots: far away, rows inactive
        self._opp_x_flat = self._opp_x.reshape(1, -1)
        self._opp_theta = np.tile(theta[0], (m, 1))
        self._opp_theta_flat = self._opp_theta.reshape(1, -1)
        rows = self.filter.nr
        self._h, self._h_next = np.zeros((1, rows)), np.zeros((1, rows))
        self._grad = np.zeros((1, rows * self.model.nu))
        self._active = np.zeros(rows, dtype=bool)
        self._u_lin = np.zeros(self.model.nu)
        start = 0
        for b, r in zip(self.compiled.ego_plan.barriers, self.rows_per_barrier, strict=True):
            self._active[start : start + (n - 1 if b.pairwise else 1)] = True
            start += r
        if self._bounds is not None:  # rows of an infinite bound stay off
            self._active[start:] = self._bounds.finite(theta_filter)
        if self.filter.stage is not None:
            self.filter.stage.bind(
                self._views["x0"],
                self._opp_x_flat,
                self.race.theta_filter,
                self._opp_theta_flat,
                self._params_all,
                self._active.astype(float),
            )
        # [x, y, psi, v] of every car, refreshed in place: the compiled control laws see the
        # same buffers every call (no re-binding), and slices of it are made once here.
        self._kin_cols = np.array([self._p.start, self._p.start + 1, self._psi, self._v])
        self._kin = np.take(x, self._kin_cols, axis=1)
        self._ego_pose, self._ego_v = self._kin[:1, :3], self._kin[:1, 3:]
        self._opp_pose, self._opp_v = self._kin[1:, :3], self._kin[1:, 3:]
        self._ego_lattice = (
            None if self.e2e else LatticePlanner(self.track, self.raceline, limits=self.ego_limits)
        )
        self._track_s_now = np.zeros(n)  # refreshed by _write_context, read by the opponents
        self._heading_now = np.zeros(n)
        self._view = behaviours.AgentsView.of(
            x=x,
            theta=theta,
            u_lo=u_lo,
            u_hi=u_hi,
            x_lo=x_lo,
            x_hi=x_hi,
            driven=slice(1, n),
            world={
                "kinematics": self._kin,
                "track_s": self._track_s_now,
                "track_heading": self._heading_now,
                "speed_scale": scale,
            },
        )
        self.opponents.reset(seed, self._view)
        self._plan = None
        self.last_filter = None
        self.race.rank_history.append(self._rank())
        info = {"n_opponents": n_opp, "speed_scale": scale.tolist(), "track": track_name}
        return self._observe(), info

    # ------------------------------------------------------------------ step

    def step(self, action):
        race = self.race
        if race is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=float).reshape(-1)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action has shape {action.shape}, expected {self.action_space.shape}")
        n_act = self.action_heads["action"]
        gamma = self._gamma(action[n_act:])
        if self.e2e:
            x0 = race.x[:1]
            self._plan = self.local_planner.plan(
                x0[:, [self._p.start, self._p.start + 1, self._psi]],
                x0[:, self._v],
                action[None, :2],
                s=np.mod(self._s_hint[:1], self.track.length),
            )
        s_before = self._progress().copy()
        results: list[FilterResult] = []
        self._interventions: list[float] = []
        collided = finished = False
        for _ in range(self.control_per_rl):
            res, collided = self._control_step(gamma)
            results.append(res)
            race.rank_history.append(self._rank())
            finished = bool(np.any(self._progress() >= self.track.length))
            if (
                finished
                and np.isnan(race.finish_time_s)
                and self._progress()[0] >= self.track.length
            ):
                race.finish_time_s = race.steps * self.world.control_period_s
            if collided or finished:
                break
        self._reproject()
        terminated = collided or finished
        truncated = (not terminated) and race.steps >= self.max_steps
        reward = self._reward(s_before, terminated or truncated)
        info = self._info(results, gamma, collided, terminated or truncated, finished)
        return self._observe(), float(reward), terminated, truncated, info

    @property
    def n_agents(self) -> int:
        return 0 if self.race is None else self.race.n

    def describe(self) -> EnvDescription:
        f = self.filter
        return EnvDescription(
            observation_size=int(self.observation_space.shape[0]),
            action_heads=dict(self.action_heads),
            rows_per_barrier=list(self.rows_per_barrier),
            qp_variables={"u": f.nu, "gamma": f.n_gvars, "slack": f.nr},
            qp_constraints=f.n_con,
            gamma_groups=[str(g) for g in self.compiled.gamma_groups],
            step_seconds=float(self.world.rl_step_s),
            decisions_per_step=self.control_per_rl,
            horizon_steps=math.ceil(self.world.timeout_s / self.world.rl_step_s),
        )

    def builtin_action(self) -> np.ndarray:
        """End-to-end action of the built-in controller: aim at the raceline, at 0.9 of its
        speed profile (the ego's speed gain in the paper's ablation, v_opp/v_ego = scale/0.9)."""
        race = self.race
        s = self._track_s()[0]
        look = self.local_planner.lookahead(race.x[:1, self._v])[0]
        i = self._idx(s + look)
        e_rl = self._t_rl[i]
        room = (self._t_wl[i] if e_rl >= 0 else self._t_wr[i]) - self.local_planner.lateral_margin_m
        v_target = 0.9 * self._t_vrl[i]
        speed = 2.0 * v_target / self.local_planner.v_max_mps - 1.0
        return np.clip(np.array([e_rl / max(room, 1e-6), speed]), -1.0, 1.0)

    @property
    def elapsed_s(self) -> float:
        return 0.0 if self.race is None else self.race.steps * self.world.control_period_s

    def _gamma(self, head: np.ndarray) -> np.ndarray:
        return gammas(self.class_k, len(self.compiled.gamma_groups), head)

    def _control_step(self, gamma: np.ndarray) -> tuple[FilterResult, bool]:
        race = self.race
        self._write_context()
        self._poses()  # refresh the kinematics buffer the planners read
        u = self._opponent_inputs()
        u_nom = np.clip(self._ego_nominal(), race.u_lo[0], race.u_hi[0])
        res = self._filter(u_nom, gamma)
        u[0] = res.u
        self._interventions.append(float(np.linalg.norm(res.u - u_nom)))
        self.qp_log.record(res)
        self.last_filter = res
        u[race.crashed] = 0.0
        for _ in range(self.sim_per_control):
            if self.opp_model is self.model:  # in place: the views below stay valid
                self.model.native_step.batch(race.x, u, race.theta, out=[race.x])
            else:
                race.x[:1] = self.model.step_batch(race.x[:1], u[:1], race.theta[:1])
                race.x[1:] = self.opp_model.step_batch(race.x[1:], u[1:], race.theta[1:])
            np.clip(race.x, race.x_lo, race.x_hi, out=race.x)
        race.x[race.crashed, self._v] = 0.0
        race.steps += 1
        return res, self._collisions()

    def _write_context(self) -> None:
        """Track context of every car into the model params (and the ego's barrier params).

        ``track_s`` is the car's s (unwrapped like its state), ``track_heading`` and the widths
        are the centerline's there (linear between the 5 cm table knots: exact on arcs, and
        the same function at every step), and ``track_curvature`` / ``width_left_rate`` /
        ``width_right_rate`` are their mean rates from there to where the car's s will be
        after one control step at its present rate (``v cos(epsi) / (1 - ey kappa)``, as in
        the Frenet car model): ``track_heading + track_curvature * (s - track_s)`` is then the
        centerline's heading at the car now and after the step, on arcs, clothoids and across
        their joins alike, which is what the one-step prediction of the wall rows needs."""
        race = self.race
        s = self._track_s()
        self._track_s_now[:] = s
        self._heading_now[:] = self._t_heading[self._idx(s)]
        x = race.x
        ey = x[:, self._ey] if self._ey is not None else 0.0
        here = self._linear(s)
        rate = x[:, self._v] * np.cos(x[:, self._psi] - here[:, 0])
        rate /= np.maximum(1.0 - ey * here[:, 3], 0.1)
        stretch = np.maximum(rate * self.world.control_period_s, 1e-9)[:, None]
        change = self._linear(s + stretch[:, 0]) - here
        # The unwrapped heading drops by the lap's turn across the seam: wrap its change.
        change[:, 0] -= np.round(change[:, 0] / (2 * np.pi)) * (2 * np.pi)
        rates = change / stretch  # the mean curvature and width slopes over the stretch
        ctx, col = self._context, CONTEXT_COLUMN
        ctx[:, col["track_heading"]] = here[:, 0]
        ctx[:, col["track_curvature"]] = rates[:, 0]
        ctx[:, col["track_s"]] = x[:, self._s] if self._s is not None else s
        ctx[:, col["width_left"]], ctx[:, col["width_right"]] = here[:, 1], here[:, 2]
        ctx[:, col["width_left_rate"]] = rates[:, 1]
        ctx[:, col["width_right_rate"]] = rates[:, 2]
        if self._ctx_cols.size:
            race.theta[:, self._ctx_cols] = ctx[:, self._ctx_of_model]
        if self._ctx_filter_cols.size:
            race.theta_filter[self._ctx_filter_cols] = ctx[0, self._ctx_of_filter]
        self._params_all[self._ctx_params] = ctx[0, self._ctx_of_params]

    def _track_s(self) -> np.ndarray:
        race = self.race
        if self._s is None:
            s, _ = self.track.to_frenet(race.x[:, self._p], s_hint=self._s_hint)
            self._s_hint = s
            return s
        return np.mod(race.x[:, self._s], self.track.length)

    def _poses(self) -> np.ndarray:
        """(n, 3) rows [x, y, psi] of the current state (a view of the refreshed buffer)."""
        np.take(self.race.x, self._kin_cols, axis=1, out=self._kin)
        return self._kin[:, :3]

    def _opponent_inputs(self) -> np.ndarray:
        """Every car's input row; the opponents' from their behaviour (the view is fresh: the
        kinematics buffer and the track s were refreshed by this control step)."""
        u = np.zeros((self.race.n, 2))
        if self.race.n > 1:
            u[1:] = self.opponents.inputs(self._view)
        return u

    def _ego_nominal(self) -> np.ndarray:
        """The ego's nominal [a, beta] (the kinematics buffer is fresh, see _control_step)."""
        if self.e2e:
            return self.local_planner.model_input(self._ego_pose, self._ego_v, self._plan)[0]
        full = self._kin
        return self._ego_lattice.model_input(full[0, :3], float(full[0, 3]), full[1:])

    def _filter(self, u_nom: np.ndarray, gamma: np.ndarray) -> FilterResult:
        race = self.race
        fallback = None
        if self.compiled.fallback_fn is not None:
            fallback = lambda: self.compiled.fallback_fn(race.x[0], race.theta[0]).full().ravel()  # noqa: E731
        n_opp = race.n - 1  # the opponents' rows see this step's states and track context
        self._opp_x[:n_opp] = race.x[1:]
        self._opp_theta[:n_opp] = race.theta[1:]
        if not self.filter_on:
            return self.filter.unfiltered(u_nom, self._barrier_rows)
        box = None
        if self._box is not None:  # this step's input bounds from the state bounds
            out = self._box_out
            self._box.native_box.batch(self._views["x0"], race.theta_filter, out=out)
            box = (out[0][0], out[1][0], out[2][0, 0] > 0.5)
        # The wall and opponent barriers are not affine in (a, beta): near h = 0 one
        # linearisation can miss, so the rows are refined at the solution (SQP).
        return self.filter.solve_sqp(
            u_nom, self._barrier_rows, gamma, self._sqp_iterations, fallback=fallback, box=box
        )

    def _barrier_rows(self, u_lin: np.ndarray):
        """(h, h_next, grad, active) of the ego's barrier rows, linearised at u_lin."""
        race = self.race  # the opponent buffers are refreshed by _filter
        self._u_lin[:] = u_lin  # a persistent buffer: the compiled call keeps its binding
        self._rows_fn.batch(
            self._views["x0"],
            self._u_lin,
            self._opp_x_flat,
            race.theta_filter,
            self._opp_theta_flat,
            self._params_all,
            out=[self._h, self._h_next, self._grad],
        )
        return (self._h[0], self._h_next[0], self._grad.reshape(-1, self.model.nu), self._active)

    def _collisions(self) -> bool:
        """Ego contact ends the episode; an opponent that hits a wall stops where it is."""
        race, world = self.race, self.world
        poses = self._poses()
        if race.n > 1:
            d = np.linalg.norm(poses[1:, :2] - poses[0, :2], axis=1)
            race.min_distance = min(race.min_distance, float(d.min()))
            # Cars farther apart than a footprint diagonal cannot touch: SAT only for the rest.
            close = np.flatnonzero(d <= self._footprint_diagonal) + 1
            if len(close) and np.any(
                rectangles_overlap(
                    poses[:1, :2],
                    poses[:1, 2],
                    poses[close, :2],
                    poses[close, 2],
                    world.car_length_m,
                    world.car_width_m,
                )
            ):
                race.opponent_collision = True
        # Exact footprint-boundary distance, for the cars whose footprint may reach a wall.
        s = self._track_s()
        i = self._idx(s)
        ey = (
            race.x[:, self._ey]
            if self._ey is not None
            else self.track.to_frenet(poses[:, :2], s_hint=s)[1]
        )
        # Lateral half-extent of each footprint across the track (exact for a straight track;
        # the 0.1 m slack covers curvature over a car length and the ey drift).
        epsi = poses[:, 2] - self._t_heading[i]
        reach = 0.5 * (
            world.car_length_m * np.abs(np.sin(epsi)) + world.car_width_m * np.abs(np.cos(epsi))
        )
        near = (ey + reach >= self._t_wl[i] - 0.1) | (-ey + reach >= self._t_wr[i] - 0.1)
        if near.any():
            idx = np.flatnonzero(near)
            clear = boundary_clearance(
                self.segments,
                poses[idx],
                s[idx],
                length=world.car_length_m,
                width=world.car_width_m,
            )
            contact = idx[clear.contact]
            race.crashed[contact[contact > 0]] = True
            if 0 in contact:
                race.wall_collision = True
        return race.wall_collision or race.opponent_collision

    def _reproject(self) -> None:
        """Frenet coordinates from the positions (once per decision: removes the drift)."""
        race = self.race
        if self._s is None:
            return
        s, ey = self.track.to_frenet(race.x[:, self._p], s_hint=self._s_hint)
        old = race.x[:, self._s]
        race.x[:, self._s] = old + self.track.ds(s, np.mod(old, self.track.length))
        race.x[:, self._ey] = ey
        self._s_hint = s

    # ------------------------------------------------------------------ race bookkeeping

    def _progress(self) -> np.ndarray:
        """Unwrapped arc length of every car (laps count)."""
        if self._s is not None:
            return self.race.x[:, self._s]
        return self._s_hint

    def _rank(self) -> int:
        p = self._progress()
        return 1 + int(np.sum(p[1:] > p[0]))

    def _reward(self, s_before: np.ndarray, done: bool) -> float:
        kind = self.compiled.spec.reward.kind
        p = self._progress()
        if kind == "dense_progress":
            return float((p[0] - s_before[0]) / self.track.length)
        if not done:
            return 0.0
        if kind == "win_lose":
            return 1.0 if self._rank() == 1 and not self._ego_crashed() else -1.0
        return float(np.sum(np.tanh((p[0] - p[1:]) / 5.0)))  # paper: sum tanh(d_fr / 5)

    def _ego_crashed(self) -> bool:
        return self.race.wall_collision or self.race.opponent_collision

    def _outcome(self, finished: bool) -> str:
        """The episode's outcome (one of OUTCOMES), once it is over."""
        race = self.race
        if race.opponent_collision:
            return "crashed_car"
        if race.wall_collision:
            return "crashed_wall"
        if finished:
            return "won" if self._rank() == 1 else "finished_not_first"
        return "timed_out"

    def _info(
        self, results: list[FilterResult], gamma, collided: bool, done: bool, finished: bool
    ) -> dict:
        race, last = self.race, results[-1]
        h_active = last.h[last.active] if last.active.any() else np.array([np.inf])
        ranks = race.rank_history
        outcome = self._outcome(finished) if done else None
        info = {
            "cost": float(collided),
            "collision": collided,
            "wall_collision": race.wall_collision,
            "opponent_collision": race.opponent_collision,
            # success: won the race (crossed the line first); win (the paper's): first at the
            # end, also when time runs out
            "success": outcome == "won",
            "outcome": outcome,
            "rank": self._rank(),
            "h": last.h.copy(),
            "h_min": float(h_active.min()),
            "slack": last.slack.copy(),
            "slack_max": float(max(r.slack.max(initial=0.0) for r in results)),
            "intervention": float(np.mean(self._interventions)),
            "qp_status": last.status,
            "qp_iterations": int(last.iterations),
            "qp_infeasible": int(sum(r.infeasible for r in results)),
            "qp_solves": len(results),
            "fallback": int(sum(r.fallback for r in results)),
            "gamma": np.asarray(last.gamma, dtype=float).copy(),
            "gamma_requested": np.asarray(gamma, dtype=float).copy(),
            "min_distance": race.min_distance,
            "steps": race.steps,
        }
        if done:
            overtakes = int(sum(max(a - b, 0) for a, b in zip(ranks[:-1], ranks[1:], strict=True)))
            info["episode_metrics"] = {
                "rank": float(self._rank()),
                "win": float(self._rank() == 1 and not collided),
                **{o: float(outcome == o) for o in OUTCOMES},
                "crashed": float(outcome in ("crashed_car", "crashed_wall")),
                "wall_collision": float(race.wall_collision),
                "opponent_collision": float(race.opponent_collision),
                "lap_completed": float(self._progress()[0] >= self.track.length),
                "lap_time_s": race.finish_time_s,
                "overtakes": float(overtakes),
            }
        return info

    # ------------------------------------------------------------------ observation

    def _observe(self) -> np.ndarray:
        race = self.race
        obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        s = self._track_s()
        i = self._idx(s)
        ey = race.x[:, self._ey] if self._ey is not None else np.zeros(race.n)
        epsi = race.x[:, self._psi] - self._t_heading[i]
        v = race.x[:, self._v]
        ahead = self._idx(s[0] + PREVIEW_M)
        obs[:6] = [
            v[0],
            ey[0],
            np.sin(epsi[0]),
            np.cos(epsi[0]),
            self._t_wl[i[0]],
            self._t_wr[i[0]],
        ]
        obs[6 : 6 + PREVIEW_M.size] = self._t_curv[ahead]
        obs[6 + PREVIEW_M.size : EGO_FEATURES] = self._t_rl[ahead] - ey[0]
        if race.n > 1:
            p = self._progress()
            ds = p[1:] - p[0]
            order = np.argsort(np.abs(ds), kind="stable")[: self.k_observed]
            k = 1 + order
            rows = np.column_stack(
                [
                    np.ones(order.size),
                    ds[order],
                    ey[k] - ey[0],
                    v[k] - v[0],
                    np.sin(epsi[k] - epsi[0]),
                    np.cos(epsi[k] - epsi[0]),
                ]
            )
            obs[EGO_FEATURES : EGO_FEATURES + rows.size] = rows.ravel()
        return obs

    def render(self):
        if self.render_mode != "rgb_array" or self.race is None:
            return None
        from asrl_cli.envs.render import draw_racing

        return draw_racing(self)
