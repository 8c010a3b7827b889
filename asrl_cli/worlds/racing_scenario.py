"""Racing scenario -> CompiledRacing: car models at the simulation and the control step, the
ego's barriers (walls, opponents) with their gamma groups, and the track with its raceline
(the racing row of the `DOMAINS` table)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from asrl_cli.behaviours.registry import check_behaviour
from asrl_cli.behaviours.vehicle_control import VEHICLE_LIMIT_PARAMS
from asrl_cli.model.barriers import (
    StateBoundRows,
    compile_state_bounds,
)
from asrl_cli.model.classk_forms import CompiledForm
from asrl_cli.model.compile import (
    AgentSafetyPlan,
    agent_plan,
    class_k_forms,
    compile_barriers,
    fallback_function,
    filter_model_for,
    model_resolver,
)
from asrl_cli.model.context import CompileContext
from asrl_cli.model.dynamics import CompiledModel
from asrl_cli.scenario.errors import Problem
from asrl_cli.scenario.loader import path_to_str
from asrl_cli.scenario.registry import LoadedScenario
from asrl_cli.scenario.schema import TrackChoice
from asrl_cli.worlds.track import TrackError
from asrl_cli.worlds.track_files import load_track, resolve_track, shipped_tracks

CAR_ROLES = ("position", "heading", "speed")
CAR_INPUTS = {"a": 1, "beta": 1}
TRACK_CONTEXT = (
    "track_heading",
    "track_curvature",
    "track_s",
    "width_left",
    "width_right",
    "width_left_rate",
    "width_right_rate",
)


@dataclass(eq=False)
class CompiledRacing:
    loaded: LoadedScenario
    model: CompiledModel  # the ego's car at the simulation step
    opponent_model: CompiledModel
    filter_model: CompiledModel  # the ego's car over one control period, for the CBF-QP
    ego_plan: AgentSafetyPlan
    gamma_groups: list[str]
    max_opponents: int
    fallback_fn: ca.Function | None
    track_paths: list[Path]  # world.track, or every entry of its choice
    forms: dict[str, CompiledForm] = field(default_factory=dict)  # class-K form per gamma group
    state_bounds: StateBoundRows | None = None  # the ego filter's state-bound rows
    # Of a choice of 2 or more, one per track_paths entry (None: one track, nothing drawn).
    track_probabilities: list[float] | None = None

    @property
    def spec(self):
        return self.loaded.spec

    @property
    def name(self) -> str:
        return self.loaded.spec.name

    @property
    def track_path(self) -> Path:
        """The track (the first one of a choice)."""
        return self.track_paths[0]

    def track_and_raceline(self):
        """The track and its raceline (the first ones of a choice)."""
        return self.tracks_and_racelines()[0]

    def tracks_and_racelines(self) -> list:
        """[(track, raceline)] of every track the scenario races on, loaded once per process."""
        world = self.spec.world
        return [
            load_track(
                str(path),
                world.raceline_margin_m,
                world.raceline_v_max_mps,
                world.raceline_a_lat_mps2,
            )
            for path in self.track_paths
        ]


def compile_racing(loaded: LoadedScenario) -> CompiledRacing:
    """Build the cars, the ego's barriers and the track; all problems are raised together as
    ScenarioError."""
    spec, world = loaded.spec, loaded.spec.world
    ctx = CompileContext(loaded.doc.marks)
    model_for = model_resolver(spec, ctx, loaded.base_dir, world.dt_s)
    agents = spec.agents
    track_paths = _racing_tracks(loaded, ctx)
    ego = model_for(agents.ego.dynamics, "ego")
    opponent = model_for(agents.opponents.dynamics, "opponents")
    ego_filter = model_for(agents.ego.dynamics, "ego", world.control_period_s)
    opponent_filter = model_for(agents.opponents.dynamics, "opponents", world.control_period_s)
    ego_filter = filter_model_for(
        agents.ego, "ego", ego_filter, opponent_filter, model_for, ctx, dt=world.control_period_s
    )
    if agents.ego.safety.objective != "nominal_input":
        ctx.error(
            ("agents", "ego", "safety", "objective"),
            "racing planners predict no next state: the objective is nominal_input",
        )
    for role, model in (("ego", ego), ("opponents", opponent)):
        if model is not None:
            _check_car(model, role, ctx)
    planner = agents.opponents.behaviour.planner
    check_behaviour(ctx, ("agents", "opponents", "behaviour", "planner"), planner, "racing")
    for role, agent in (("ego", agents.ego), ("opponents", agents.opponents)):
        for key, value in agent.params.items():
            if key in VEHICLE_LIMIT_PARAMS and not isinstance(value, int | float):
                ctx.error(
                    ("agents", role, "params", key),
                    "the planners' vehicle limits come from the car's params, fixed per "
                    f"scenario: give {key} a number, not a distribution",
                )
    if None in (ego, opponent, ego_filter, opponent_filter) or ctx.problems:
        ctx.raise_if_any()
    for role, agent in (("ego", agents.ego), ("opponents", agents.opponents)):
        ctx.guard(
            ("agents", role, "params"), lambda a=agent: ego.params({k: 0.0 for k in a.params})
        )
    by_name = {b.name: (i, b) for i, b in enumerate(spec.safety.barriers)}
    barriers = compile_barriers(
        spec, ego_filter, opponent_filter, ctx, agents.ego.safety.barrier_model
    )
    for i, b in enumerate(spec.safety.barriers):
        if b.for_each == "obstacle":
            ctx.error(
                ("safety", "barriers", i, "for_each"),
                "for_each: obstacle: racing worlds have no obstacles (navigation worlds do)",
            )
    plan = agent_plan(agents.ego, "ego", barriers, by_name, ctx)
    plan.filter_model = ego_filter
    groups = list(dict.fromkeys(b.group for b in plan.barriers))
    if not agents.ego.safety.barriers:
        ctx.error(("agents", "ego", "safety", "barriers"), "the ego enforces no barrier")
    max_opponents = agents.opponents.max_count or agents.opponents.count
    if agents.opponents.count > max_opponents:
        ctx.error(
            ("agents", "opponents", "max_count"),
            f"is {max_opponents}, below count {agents.opponents.count}",
        )
    fallback = fallback_function(spec, ego, ctx)  # evaluated with the true params
    forms = class_k_forms(spec.safety.class_k, groups, None, ctx)
    ctx.raise_if_any()
    return CompiledRacing(
        loaded=loaded,
        model=ego,
        opponent_model=opponent,
        filter_model=ego_filter,
        ego_plan=plan,
        gamma_groups=groups,
        max_opponents=max_opponents,
        fallback_fn=fallback,
        track_paths=track_paths,
        forms=forms,
        state_bounds=compile_state_bounds(ego_filter),
        track_probabilities=(
            world.track.probabilities() if len(track_paths) > 1 else None  # else no draw
        ),
    )


def _racing_tracks(loaded: LoadedScenario, ctx: CompileContext) -> list[Path]:
    """The track files of world.track (one, or each entry of its choice), each loaded once
    here with its raceline; a missing or unusable one is a problem at its entry."""
    world = loaded.spec.world
    if isinstance(world.track, TrackChoice):
        entries = [(("world", "track", "choice", i), n) for i, n in enumerate(world.track.choice)]
    else:
        entries = [(("world", "track"), world.track)]
    paths = []
    for where, name in entries:
        path = resolve_track(name, loaded.base_dir)
        if path is None:
            shipped = ", ".join(shipped_tracks())
            ctx.error(where, f"no track '{name}' (shipped: {shipped})")
            continue
        paths.append(path)
        try:
            load_track(
                str(path),
                world.raceline_margin_m,
                world.raceline_v_max_mps,
                world.raceline_a_lat_mps2,
            )
        except (TrackError, ValueError) as exc:
            # The track file is at fault, not the scenario line naming it: the message starts
            # with the track file (and its line:col where it has one).
            named = ctx.marks.value(where) if ctx.marks is not None else None
            at = f" at {named}" if named is not None else ""
            ctx.problems.append(
                Problem(None, "", f"{exc} (the track named by {path_to_str(where)}{at})")
            )
    return paths


def _check_car(model: CompiledModel, role: str, ctx: CompileContext) -> None:
    """Racing cars are driven by planners that command (a, beta) and read the position,
    heading and speed roles (p, psi, v in the built-in cars)."""
    path = ("agents", role, "dynamics")
    for name in CAR_ROLES:
        if model.role_slice(name) is None:
            ctx.error(
                path,
                f"a racing car model needs a {name} (roles: {{{name}: NAME}}; roles found: "
                f"{model.roles or 'none'}, states: {model.state.sizes})",
            )
    if model.input.sizes != CAR_INPUTS:
        ctx.error(path, f"a racing car model takes inputs {CAR_INPUTS}, got {model.input.sizes}")
