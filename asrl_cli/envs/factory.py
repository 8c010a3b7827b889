"""Scenario file -> compiled scenario -> gymnasium env, the pipeline's middle steps, each
looked up in the `DOMAINS` table by the scenario's world kind."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym

from asrl_cli.envs.domains import domain_of
from asrl_cli.scenario.registry import LoadedScenario, load_scenario


def compile_scenario(loaded: LoadedScenario):
    """Build models, barriers and checks with the domain's compile function; all problems are
    raised together as ScenarioError."""
    return domain_of(loaded.spec.world.kind).compile_scenario(loaded)


def compile_file(scenario: str, overrides: Sequence[str] = ()):
    """Load, validate and compile; raises ScenarioError with every problem found."""
    return compile_scenario(load_scenario(scenario, overrides))


def env_from_compiled(compiled, render_mode: str | None = None) -> gym.Env:
    """The domain's env (a `SafeEnv`) for a compiled scenario."""
    return domain_of(compiled.spec.world.kind).env_class()(compiled, render_mode=render_mode)


def make_env(scenario: str, overrides: Sequence[str] = (), render_mode: str | None = None):
    return env_from_compiled(compile_file(scenario, overrides), render_mode=render_mode)
