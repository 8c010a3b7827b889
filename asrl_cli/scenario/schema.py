"""The scenario schema: pydantic models that are the DSL's documentation.

Every field carries a description (shown by `asrl schema` and in docs/dsl.md) and, where the paper
or the authors' code fixes a number, that number is the default with its source named.
Expressions are kept as strings here; `asrl_cli.model` compiles them to casadi.
Numbers must be finite (`.inf` and `.nan` are refused), and every count, size and horizon has
an upper bound from `limits`, quoted in its description.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from asrl_cli.scenario import limits
from asrl_cli.scenario.training import TrainConfig

DSL_VERSION = 1
"""The scenario format this code reads (`asrl: 1`)."""

Expression = Annotated[
    str | Annotated[float, Field(allow_inf_nan=True)] | int,
    Field(description="A math expression (see docs/dsl.md: names, + - * / ^, functions)."),
]


class Strict(BaseModel):
    """Base for all scenario models: unknown keys are errors, never silently ignored."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True, allow_inf_nan=False)


# ----------------------------------------------------------------------------- distributions


class Choice(Strict):
    """Pick one of the listed values uniformly, once per episode."""

    choice: list[float] = Field(
        min_length=1, description="Values to pick from (repeat a value to weight it)."
    )


class Uniform(Strict):
    """A real number drawn uniformly from [low, high] once per episode."""

    uniform: tuple[float, float] = Field(description="[low, high].")

    @model_validator(mode="after")
    def _ordered(self) -> Uniform:
        if self.uniform[0] > self.uniform[1]:
            raise ValueError("uniform: low must not exceed high")
        return self


class UniformInt(Strict):
    """An integer drawn uniformly from [low, high] (both included) once per episode."""

    uniform_int: tuple[int, int] = Field(description="[low, high], inclusive.")

    @model_validator(mode="after")
    def _ordered(self) -> UniformInt:
        if self.uniform_int[0] > self.uniform_int[1]:
            raise ValueError("uniform_int: low must not exceed high")
        return self


class NormalSpec(Strict):
    mean: float = Field(description="Mean.")
    std: float = Field(ge=0, description="Standard deviation.")


class Normal(Strict):
    """A real number drawn from a normal distribution once per episode, optionally clipped."""

    normal: NormalSpec
    clip: tuple[float, float] | None = Field(None, description="[low, high] clip of the sample.")


Sampled = float | Choice | Uniform | UniformInt | Normal
"""A number, or a distribution sampled at every reset."""


# ----------------------------------------------------------------------------- dynamics


VectorSize = Annotated[int, Field(ge=1, le=limits.MAX_VECTOR_SIZE)]
"""Size of one state or input vector."""


class Roles(Strict):
    """Which of a model's states the world reads: where a robot is, where it points, how fast.

    A role left out falls back to a conventional name: position `p`, velocity `v` if it has
    size 2, speed `v` if it has size 1; heading has no default. The built-in models declare
    theirs (`asrl_cli/model/library/`)."""

    position: str | None = Field(
        None,
        description="A state of size 2, the planar position in m: starts, goals, collisions, "
        "distances and observations use it (navigation and racing need one).",
    )
    velocity: str | None = Field(
        None,
        description="A state of size 2, the planar velocity in m/s: observed, and held at 0 in "
        "the nominal MPC's target.",
    )
    heading: str | None = Field(
        None,
        description="A state of size 1, the heading in rad: navigation starts face the goal, "
        "racing starts face along the track; its default MPC state weight is 0.",
    )
    speed: str | None = Field(
        None,
        description="A state of size 1, the forward speed in m/s along the heading: observed "
        "as a planar velocity when there is no velocity role (racing: the planners' speed).",
    )


class DynamicsModel(Strict):
    """A dynamics model written in the DSL: named state/input vectors and an ODE per state.

    A state of size 1 is a scalar in expressions and also a vector of one: `theta` and
    `theta[0]` are the same."""

    name: str | None = Field(None, description="Model name (informational).")
    state: dict[str, VectorSize] = Field(
        description="Ordered state vectors and their sizes, e.g. {p: 2, v: 2}; at most "
        f"{limits.MAX_STATE_DIM} states in all (the MPC is unrolled in generated C code, which "
        "grows with the cube of it).",
        min_length=1,
    )
    input: dict[str, VectorSize] = Field(
        description="Ordered input vectors and their sizes, e.g. {a: 2}; at most "
        f"{limits.MAX_INPUT_DIM} inputs in all.",
        min_length=1,
    )
    params: dict[str, float] = Field(
        default_factory=dict, description="Named constants used in `ode` and `bounds`."
    )
    ode: dict[str, Expression] = Field(
        description="Time derivative of each state vector (continuous time), as expressions of "
        "states, inputs and params."
    )
    bounds: dict[str, tuple[Expression, Expression]] = Field(
        default_factory=dict,
        description="[low, high] per state or input vector. Inputs are bounds of the safety QP "
        "and of every controller; states are clipped after each step.",
    )
    roles: Roles = Field(
        default_factory=Roles,
        description="Which states are the position, velocity, heading and speed (see Roles).",
    )
    integrator: Literal["euler", "rk4"] = Field("euler", description="Discretisation of `ode`.")
    dt_s: float | None = Field(
        None,
        gt=0,
        description="Integration step. Default: the world's step. A smaller one "
        "must divide it: the model then takes world dt / dt_s integration steps per step, at "
        f"most {limits.MAX_SUBSTEPS} (the step is unrolled symbolically).",
    )

    @model_validator(mode="after")
    def _dimensions(self) -> DynamicsModel:
        for what, sizes, most in (
            ("state", self.state, limits.MAX_STATE_DIM),
            ("input", self.input, limits.MAX_INPUT_DIM),
        ):
            if sum(sizes.values()) > most:
                raise ValueError(
                    f"{what} has {sum(sizes.values())} values in all; at most {most} are allowed"
                )
        return self


