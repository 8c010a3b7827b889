"""Scenario -> CompiledScenario: every symbolic object built once, checked, with positions.

The compiled scenario is what the simulator, the safety filter, the nominal controllers and
the evaluator share: the barrier the QP enforces is the object the evaluator reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from asrl_cli.behaviours import registry as behaviours
from asrl_cli.model.barriers import (
    CompiledBarrier,
    StateBoundRows,
    compile_barrier,
    compile_state_bounds,
)
from asrl_cli.model.classk_forms import CompiledForm, coefficients, compile_forms
from asrl_cli.model.context import CompileContext
from asrl_cli.model.dynamics import CompiledModel, compile_model, resolve_dynamics
from asrl_cli.scenario.expressions import Namespace
from asrl_cli.scenario.registry import LoadedScenario
from asrl_cli.scenario.schema import Agent, Choice, Normal, Sampled, Uniform, UniformInt


def sample(value: Sampled, rng: np.random.Generator) -> float:
    """Draw one value of a number-or-distribution field."""
    if isinstance(value, Choice):
        return float(value.choice[rng.integers(len(value.choice))])
    if isinstance(value, Uniform):
        return float(rng.uniform(*value.uniform))
    if isinstance(value, UniformInt):
        return float(rng.integers(value.uniform_int[0], value.uniform_int[1] + 1))
    if isinstance(value, Normal):
        x = float(rng.normal(value.normal.mean, value.normal.std))
        return float(np.clip(x, *value.clip)) if value.clip else x
    return float(value)


def max_of(value: Sampled) -> float:
    """Largest value a field can take (for sizing buffers)."""
    if isinstance(value, Choice):
        return max(value.choice)
    if isinstance(value, Uniform):
        return value.uniform[1]
    if isinstance(value, UniformInt):
        return value.uniform_int[1]
    if isinstance(value, Normal):
        return value.clip[1] if value.clip else np.inf
    return float(value)


@dataclass
class AgentSafetyPlan:
    """The barriers one kind of agent enforces, with how to draw their params."""

    barriers: list[CompiledBarrier]
    params: dict[str, Sampled]
    active_if: ca.Function | None  # (barrier params of the first barrier) -> 1/0
    gamma: float | None
    filter_params: dict[str, float] = field(default_factory=dict)
    filter_model: CompiledModel | None = None  # the ego's filter predicts itself with this

    def draw(self, barrier: CompiledBarrier, rng: np.random.Generator) -> np.ndarray:
        own = {k: sample(v, rng) for k, v in self.params.items() if k in barrier.param_names}
        return barrier.params(own)

    def filter_theta(self, own_model: CompiledModel, theta: np.ndarray) -> np.ndarray:
        """The filter model's params: the agent's own (by name), then `filter_model`'s."""
        model = self.filter_model or own_model
        names = own_model.param_names
        shared = {n: theta[i] for i, n in enumerate(names) if n in model.param_names}
        return model.params({**shared, **self.filter_params})


@dataclass
class CompiledScenario:
    loaded: LoadedScenario
    model: CompiledModel  # all robots share it; params differ per agent
    ego_plan: AgentSafetyPlan
    others_plan: AgentSafetyPlan
    gamma_groups: list[str]
    max_agents: int
    fallback_fn: ca.Function | None  # ego state -> input, for infeasible.policy 'brake'
    forms: dict[str, CompiledForm] = field(default_factory=dict)  # class-K form per gamma group
    state_weights: dict[str, np.ndarray] = field(default_factory=dict)  # MPC Q per role
    state_bounds: StateBoundRows | None = None  # the ego filter's state-bound rows

    @property
    def filter_model(self) -> CompiledModel:
        """The model the ego's filter predicts itself with (safety.filter_dynamics)."""
        return self.ego_plan.filter_model or self.model

    @property
    def spec(self):
        return self.loaded.spec

    @property
    def name(self) -> str:
        return self.loaded.spec.name


