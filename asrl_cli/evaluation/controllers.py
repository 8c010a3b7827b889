"""The controller of an evaluation: a fixed gamma (S-CBF), OD-CBF, or a trained policy, with
the env it drives. Shared by `asrl eval`, `asrl render` and the parallel evaluation workers."""

from __future__ import annotations

import math
from pathlib import Path

from asrl_cli.scenario.loader import OptionOverride


def _yaml_number(x: float) -> str:
    """A float as YAML reads it back: nan and inf are `.nan` / `.inf` there, so the schema
    says "must be a finite number" rather than "expected a number, got 'nan'"."""
    if math.isnan(x):
        return ".nan"
    if math.isinf(x):
        return ".inf" if x > 0 else "-.inf"
    return repr(x)


def gamma_overrides(gamma: float | None, od_cbf: float | None) -> list[str]:
    """--gamma / --od-cbf lowered to scenario overrides; problems name the option."""
    if gamma is not None and od_cbf is not None:
        raise ValueError("give either --gamma (S-CBF) or --od-cbf (OD-CBF), not both")
    for flag, mode, value in (("--gamma", "fixed", gamma), ("--od-cbf", "optimal_decay", od_cbf)):
        if value is not None:
            option, col = f"{flag} {value}", len(flag) + 2
            return [
                OptionOverride(f"safety.class_k.gamma={mode}", option, col),
                OptionOverride(f"safety.class_k.value={_yaml_number(value)}", option, col),
            ]
    return []


def nominal_override(nominal: str) -> str:
    """--nominal lowered to its scenario override."""
    return OptionOverride(f"agents.ego.nominal.kind={nominal}", f"--nominal {nominal}")


def builtin_label(class_k) -> str:
    """How a fixed-gamma or OD-CBF controller is named in tables, from the scenario's class_k."""
    if class_k.gamma == "fixed":
        return f"S-CBF gamma={class_k.value}"
    return f"OD-CBF gamma={class_k.value}"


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
    """The env and controller of eval/render: a fixed gamma, OD-CBF, or a trained policy.

    Without --gamma, --od-cbf or --policy, the scenario's own class_k decides: a scenario (or
    --set) with `gamma: fixed` or `optimal_decay` runs at its value; an adaptive gamma needs a
    policy."""
    from asrl_cli.envs.factory import compile_file, env_from_compiled
    from asrl_cli.evaluation.runner import (
        ADAPTIVE_NEEDS_A_CONTROLLER,
        BuiltinController,
        attach_policy,
    )

    if policy is not None and (gamma is not None or od_cbf is not None):
        raise ValueError("a policy chooses its own gamma: give --policy or --gamma/--od-cbf")
    overrides = [*overrides, *gamma_overrides(gamma, od_cbf)]
    if nominal is not None:
        overrides.append(nominal_override(nominal))
    compiled = compile_file(scenario, overrides)
    class_k = compiled.spec.safety.class_k
    if policy is None and class_k.gamma == "adaptive":
        raise ValueError(ADAPTIVE_NEEDS_A_CONTROLLER)
    env = env_from_compiled(compiled, render_mode=render_mode)
    if policy is not None:
        env, controller = attach_policy(env, policy, deterministic=not stochastic)
        # sampled actions draw from each episode's seed (PolicyController.reset)
        label = f"policy {policy}" + (" (stochastic)" if stochastic else "")
    else:
        controller = BuiltinController(env)
        label = builtin_label(class_k)
    return compiled, env, controller, label