class DynamicsRef(Strict):
    """Use a built-in model (double_integrator, single_integrator, unicycle, kinematic_bicycle)
    or a file written in the same form, with parameter overrides."""

    model: str = Field(description="Built-in model name, or a path to a model YAML file.")
    params: dict[str, float] = Field(default_factory=dict, description="Overrides of model params.")


# ----------------------------------------------------------------------------- world


class CircleObstacle(Strict):
    """A disc no robot may enter: the ego's centre inside it is a collision."""

    p: tuple[Sampled, Sampled] = Field(
        description="Centre [x, y] in m; each a number or a distribution drawn per episode."
    )
    r: Sampled = Field(description="Radius in m (grow it by the robot's size), drawn per episode.")


class PolygonObstacle(Strict):
    """A polygon no robot may enter, e.g. a keep-out zone. In barriers it is its bounding circle
    (`obstacle.p` the vertices' mean, `obstacle.r` the farthest vertex from it)."""

    polygon: list[tuple[float, float]] = Field(
        min_length=3,
        max_length=limits.MAX_POLYGON_VERTICES,
        description="Vertices [[x, y], ...] in m, in order (either direction); at most "
        f"{limits.MAX_POLYGON_VERTICES} (each is tested for entry every step).",
    )
    offset: tuple[Sampled, Sampled] = Field(
        (0.0, 0.0), description="Shift [dx, dy] of every vertex, drawn per episode."
    )


Obstacle = CircleObstacle | PolygonObstacle


AgentCount = Annotated[int, Field(ge=2, le=limits.MAX_AGENTS)]
"""Robots of a navigation world, the ego included."""


class NavigationWorld(Strict):
    """The paper's multi-robot navigation plane (reference notes section 2)."""

    kind: Literal["navigation"]
    # The world's side of the scenario's checks: its agents block and its rewards (the first
    # is the default), so the validator reads them instead of branching on the kind.
    agents_are: ClassVar[str] = "ego and others"
    reward_kinds: ClassVar[tuple[str, ...]] = ("progress",)
    arena_m: float = Field(
        30.0, gt=0, description="Starts and goals lie on the border of [0, arena_m]^2 (notes 2.2)."
    )
    dt_s: float = Field(0.1, gt=0, description="Simulation step (notes 2.1).")
    timeout_steps: int = Field(
        150,
        gt=0,
        le=limits.MAX_EPISODE_STEPS,
        description=f"Episode length in simulation steps (at most {limits.MAX_EPISODE_STEPS:,}).",
    )
    frame_skip: int = Field(
        3,
        ge=1,
        le=limits.MAX_FRAME_SKIP,
        description="Simulation steps per agent decision (RL step).",
    )
    n_agents: AgentCount | UniformInt = Field(
        UniformInt(uniform_int=(3, 7)),
        description="Number of robots including the ego, sampled per episode (notes 2.1); 2 to "
        f"{limits.MAX_AGENTS}: QP rows, observations and the filters' generated C code grow with "
        "its square (10 robots: 110 s of one-time C compilation and 0.7 GB; 20: 400 s, 4.6 GB).",
    )
    max_agents: AgentCount | None = Field(
        None,
        description="Upper bound used to size observations and QP rows "
        "(default: the largest n_agents). reset(options={'n_agents': n}) may not exceed it.",
    )
    start_separation_m: float = Field(8.0, ge=0, description="Minimum distance between starts.")
    goal_separation_m: float = Field(8.0, ge=0, description="Minimum distance between goals.")
    goal_distance_from_start_m: float = Field(
        15.0, ge=0, description="Minimum distance of a goal from its own start."
    )
    collision_distance_m: float = Field(
        5.0, gt=0, description="Ego collision when centres are closer than this (notes 2.1)."
    )
    goal_tolerance_m: float = Field(1.0, gt=0, description="Success within this distance.")
    action_noise: float = Field(
        0.001, ge=0, description="Every robot's input gets U(-n/2, n/2) noise (notes 2.1)."
    )
    sample_tries: int = Field(
        100,
        ge=1,
        le=limits.MAX_SAMPLE_TRIES,
        description="Rejection-sampling tries per start/goal.",
    )
    obstacles: list[Obstacle] = Field(
        default_factory=list,
        max_length=limits.MAX_OBSTACLES,
        description="Static obstacles, placed per episode: drawn in renders, observed (see "
        "observation.obstacles), an ego inside one collides, and barriers with `for_each: "
        f"obstacle` get one row per obstacle; at most {limits.MAX_OBSTACLES} (each is a QP row "
        "of every obstacle barrier and 4 observation values).",
    )
    obstacle_clearance_m: float = Field(
        1.0, ge=0, description="Starts and goals lie at least this far outside every obstacle."
    )

    @model_validator(mode="after")
    def _agent_range(self) -> NavigationWorld:
        if isinstance(self.n_agents, UniformInt):
            lo, hi = self.n_agents.uniform_int
            if lo < 2 or hi > limits.MAX_AGENTS:
                raise ValueError(
                    f"n_agents: uniform_int must lie within [2, {limits.MAX_AGENTS}], "
                    f"got [{lo}, {hi}]"
                )
        return self


