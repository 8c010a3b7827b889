"""The shipped scenarios as gymnasium ids: ``gymnasium.make("asrl/racing_2opp-v0")`` after
``import asrl_cli``. Registering is cheap (a glob of the scenario folder); a scenario compiles
only when made. ``gymnasium.make("asrl/navigation-v0", overrides=["world.n_agents=5"])``
passes `--set`-style overrides."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym

NAMESPACE = "asrl"
VERSION = 0
_PACKAGE = Path(__file__).resolve().parents[1]


def _shipped_names() -> list[str]:
    # as asrl_cli.scenario.registry.shipped_dir, without importing the DSL at `import asrl_cli`
    repo = _PACKAGE.parent / "scenarios"
    folder = repo if repo.is_dir() else _PACKAGE / "_shipped" / "scenarios"
    return sorted(p.stem for p in folder.glob("*.yaml"))


def env_id(scenario: str) -> str:
    return f"{NAMESPACE}/{scenario}-v{VERSION}"


def register_shipped() -> list[str]:
    """Register every shipped scenario once; returns their ids."""
    ids = []
    for name in _shipped_names():
        eid = env_id(name)
        if eid not in gym.registry:
            gym.register(
                id=eid,
                entry_point="asrl_cli.envs.factory:make_env",
                kwargs={"scenario": name},
                disable_env_checker=True,  # held to check_safe_env by the tests instead
            )
        ids.append(eid)
    return ids