def model_resolver(spec, ctx: CompileContext, base_dir, dt_s: float):
    """model_for(dynamics key, role) -> CompiledModel at step dt_s, compiled once per key."""
    models: dict[str, CompiledModel | None] = {}

    def model_for(
        key: str, role: str, dt: float = dt_s, field: str = "dynamics"
    ) -> CompiledModel | None:
        if (key, dt) in models:
            return models[(key, dt)]
        if key in spec.dynamics:
            ref, path = spec.dynamics[key], ("dynamics", key)
        else:
            from asrl_cli.scenario.schema import DynamicsRef

            where = ("dynamics",) if field == "dynamics" else ("safety", field)
            ref, path = DynamicsRef(model=key), ("agents", role, *where)
        resolved = resolve_dynamics(ref, ctx, path, base_dir)
        compiled = None
        if resolved is not None:
            model_spec, overrides = resolved
            compiled = compile_model(model_spec, dt, ctx, path)
            if compiled is not None and overrides:
                ok = ctx.guard((*path, "params"), lambda: compiled.params(overrides))
                if ok is not None:
                    compiled.param_defaults = ok
        models[(key, dt)] = compiled
        return compiled

    return model_for


def compile_scenario(loaded: LoadedScenario):
    """Build models, barriers and checks; all problems are raised together as ScenarioError.

    Returns a CompiledScenario (navigation) or a CompiledRacing (racing)."""
    spec = loaded.spec
    ctx = CompileContext(loaded.doc.marks)
    base_dir = loaded.path.parent
    world = spec.world
    if world.kind == "racing":
        from asrl_cli.model.compile_racing import compile_racing

        return compile_racing(loaded, ctx, model_resolver(spec, ctx, base_dir, world.dt_s))
    resolve = model_resolver(spec, ctx, base_dir, world.dt_s)

    def model_for(agent: Agent, role: str) -> CompiledModel | None:
        return resolve(agent.dynamics, role)

    ego_model = model_for(spec.agents.ego, "ego")
    other_model = model_for(spec.agents.others, "others")
    if ego_model is None or other_model is None:
        ctx.raise_if_any()
    if spec.agents.ego.dynamics != spec.agents.others.dynamics:
        ctx.error(
            ("agents", "others", "dynamics"),
            "the navigation world needs one dynamics model for all robots "
            f"(ego uses '{spec.agents.ego.dynamics}'); params may differ per agent",
        )
    _check_navigation_model(ego_model, ctx)
    planner = spec.agents.others.behaviour.planner
    check_behaviour(ctx, ("agents", "others", "behaviour", "planner"), planner, "navigation")
    ego_filter = filter_model_for(spec.agents.ego, "ego", ego_model, other_model, resolve, ctx)
    for role in ("ego", "others"):
        agent = getattr(spec.agents, role)
        ctx.guard(
            ("agents", role, "params"), lambda a=agent: ego_model.params({k: 0.0 for k in a.params})
        )
        if role == "others":
            ctx.guard(
                ("agents", role, "safety", "filter_model"),
                lambda a=agent: ego_model.params(a.safety.filter_model),
            )
        weights = agent.nominal.state_weights
        if weights is not None and len(weights) != ego_model.nx:
            ctx.error(
                ("agents", role, "nominal", "state_weights"),
                f"needs {ego_model.nx} values (one per state component: "
                f"{_components(ego_model)}), got {len(weights)}",
            )

    by_name = {b.name: (i, b) for i, b in enumerate(spec.safety.barriers)}
    ego_safety = spec.agents.ego.safety
    # The ego's rows predict with its filter model (and barrier_model's params); the other
    # robots' filters predict with their own model, so they get their own compiled barriers
    # where the two differ.
    n_problems = len(ctx.problems)
    barriers = compile_barriers(
        spec, ego_filter or ego_model, other_model, ctx, ego_safety.barrier_model
    )
    others_barriers = barriers
    own_prediction = ego_filter is not None and ego_filter is not ego_model
    if (own_prediction or ego_safety.barrier_model) and len(ctx.problems) == n_problems:
        others_barriers = compile_barriers(spec, ego_model, other_model, ctx, {})

    plans = {
        "ego": _plan(spec.agents.ego, "ego", barriers, by_name, ctx),
        "others": _plan(spec.agents.others, "others", others_barriers, by_name, ctx),
    }
    plans["ego"].filter_model = ego_filter
    for i, b in enumerate(spec.safety.barriers):
        if b.for_each == "obstacle" and not world.obstacles:
            ctx.error(
                ("safety", "barriers", i, "for_each"),
                "for_each: obstacle, but the world has no obstacles (world.obstacles)",
            )
    if plans["others"].barriers and plans["others"].gamma is None:
        ctx.error(("agents", "others", "safety"), "others enforce barriers: set their `gamma`")
    groups = list(dict.fromkeys(b.group for b in plans["ego"].barriers))
    if not spec.agents.ego.safety.barriers:
        ctx.error(("agents", "ego", "safety", "barriers"), "the ego enforces no barrier")
    if not spec.agents.others.safety.filter:
        ctx.error(
            ("agents", "others", "safety", "filter"),
            "only the ego's safety filter can be switched off; other robots without a filter "
            "are those with no barriers (or an active_if that is false)",
        )
    n_agents = world.n_agents
    largest = int(n_agents if isinstance(n_agents, int) else n_agents.uniform_int[1])
    max_agents = world.max_agents or largest
    if largest > max_agents:
        ctx.error(("world", "max_agents"), f"is {max_agents}, below n_agents up to {largest}")
    fallback = _fallback(spec, ego_model, ctx)
    forms = class_k_forms(spec.safety.class_k, groups, plans["others"], ctx)
    ctx.raise_if_any()
    return CompiledScenario(
        loaded=loaded,
        model=ego_model,
        ego_plan=plans["ego"],
        others_plan=plans["others"],
        gamma_groups=groups,
        max_agents=max_agents,
        fallback_fn=fallback,
        forms=forms,
        state_weights={
            role: ego_model.default_state_weights()
            if getattr(spec.agents, role).nominal.state_weights is None
            else np.asarray(getattr(spec.agents, role).nominal.state_weights, dtype=float)
            for role in ("ego", "others")
        },
        state_bounds=compile_state_bounds(ego_filter or ego_model),
    )