class RacingStart(Strict):
    """Where cars start (paper appendix; authors' reset 'section0.0-0.4_back')."""

    section: tuple[float, float] = Field(
        (0.0, 0.4), description="Lap fraction range of the front car's start (paper: first 40 %)."
    )
    gap_m: tuple[float, float] = Field((3.0, 4.0), description="Gap between consecutive cars.")
    lateral_m: float = Field(
        0.33, ge=0, description="Cars alternate +-this lateral offset (authors: 1/3 m)."
    )
    ego: Literal["back", "front", "random"] = Field(
        "back", description="Ego's place in the queue (paper: behind the opponents)."
    )


class TrackChoice(Strict):
    """Tracks to draw one of per episode, seeded by the episode's seed (so an episode is still
    a function of scenario, controller and seed). Every listed track is loaded, with its
    raceline, when the env is built; the observation does not depend on the track. `reset`
    names the episode's track in its info (`info["track"]`)."""

    choice: list[str] = Field(
        min_length=1,
        max_length=limits.MAX_TRACK_CHOICES,
        description="Track files (relative to the scenario) or shipped names, at most "
        f"{limits.MAX_TRACK_CHOICES}; a track may be listed more than once.",
    )
    weights: list[Annotated[float, Field(gt=0)]] | None = Field(
        None,
        description="Relative draw weights, one per listed track (default: equal).",
    )

    @model_validator(mode="after")
    def _one_weight_per_track(self) -> TrackChoice:
        if self.weights is not None and len(self.weights) != len(self.choice):
            raise ValueError(
                f"{len(self.weights)} weights for {len(self.choice)} tracks: give one per track"
            )
        return self

    def probabilities(self) -> list[float]:
        """The draw probability of each listed track."""
        weights = self.weights or [1.0] * len(self.choice)
        return [w / sum(weights) for w in weights]


