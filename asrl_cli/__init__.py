"""asrl: adaptive safe multi-agent RL with adaptive control barrier functions.

import asrl_cli
env = asrl_cli.make("scenarios/navigation.yaml", **{"world.n_agents": 5})
"""

from __future__ import annotations

__version__ = "0.1.0"


def make(scenario: str, render_mode: str | None = None, **overrides):
    """Build the gymnasium env of a scenario file (or shipped scenario name).

    :param scenario: path, or a shipped scenario's name (e.g. "navigation").
    :param render_mode: None or "rgb_array".
    :param overrides: dotted scenario keys, as `--set` on the command line,
        e.g. ``make("navigation", **{"world.n_agents": 5})``.
    """
    from asrl_cli.envs.factory import make_env

    return make_env(scenario, [f"{k}={v}" for k, v in overrides.items()], render_mode=render_mode)


def _register() -> None:
    from asrl_cli.envs.registration import register_shipped

    register_shipped()


_register()
