"""Racing scenario -> CompiledRacing: car models at the simulation and the control step, the
ego's barriers (walls, opponents) with their gamma groups, and the track with its raceline."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca

from asrl_cli.behaviours.vehicle_control import VEHICLE_LIMIT_PARAMS
from asrl_cli.model.barriers import (
    CompiledBarrier,
    StateBoundRows,
    compile_barrier,
    compile_state_bounds,
)
from asrl_cli.model.classk_forms import CompiledForm
from asrl_cli.model.compile import (
    AgentSafetyPlan,
    _fallback,
    _plan,
    check_behaviour,
    class_k_forms,
    filter_model_for,
)
from asrl_cli.model.context import CompileContext
from asrl_cli.model.dynamics import CompiledModel
from asrl_cli.scenario.errors import Problem
from asrl_cli.scenario.registry import LoadedScenario, shipped_dir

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
    track_path: Path
    forms: dict[str, CompiledForm] = field(default_factory=dict)  # class-K form per gamma group
    state_bounds: StateBoundRows | None = None  # the ego filter's state-bound rows

    @property
    def spec(self):
        return self.loaded.spec

    @property
    def name(self) -> str:
        return self.loaded.spec.name

    def track_and_raceline(self):
        world = self.spec.world
        return load_track(
            str(self.track_path),
            world.raceline_margin_m,
            world.raceline_v_max_mps,
            world.raceline_a_lat_mps2,
        )


@lru_cache(maxsize=8)
def load_track(path: str, margin_m: float, v_max: float, a_lat: float):
    """Track and its raceline (the track file's own, else the minimum-curvature one), built
    once per process and setting."""
    from asrl_cli.worlds.raceline import raceline_for
    from asrl_cli.worlds.track import Track

    track = Track.from_file(path)
    raceline = raceline_for(track, margin_m, v_max=v_max, a_lat_max=a_lat)
    return track, raceline


def resolve_track(name: str, base_dir: Path) -> Path | None:
    """A path relative to the scenario, or a shipped track by file name or stem."""
    for candidate in (base_dir / name, Path(name)):
        if candidate.is_file():
            return candidate.resolve()
    folder = shipped_dir("tracks")
    for candidate in (folder / Path(name).name, folder / f"{Path(name).name}.yaml"):
        if candidate.is_file():
            return candidate
    return None


def compile_racing(loaded: LoadedScenario, ctx: CompileContext, model_for) -> CompiledRacing:
    spec, world = loaded.spec, loaded.spec.world
    agents = spec.agents
    track_path = resolve_track(world.track, loaded.path.parent)
    if track_path is None:
        shipped = ", ".join(sorted(p.stem for p in shipped_dir("tracks").glob("*.yaml")))
        ctx.error(("world", "track"), f"no track '{world.track}' (shipped: {shipped})")
    else:
        from asrl_cli.worlds.track import TrackError

        try:
            load_track(
                str(track_path),
                world.raceline_margin_m,
                world.raceline_v_max_mps,
                world.raceline_a_lat_mps2,
            )
        except (TrackError, ValueError) as exc:
            # The track file is at fault, not the scenario line naming it: the message starts
            # with the track file (and its line:col where it has one).
            named = ctx.marks.value(("world", "track")) if ctx.marks is not None else None
            where = f" at {named}" if named is not None else ""
            ctx.problems.append(Problem(None, "", f"{exc} (the track named by world.track{where})"))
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
    barriers: dict[str, CompiledBarrier] = {}
    by_name = {b.name: (i, b) for i, b in enumerate(spec.safety.barriers)}
    for i, b in enumerate(spec.safety.barriers):
        compiled = compile_barrier(
            b,
            ego_filter,
            opponent_filter,
            spec.safety.other_prediction,
            ctx,
            ("safety", "barriers", i),
            prediction_params=agents.ego.safety.barrier_model,
        )
        if compiled is not None:
            barriers[b.name] = compiled
    for i, b in enumerate(spec.safety.barriers):
        if b.for_each == "obstacle":
            ctx.error(
                ("safety", "barriers", i, "for_each"),
                "for_each: obstacle: racing worlds have no obstacles (navigation worlds do)",
            )
    plan = _plan(agents.ego, "ego", barriers, by_name, ctx)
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
    fallback = _fallback(spec, ego, ctx)  # evaluated with the true params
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
        track_path=track_path,
        forms=forms,
        state_bounds=compile_state_bounds(ego_filter),
    )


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