class RacingWorld(Strict):
    """Multi-agent racing on a track (paper appendix; reference notes section 3).

    Each control step the world writes the track context of every car into any model or
    barrier parameter with these names: `track_heading` and `track_curvature` (of the
    centerline at the arc length `track_s`, a table knot at most 5 cm behind the car's s, as
    unwrapped as the car's own `s`), `width_left` and `width_right` (distance of the
    boundaries there). `track_curvature` and `width_left_rate` / `width_right_rate` are the
    mean curvature and width slopes from that knot to where the car's s will be after one
    control step, so `track_heading + track_curvature * (s - track_s)` and `width_left +
    width_left_rate * (s - track_s)` are the heading and width at the car now and after the
    step (exact on arcs); the shipped car model and wall barriers use them."""

    kind: Literal["racing"]
    agents_are: ClassVar[str] = "ego and opponents"
    reward_kinds: ClassVar[tuple[str, ...]] = ("relative_progress", "dense_progress", "win_lose")
    track: str | TrackChoice = Field(
        description="Track file (relative to the scenario) or shipped name; or "
        "`{choice: [a, b, ...], weights: [...]}` to draw one per episode (seeded by the "
        "episode's seed; `weights` optional, default equal)."
    )
    dt_s: float = Field(0.01, gt=0, description="Simulation step (paper: 100 Hz, RK4).")
    control_period_s: float = Field(
        0.02, gt=0, description="Planners and the safety filter act at this period (paper)."
    )
    rl_step_s: float = Field(0.1, gt=0, description="Ego decision period (paper: 0.1 s).")
    timeout_s: float = Field(
        15.0,
        gt=0,
        description="Episode length (paper: 15 s); timeout_s / dt_s is at most "
        f"{limits.MAX_EPISODE_STEPS:,} simulation steps.",
    )
    start: RacingStart = Field(default_factory=RacingStart)
    raceline_margin_m: float = Field(
        0.35,
        ge=0,
        description="Boundary clearance of the computed raceline (if the track file has none).",
    )
    raceline_v_max_mps: float = Field(
        8.0, gt=0, description="Top speed of the raceline profile (authors' raceline: 8 m/s)."
    )
    raceline_a_lat_mps2: float = Field(
        5.0, gt=0, description="Lateral acceleration limit of the raceline velocity profile."
    )
    car_length_m: float = Field(0.58, gt=0, description="Footprint length (F1TENTH).")
    car_width_m: float = Field(0.31, gt=0, description="Footprint width (F1TENTH).")
    lidar_beams: int = Field(
        1080,
        ge=3,
        le=limits.MAX_LIDAR_BEAMS,
        description="LiDAR beams, for planners that use it (each is ray-cast every control step).",
    )
    lidar_fov_rad: float = Field(4.7, gt=0, description="LiDAR field of view (F1TENTH).")

    @model_validator(mode="after")
    def _periods(self) -> RacingWorld:
        steps = self.timeout_s / self.dt_s
        if steps > limits.MAX_EPISODE_STEPS:
            raise ValueError(
                f"timeout_s / dt_s = {steps:,.0f} simulation steps; at most "
                f"{limits.MAX_EPISODE_STEPS:,} are allowed"
            )
        for name, period in (
            ("control_period_s", self.control_period_s),
            ("rl_step_s", self.rl_step_s),
        ):
            k = round(period / self.dt_s)
            if k < 1 or abs(k * self.dt_s - period) > 1e-9:
                raise ValueError(f"{name} must be a multiple of dt_s = {self.dt_s}")
        k = round(self.rl_step_s / self.control_period_s)
        if abs(k * self.control_period_s - self.rl_step_s) > 1e-9:
            raise ValueError("rl_step_s must be a multiple of control_period_s")
        return self


World = Annotated[NavigationWorld | RacingWorld, Field(discriminator="kind")]


# ----------------------------------------------------------------------------- agents


class Nominal(Strict):
    """The built-in nominal controller: a linear MPC on the model linearised at the current
    state (A, B frozen over the horizon, as in the authors' code)."""

    kind: Literal["mpc"] = "mpc"
    target: Literal["goal", "waypoint"] = Field(
        "goal",
        description="goal: drive to the agent's goal (ablation mode). waypoint: the policy "
        "chooses a waypoint offset in [-1, 1]^2 x waypoint_range_m (end-to-end mode).",
    )
    horizon: int = Field(
        12,
        ge=1,
        le=limits.MAX_MPC_HORIZON,
        description="MPC horizon in steps (notes 2.5: ego 10, others 12); at most "
        f"{limits.MAX_MPC_HORIZON}: it is unrolled in generated C code.",
    )
    state_weights: list[float] | None = Field(
        None,
        description="Diagonal of Q, one weight per state component. Default from the model's "
        "roles: 10 on the position, 0 on the heading, 1 elsewhere (the paper's [10, 10, 1, 1] "
        "for the double integrator).",
    )
    input_weight: float = Field(0.02, gt=0, description="R = input_weight * I (paper appendix).")
    constrained: bool = Field(
        False,
        description="False: the unconstrained LQ problem (Riccati), its first input saturated "
        "at the input bounds. True: the model's input and state bounds hold over the whole "
        "horizon, a QP per robot solved by osqp, as the authors' MPC (notes 2.5); slower.",
    )
    waypoint_range_m: float = Field(1.0, gt=0, description="Waypoint box half-size (notes 2.5).")
    waypoint_residual: bool = Field(
        False,
        description="waypoint target: the action is added to the built-in waypoint (towards "
        "the goal, at most waypoint_range_m away) and the sum clipped to the box, so a zero "
        "action drives to the goal and the policy learns corrections. False: the action is the "
        "offset itself, as in the authors' code (notes 2.5).",
    )

    @model_validator(mode="after")
    def _residual_needs_waypoint(self) -> Nominal:
        if self.waypoint_residual and self.target != "waypoint":
            raise ValueError(
                "waypoint_residual corrects the policy's waypoint: it needs target: waypoint "
                f"(here target: {self.target})"
            )
        return self