def class_k_forms(class_k, ego_groups: list[str], others: AgentSafetyPlan | None, ctx):
    """The class-K form of every gamma group in use, checked for the gammas it takes: the
    ego's (its value or range) and the other agents' fixed gamma."""
    uses = {g: coefficients(class_k) for g in ego_groups}
    if others is not None and others.gamma is not None:
        for b in others.barriers:
            uses[b.group] = np.union1d(uses.get(b.group, []), [others.gamma])
    od = set(ego_groups) if class_k.gamma == "optimal_decay" else set()
    return compile_forms(class_k, uses, od, ctx)


def compile_barriers(spec, ego_model, other_model, ctx, prediction_params) -> dict:
    """Every barrier of `safety.barriers` by name, for an agent predicted with ego_model."""
    barriers: dict[str, CompiledBarrier] = {}
    for i, b in enumerate(spec.safety.barriers):
        compiled = compile_barrier(
            b,
            ego_model,
            other_model,
            spec.safety.other_prediction,
            ctx,
            ("safety", "barriers", i),
            prediction_params=prediction_params,
        )
        if compiled is not None:
            barriers[b.name] = compiled
    return barriers


def filter_model_for(agent, role: str, own, other, resolve, ctx, dt: float | None = None):
    """The model an agent's filter predicts itself with (`safety.filter_dynamics`, default its
    own, at step dt), with `filter_model` and `barrier_model` checked against it."""
    path = ("agents", role, "safety")
    safety = agent.safety
    model = own
    if safety.filter_dynamics is not None and own is not None:
        step = {} if dt is None else {"dt": dt}
        model = resolve(safety.filter_dynamics, role, field="filter_dynamics", **step)
        if model is not None and (
            model.state.sizes != own.state.sizes or model.input.sizes != own.input.sizes
        ):
            ctx.error(
                (*path, "filter_dynamics"),
                f"the filter's model needs the agent's states {own.state.sizes} and inputs "
                f"{own.input.sizes}, got {model.state.sizes} and {model.input.sizes}",
            )
            model = None
    if model is None:
        return None
    ctx.guard((*path, "filter_model"), lambda: model.params(safety.filter_model))
    for key in safety.barrier_model:
        if key not in model.param_names:
            ctx.error(
                (*path, "barrier_model", key),
                f"'{key}' is not a param of the filter's model {model.name} "
                f"(params: {', '.join(model.param_names)})",
            )
    return model


