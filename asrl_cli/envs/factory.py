"""Scenario file -> compiled scenario -> gymnasium env, the pipeline's middle steps."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym

from asrl_cli.model.compile import CompiledScenario, compile_scenario
from asrl_cli.scenario.registry import load_scenario


def compile_file(scenario: str, overrides: Sequence[str] = ()) -> CompiledScenario:
    """Load, validate and compile; raises ScenarioError with every problem found."""
    return compile_scenario(load_scenario(scenario, overrides))


def env_from_compiled(compiled: CompiledScenario, render_mode: str | None = None) -> gym.Env:
    kind = compiled.spec.world.kind
    if kind == "navigation":
        from asrl_cli.envs.navigation import NavigationEnv

        env = NavigationEnv(compiled, render_mode=render_mode)
    elif kind == "racing":
        from asrl_cli.envs.racing import RacingEnv

        env = RacingEnv(compiled, render_mode=render_mode)
    else:  # the schema admits only known kinds; this guards new ones added there first
        raise ValueError(f"no environment for world kind '{kind}'")
    return env


def make_env(scenario: str, overrides: Sequence[str] = (), render_mode: str | None = None):
    return env_from_compiled(compile_file(scenario, overrides), render_mode=render_mode)