class AgentSafety(Strict):
    """Which barriers an agent enforces, and with which parameters."""

    barriers: list[str] = Field(default_factory=list, description="Names from safety.barriers.")
    filter: bool = Field(
        True,
        description="Ego only. false: no safety layer, the nominal input is applied as it is "
        "(the safe-RL baselines' setting; the action has no gamma head). The barriers are "
        "still evaluated and reported (info['h'], min_h); qp_status reads 'filter off'.",
    )
    gamma: float | None = Field(
        None, gt=0, le=1, description="Fixed gamma for a non-ego agent (notes 2.3: 0.8)."
    )
    params: dict[str, Sampled] = Field(
        default_factory=dict,
        description="Overrides of barrier params for this agent, sampled per agent per episode.",
    )
    active_if: Expression | None = Field(
        None,
        description="Condition over the sampled params: the filter is used only if true "
        "(e.g. 'D_s > 0': robots with D_s = 0 are not reactive).",
    )
    filter_model: dict[str, float] = Field(
        default_factory=dict,
        description="Param overrides of the model the ego's filter predicts itself with "
        "(`filter_dynamics`, default the agent's own). The state-bound rows and, unless "
        "`barrier_model` says otherwise, the barrier rows use it. Shipped navigation: kd 0.04, "
        "ka 0.1 against the true 0.06, 0.08, the values of the authors' CBF model (notes 2.1).",
    )
    filter_dynamics: str | None = Field(
        None,
        description="A key of `dynamics:` or a built-in model: the model the ego's filter "
        "predicts itself with, with the agent's states and inputs (default: the agent's own "
        "dynamics). Its params start from the agent's (by name), then `filter_model` applies.",
    )
    barrier_model: dict[str, float] = Field(
        default_factory=dict,
        description="Param overrides for the barrier rows' prediction only, applied to the "
        "ego's filter model and to every neighbour's model (default none: barrier rows and "
        "state-bound rows predict with the one filter model). The authors' ego QP predicts "
        "its barrier rows with a pure double integrator (kd 0, ka 0: neighbours at constant "
        "velocity) but its velocity rows with kd 0.04, ka 0.1 (notes 2.6).",
    )
    objective: Literal["nominal_input", "predicted_state"] = Field(
        "nominal_input",
        description="Ego only. nominal_input: the QP keeps the input close to the nominal "
        "controller's (saturated) first input. predicted_state: close to the input with which "
        "the filter model reaches the nominal controller's predicted next state (least "
        "squares); the authors' objective ||x1 - x_nom,1||^2 (notes 2.6) has the same "
        "minimiser when the filter model's input matrix is a multiple of the identity (the "
        "navigation robots).",
    )


class Agent(Strict):
    dynamics: str = Field(description="A key of `dynamics:` or a built-in model name.")
    params: dict[str, Sampled] = Field(
        default_factory=dict, description="Dynamics param overrides."
    )
    nominal: Nominal = Field(default_factory=Nominal)
    safety: AgentSafety = Field(default_factory=AgentSafety)


class OthersBehaviour(Strict):
    """How navigation's other robots choose their inputs."""

    planner: str = Field(
        "mpc_cbf",
        description="A registered navigation behaviour (asrl_cli/behaviours/registry.py): "
        "mpc_cbf, the MPC of `nominal` to the robot's goal projected by its own barriers "
        "(`safety`) at its fixed gamma (the paper's other robots).",
    )


class OtherRobots(Agent):
    behaviour: OthersBehaviour = Field(default_factory=OthersBehaviour)


class Agents(Strict):
    """Navigation: the ego and the other robots."""

    world_kind: ClassVar[str] = "navigation"
    ego: Agent = Field(description="The agent driven by the policy.")
    others: OtherRobots = Field(description="The other robots (count from world.n_agents - 1).")


class RacingNominal(Strict):
    """The ego's built-in low level in racing."""

    kind: Literal["local_plan", "lattice"] = Field(
        "local_plan",
        description="local_plan: the policy's action is a Frenet local plan (lateral offset, "
        "target speed; end-to-end mode). lattice: the lattice planner drives and the policy "
        "chooses only gamma (ablation mode).",
    )
    lookahead_min_m: float = Field(0.5, gt=0, description="l_min of l(v) (paper appendix).")
    lookahead_max_m: float = Field(1.5, gt=0, description="l_max of l(v) (paper appendix).")
    lookahead_scale_mps: float = Field(8.0, gt=0, description="l_scale of l(v) (paper).")
    v_max_mps: float = Field(8.0, gt=0, description="Target speed at action +1 (authors: 8).")
    lateral: Literal["offset", "centerline"] = Field(
        "offset",
        description="local_plan's first action. offset: the target's lateral offset (the paper's "
        "e_f, +1 leftmost). centerline: ignored, every target on the centreline, so the policy "
        "chooses only the speed; the authors' action did this in effect (its offset moved the "
        "goal along the track, reference notes 3.5).",
    )
    replan_every_steps: int = Field(
        5, ge=1, le=limits.MAX_EPISODE_STEPS, description="Lattice replanning, in control steps."
    )


class RacingEgo(Strict):
    dynamics: str = Field(description="A key of `dynamics:` or a built-in model name.")
    params: dict[str, Sampled] = Field(default_factory=dict, description="Dynamics overrides.")
    nominal: RacingNominal = Field(default_factory=RacingNominal)
    safety: AgentSafety = Field(default_factory=AgentSafety)


