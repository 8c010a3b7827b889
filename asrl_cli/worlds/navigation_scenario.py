"""Navigation scenario -> CompiledScenario: one robot model for all, the ego's and the other
robots' safety plans, obstacles checked against their barriers (the navigation row of the
`DOMAINS` table)."""

from __future__ import annotations

import numpy as np

from asrl_cli.behaviours.registry import check_behaviour
from asrl_cli.model.barriers import compile_state_bounds
from asrl_cli.model.compile import (
    CompiledScenario,
    agent_plan,
    class_k_forms,
    compile_barriers,
    fallback_function,
    filter_model_for,
    model_resolver,
)
from asrl_cli.model.context import CompileContext
from asrl_cli.model.dynamics import CompiledModel
from asrl_cli.scenario.registry import LoadedScenario
from asrl_cli.scenario.schema import Agent


def compile_navigation(loaded: LoadedScenario) -> CompiledScenario:
    """Build models, barriers and checks; all problems are raised together as ScenarioError."""
    spec = loaded.spec
    ctx = CompileContext(loaded.doc.marks)
    base_dir = loaded.base_dir
    world = spec.world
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
        "ego": agent_plan(spec.agents.ego, "ego", barriers, by_name, ctx),
        "others": agent_plan(spec.agents.others, "others", others_barriers, by_name, ctx),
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
    fallback = fallback_function(spec, ego_model, ctx)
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
