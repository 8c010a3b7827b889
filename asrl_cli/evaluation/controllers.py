"""The controller of an evaluation: a fixed gamma (S-CBF), OD-CBF, or a trained policy, with
the env it drives. Shared by `asrl eval`, `asrl render` and the parallel evaluation workers."""

from __future__ import annotations

from pathlib import Path


def gamma_overrides(gamma: float | None, od_cbf: float | None) -> list[str]:
    if gamma is not None and od_cbf is not None:
        raise ValueError("give either --gamma (S-CBF) or --od-cbf (OD-CBF), not both")
    if gamma is not None:
        return ["safety.class_k.gamma=fixed", f"safety.class_k.value={gamma}"]
    if od_cbf is not None:
        return ["safety.class_k.gamma=optimal_decay", f"safety.class_k.value={od_cbf}"]
    return []


def setup_controller(
    scenario: str,
    overrides: list[str],
    gamma: float | None,
    od_cbf: float | None,
    policy: Path | None,
    stochastic: bool,
    nominal: str | None,
    render_mode: str | None = None,
):
    """The env and controller of eval/render: a fixed gamma, OD-CBF, or a trained policy."""
    from asrl_cli.envs.factory import compile_file, env_from_compiled
    from asrl_cli.evaluation.runner import BuiltinController, attach_policy

    if policy is not None and (gamma is not None or od_cbf is not None):
        raise ValueError("a policy chooses its own gamma: give --policy or --gamma/--od-cbf")
    if nominal is not None:
        overrides = [*overrides, f"agents.ego.nominal.kind={nominal}"]
    unfiltered = not _ego_filter(scenario, overrides)
    if unfiltered and (gamma is not None or od_cbf is not None):
        raise ValueError(
            "this scenario has no safety layer (agents.ego.safety.filter: false), so --gamma / "
            "--od-cbf would do nothing; to shield a policy with a fixed-gamma filter, evaluate "
            "it on the filtered scenario with --set safety.class_k.gamma=fixed --set "
            "safety.class_k.value=G"
        )
    if policy is None and gamma is None and od_cbf is None and not unfiltered:
        raise ValueError("the scenario's gamma is adaptive: give --gamma, --od-cbf or --policy")
    overrides = [*overrides, *gamma_overrides(gamma, od_cbf)]
    compiled = compile_file(scenario, overrides)
    env = env_from_compiled(compiled, render_mode=render_mode)
    if policy is not None:
        env, controller = attach_policy(env, policy, deterministic=not stochastic)
        # sampled actions draw from each episode's seed (PolicyController.reset)
        label = f"policy {policy}" + (" (stochastic)" if stochastic else "")
    else:
        controller = BuiltinController(env)
        label = f"S-CBF gamma={gamma}" if gamma is not None else f"OD-CBF gamma={od_cbf}"
        if unfiltered:
            label = "built-in controller, no safety layer"
    return compiled, env, controller, label


def _ego_filter(scenario: str, overrides: list[str]) -> bool:
    """Whether the scenario's ego has its safety filter on (agents.ego.safety.filter)."""
    from asrl_cli.scenario.registry import load_scenario

    return bool(load_scenario(scenario, overrides).spec.agents.ego.safety.filter)