class OpponentBehaviour(Strict):
    """An opponent planner (they ignore the ego, as the authors' opponents do)."""

    planner: str = Field(
        "pure_pursuit",
        description="A registered racing behaviour (asrl_cli/behaviours/registry.py): "
        "pure_pursuit of the raceline, follow_the_gap on a LiDAR scan, or the lattice planner.",
    )
    speed_scale: Sampled = Field(
        Normal(normal=NormalSpec(mean=0.6, std=0.05), clip=(0.0, 1.0)),
        description="Factor on the raceline speed, drawn per opponent per episode (paper: "
        "N(0.6, 0.05)).",
    )


class Opponents(Strict):
    count: int = Field(
        2,
        ge=0,
        le=limits.MAX_AGENTS,
        description=f"Number of opponents (paper training: 2; at most {limits.MAX_AGENTS}).",
    )
    max_count: int | None = Field(
        None,
        ge=0,
        le=limits.MAX_AGENTS,
        description="Sizes observations and QP rows (default: count); "
        "reset(options={'n_opponents': n}) may go up to it.",
    )
    dynamics: str = Field(description="A key of `dynamics:` or a built-in model name.")
    params: dict[str, Sampled] = Field(default_factory=dict, description="Dynamics overrides.")
    behaviour: OpponentBehaviour = Field(default_factory=OpponentBehaviour)


class RacingAgents(Strict):
    """Racing: the ego and its opponents."""

    world_kind: ClassVar[str] = "racing"
    ego: RacingEgo
    opponents: Opponents


# ----------------------------------------------------------------------------- safety


class ClassKForm(Strict):
    """A class-K function alpha of the discrete CBF condition h(x+) >= h(x) - alpha(h(x)), with
    the group's coefficient gamma (fixed, OD-CBF or the policy's) as its parameter.

    Each form is checked where it is used, for every gamma it can take, on a grid of h in
    [-h_max, h_max]: alpha(0) = 0, alpha increasing with alpha(h) > 0 for h > 0 and < 0 for
    h < 0 (outside the safe set it pulls h back), and alpha(h) <= h for h >= 0 (in discrete
    time a larger decrease could step out of the safe set). A form that fails is refused with
    its position. The filter uses alpha clipped to [-|h|, |h|]: a no-op wherever the check
    passed, and beyond h_max it keeps h(x+) >= 0 on feasible steps."""

    form: Literal["linear", "power", "exponential", "expression"] = Field(
        "linear",
        description="linear: alpha(h) = gamma * h (the paper's). power: gamma * sign(h) * "
        "|h|^exponent. exponential: gamma * sign(h) * (1 - exp(-rate * |h|)) / rate (slope gamma "
        "at the boundary, at most gamma / rate far from it). expression: `alpha`, written in h "
        "and gamma. OD-CBF needs gamma to enter alpha linearly (every form but some expressions).",
    )
    exponent: float | None = Field(
        None, gt=0, description="power: the exponent (1 is linear; below 1 fails alpha(h) <= h)."
    )
    rate: float | None = Field(None, gt=0, description="exponential: the rate, 1 / units of h.")
    alpha: Expression | None = Field(
        None,
        description="expression: alpha in terms of `h` and `gamma`, e.g. 'gamma * h * abs(h)'.",
    )
    h_max: float = Field(
        10.0,
        gt=0,
        description="The form is checked on h in [-h_max, h_max]: the largest |h| of the "
        "group's barriers that the form must be right for (e.g. gamma * h^3 <= h needs "
        "gamma * h_max^2 <= 1).",
    )


class InnerClassK(ClassKForm):
    """The class-K term of one inner order of a higher-order barrier, with its own fixed gamma
    (the policy and OD-CBF set only the last order's, the barrier's group)."""

    gamma: float = Field(
        1.0,
        gt=0,
        le=1,
        description="Its coefficient. 1 keeps the safe set largest: psi_1 = h(x+), the next "
        "step's h; smaller values start braking earlier.",
    )