def check_behaviour(ctx: CompileContext, path: tuple, name: str, world: str) -> None:
    """A behaviour name must be registered for this world's agents."""
    entry = behaviours.entry(name)
    if entry is not None and entry.world == world:
        return
    known = ", ".join(behaviours.names(world))
    where = f" (it drives {entry.world} agents)" if entry is not None else ""
    ctx.error(path, f"no {world} behaviour '{name}'{where}; registered: {known}")


def _check_navigation_model(model: CompiledModel | None, ctx: CompileContext) -> None:
    if model is None:
        return
    if model.role_slice("position") is None:
        ctx.error(
            ("dynamics",),
            "navigation robots need a planar position: a state of size 2 named p, or declared "
            f"with roles: {{position: NAME}} (states: {model.state.sizes})",
        )


def _components(model: CompiledModel) -> str:
    """The state components in order, e.g. 'p[0], p[1], theta, v'."""
    return ", ".join(
        f"{name}[{k}]" if size > 1 else name
        for name, size in model.state.sizes.items()
        for k in range(size)
    )


def _plan(agent: Agent, role: str, barriers, by_name, ctx: CompileContext) -> AgentSafetyPlan:
    path = ("agents", role, "safety")
    chosen = []
    for j, name in enumerate(agent.safety.barriers):
        if name not in by_name:
            known = ", ".join(by_name)
            ctx.error((*path, "barriers", j), f"unknown barrier '{name}' (known: {known})")
        elif name in barriers:
            chosen.append(barriers[name])
    # Params of barriers that failed to compile still count: their error is already reported.
    known_params = {
        p for name in agent.safety.barriers if name in by_name for p in by_name[name][1].params
    }
    for key in agent.safety.params:
        if key not in known_params:
            ctx.error(
                (*path, "params", key),
                f"no barrier of this agent has a parameter '{key}' "
                f"(known: {', '.join(sorted(known_params)) or 'none'})",
            )
    active = None
    if agent.safety.active_if is not None and chosen:
        b = chosen[0]
        sym = ca.SX.sym("params", len(b.param_names))
        ns = Namespace(values={n: sym[i] for i, n in enumerate(b.param_names)})
        cond = ctx.expr((*path, "active_if"), agent.safety.active_if, ns, condition=True)
        if cond is not None:
            active = ca.Function("active_if", [sym], [cond])
    return AgentSafetyPlan(
        barriers=chosen,
        params=dict(agent.safety.params),
        active_if=active,
        gamma=agent.safety.gamma,
        filter_params=dict(agent.safety.filter_model),
    )


def _fallback(spec, model: CompiledModel, ctx: CompileContext) -> ca.Function | None:
    """The brake input of `infeasible.fallback`, as a function of the ego state."""
    exprs = spec.safety.infeasible.fallback
    x = ca.SX.sym("x", model.nx)
    theta = ca.SX.sym("theta", len(model.param_names))
    ns = Namespace(
        values={**model.state.split(x), **{n: theta[i] for i, n in enumerate(model.param_names)}}
    )
    parts = []
    for name, size in model.input.sizes.items():
        path = ("safety", "infeasible", "fallback", name)
        if name not in exprs:
            parts.append(ca.SX.zeros(size))
            continue
        e = ctx.expr(path, exprs[name], ns)
        if e is not None and e.shape == (1, 1):
            e = ca.repmat(e, size, 1)
        if e is None or e.shape != (size, 1):
            if e is not None:
                ctx.error(path, f"has size {e.shape[0]}, input '{name}' has size {size}")
            parts.append(ca.SX.zeros(size))
            continue
        parts.append(e)
    for name in exprs:
        if name not in model.input.sizes:
            ctx.error(
                ("safety", "infeasible", "fallback", name),
                f"'{name}' is not an input (inputs: {', '.join(model.input.sizes)})",
            )
    return ca.Function("fallback", [x, theta], [ca.vertcat(*parts)])