class Barrier(Strict):
    """A control barrier function h >= 0 on the safe set, written as an expression.

    Inside `h`, `ego` is the agent that enforces the barrier, `other` the neighbour when
    `for_each: other` is set, and `obstacle` (`obstacle.p`, `obstacle.r`) the static obstacle
    with `for_each: obstacle`. The filter enforces h(x+) >= h(x) - alpha(h(x)), with the
    class-K form alpha of the barrier's gamma group (linear: alpha(h) = gamma * h)."""

    name: str = Field(description="Name used by agents' safety.barriers and in diagnostics.")
    h: Expression = Field(description="The barrier value.")
    where: dict[str, Expression] = Field(
        default_factory=dict, description="Named sub-expressions, evaluated in order."
    )
    params: dict[str, float] = Field(default_factory=dict, description="Default parameter values.")
    for_each: Literal["other", "obstacle"] | None = Field(
        None,
        description="'other': one constraint per neighbour; 'obstacle': one per static obstacle "
        "of the world, which `h` reads as `obstacle.p` (centre) and `obstacle.r` (radius); "
        "omitted: a single constraint.",
    )
    gamma: str = Field("default", description="The gamma group (safety dimension) it belongs to.")
    order: int = Field(
        1,
        ge=1,
        le=limits.MAX_BARRIER_ORDER,
        description=f"The barrier's relative degree under the filter's model (at most "
        f"{limits.MAX_BARRIER_ORDER}): the steps the "
        "input needs to reach h (a distance under a double integrator with euler: 2). Order m "
        "is the discrete high-order CBF: psi_0 = h, psi_k(x) = psi_(k-1)(x+) - psi_(k-1)(x) + "
        "alpha_k(psi_(k-1)(x)), and the filter enforces the group's class-K condition on "
        "psi_(m-1); h >= 0 then holds on feasible steps from states where every psi_k >= 0.",
    )
    inner: list[InnerClassK] = Field(
        default_factory=list,
        max_length=limits.MAX_BARRIER_ORDER - 1,
        description="The class-K terms alpha_1 .. alpha_(order-1), one per inner order "
        "(missing ones: linear with gamma 1).",
    )
    robust_margin: float = Field(
        0.0,
        ge=0,
        description="Tightens the filter's condition to h(x+) - h(x) + alpha(h(x)) >= "
        "robust_margin (units of h; 0: the paper's condition), so that a one-step "
        "prediction error up to this size still leaves h >= 0 (a robust CBF's margin). Its "
        "use: the filter model's one-step prediction misses the simulator by a little, and "
        "h rides at 0 where the nominal input presses against the barrier.",
    )


class ClassK(ClassKForm):
    """The class-K function of the discrete CBF condition and how gamma is chosen.

    `form` and its keys apply to every gamma group; `groups` gives single groups their own."""

    gamma: Literal["fixed", "optimal_decay", "adaptive"] = Field(
        "adaptive",
        description="fixed: S-CBF with `value`. optimal_decay: OD-CBF (Zeng et al. 2021), gamma "
        "is a QP variable in `range` penalised towards `value`. adaptive: the policy outputs "
        "gamma per group in [-1, 1], mapped onto `range`.",
    )
    value: float | None = Field(
        None, gt=0, le=1, description="gamma for fixed / nominal gamma for OD-CBF."
    )
    range: tuple[float, float] = Field(
        (0.01, 1.0), description="[gamma_min, gamma_max] (authors' configs: [0.01, 1.0])."
    )
    decay_penalty: float = Field(
        1e4, ge=0, description="OD-CBF weight of (gamma - value)^2 (authors' racing value 1e4)."
    )
    groups: dict[str, ClassKForm] = Field(
        default_factory=dict,
        max_length=limits.MAX_BARRIERS,
        description="A class-K form per gamma group (a barrier's `gamma:`), instead of the one "
        "above, e.g. {keep_out: {form: power, exponent: 3, h_max: 1}}. gamma and range stay "
        "shared.",
    )

    @model_validator(mode="after")
    def _consistent(self) -> ClassK:
        lo, hi = self.range
        if not 0 < lo <= hi <= 1:
            raise ValueError(f"range must satisfy 0 < low <= high <= 1, got [{lo}, {hi}]")
        if self.gamma in ("fixed", "optimal_decay") and self.value is None:
            raise ValueError(f"gamma: {self.gamma} needs `value`")
        return self


class Infeasible(Strict):
    """What the filter does when the barrier constraints cannot all hold."""

    policy: Literal["slack", "brake", "raise"] = Field(
        "slack",
        description="slack: soften the violated rows with an L1 penalty (reported in info). "
        "brake: apply `fallback`. raise: stop the episode with an error.",
    )
    slack_penalty: float = Field(
        100.0,
        gt=0,
        description="L1 price of each barrier row's violation. Rows are scaled to a unit "
        "gradient in u, so the violation is measured in input units; the penalty is exact (no "
        "slack whenever the constraints can hold) once it exceeds the rows' multipliers, which "
        "for ||u - u_nom||^2 are at most about 2 x the diameter of the input box.",
    )
    fallback: dict[str, Expression] = Field(
        default_factory=dict,
        description="Input per input vector for policy 'brake', as expressions of the state "
        "(default: zero input).",
    )


class Solver(Strict):
    """Settings of the safety QP. Steps where the nominal input already meets every barrier row
    need no QP; with one or two inputs, up to 12 rows and a fixed or adaptive gamma, a feasible QP
    is solved exactly by enumerating active sets; osqp solves the rest (slacks, OD-CBF)."""

    eps_abs: float = Field(1e-5, gt=0, description="osqp absolute tolerance.")
    eps_rel: float = Field(1e-5, gt=0, description="osqp relative tolerance.")
    max_iter: int = Field(
        4000,
        gt=0,
        le=limits.MAX_SOLVER_ITERATIONS,
        description="osqp iteration limit (then: infeasible policy).",
    )
    rho: float = Field(1.0, gt=0, description="osqp ADMM step (1.0 halved iterations here).")
    polish: bool = Field(True, description="osqp solution polishing (exact active-set solve).")
    sqp_iterations: int = Field(
        0,
        ge=0,
        le=limits.MAX_SQP_ITERATIONS,
        description="Re-linearise barrier rows at the last solution this many times "
        "(useful only when h(f(x, u)) is not affine in u).",
    )


class Safety(Strict):
    barriers: list[Barrier] = Field(
        min_length=1,
        max_length=limits.MAX_BARRIERS,
        description=f"The barriers (at most {limits.MAX_BARRIERS}; each is compiled to C).",
    )
    class_k: ClassK = Field(default_factory=ClassK)
    other_prediction: Literal["zero_input", "static"] = Field(
        "zero_input",
        description="How the filter predicts neighbours over one step: their own model with "
        "zero input (constant velocity for a drag-free double integrator) or not moving.",
    )
    input_weights: list[float] | None = Field(
        None, description="Diagonal W of ||u - u_nom||^2_W (default identity)."
    )
    infeasible: Infeasible = Field(default_factory=Infeasible)
    solver: Solver = Field(default_factory=Solver)


# ----------------------------------------------------------------------------- task


class Observation(Strict):
    neighbours: int | None = Field(
        None,
        ge=0,
        le=limits.MAX_NEIGHBOURS,
        description="k closest agents observed (default: navigation max_agents - 1, racing "
        "max_count; racing orders opponents by track distance). Rows are zero-padded and carry "
        "a 1/0 presence flag.",
    )
    obstacles: int | None = Field(
        None,
        ge=0,
        le=limits.MAX_OBSTACLES,
        description="Navigation: k closest obstacles observed as rows [present, dx, dy, r] "
        "after the neighbours (default: all of world.obstacles; none without obstacles).",
    )


class Reward(Strict):
    kind: Literal["progress", "relative_progress", "dense_progress", "win_lose"] | None = Field(
        None,
        description="Navigation: progress = distance to goal gained / initial distance (paper). "
        "Racing: relative_progress = sum over opponents of tanh(ds / 5) at the episode's end "
        "(paper); dense_progress = own progress per step / lap length; win_lose = +1 for "
        "finishing first, -1 otherwise, at the end. Default: the paper's reward of the world, "
        "progress in navigation, relative_progress in racing.",
    )


class Scenario(Strict):
    """A complete experiment: world, agents, dynamics, barriers and task."""

    asrl: Literal[1] = Field(description="DSL version (this asrl reads version 1).")
    name: str = Field(description="Scenario name (used in run directory names).")
    description: str = Field("", description="Free text for people.")
    files_relative_to: str | None = Field(
        None,
        description="The folder that relative file paths in this scenario (track and model "
        "files) are read from; unset: this file's folder. `asrl train` writes it into a run's "
        "`scenario.yaml`, so that copy reads the files the original named.",
    )
    world: World
    dynamics: dict[str, DynamicsRef | DynamicsModel] = Field(
        default_factory=dict,
        description="Named dynamics: a built-in with overrides, or a model written inline.",
    )
    agents: Agents | RacingAgents
    safety: Safety
    observation: Observation = Field(default_factory=Observation)
    reward: Reward = Field(default_factory=Reward, validate_default=True)
    training: TrainConfig = Field(
        default_factory=TrainConfig, description="Hyperparameters of `asrl train` (paper values)."
    )

    # Field validators, not one model validator, so that a mismatch is reported where it is
    # written (the agents or reward block), not at the document's first line. `world` is
    # declared before both, so it is in info.data when it validated.
    @field_validator("agents")
    @classmethod
    def _agents_fit_world(
        cls, agents: Agents | RacingAgents, info: ValidationInfo
    ) -> Agents | RacingAgents:
        world = info.data.get("world")
        if world is not None and agents.world_kind != world.kind:
            raise ValueError(f"a {world.kind} world has agents: {world.agents_are}")
        return agents

    @field_validator("reward")
    @classmethod
    def _reward_fits_world(cls, reward: Reward, info: ValidationInfo) -> Reward:
        world = info.data.get("world")
        if world is None:
            return reward
        if reward.kind is None:
            return reward.model_copy(update={"kind": world.reward_kinds[0]})
        if reward.kind not in world.reward_kinds:
            *first, last = world.reward_kinds
            allowed = f"{', '.join(first)} or {last}" if first else last
            raise ValueError(f"kind for a {world.kind} world: {allowed}, got {reward.kind!r}")
        return reward
