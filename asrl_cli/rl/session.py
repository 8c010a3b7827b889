"""A training run of a scenario file: run directory, env factory, resume.

`asrl train` is this module plus option parsing. A run directory is named
`runs/<scenario>-<YYYYmmdd-HHMM>-s<seed>/` and holds the resolved scenario (`scenario.yaml`,
all `extends` and `--set` applied), so `--resume DIR` needs nothing else.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.rl.checkpoint import atomic_write_text
from asrl_cli.rl.trainer import TrainResult, train
from asrl_cli.scenario.training import TrainConfig

RESOLVED = "scenario.yaml"


class ScenarioEnvs:
    """make_env(i) for the trainer: compiles the scenario once per process (picklable, so
    rollout workers can build their own envs in their process)."""

    def __init__(self, scenario: str | Path, overrides: Sequence[str] = ()):
        self.scenario, self.overrides = str(scenario), list(overrides)
        self._compiled = None

    def __call__(self, index: int) -> gym.Env:
        if self._compiled is None:
            self._compiled = compile_file(self.scenario, self.overrides)
        return env_from_compiled(self._compiled)

    def __getstate__(self) -> dict:
        return {"scenario": self.scenario, "overrides": self.overrides, "_compiled": None}


def new_run_dir(root: Path, name: str, seed: int) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run = root / f"{name}-{stamp}-s{seed}"
    run.mkdir(parents=True, exist_ok=False)
    return run


def start(
    scenario: str, overrides: Sequence[str], root: Path, progress: bool = True
) -> TrainResult:
    """Train a scenario from scratch with its `training:` block (after overrides)."""
    compiled = compile_file(scenario, overrides)
    config: TrainConfig = compiled.spec.training
    run = new_run_dir(root, compiled.name, config.seed)
    atomic_write_text(compiled.loaded.text, run / RESOLVED)
    envs = ScenarioEnvs(run / RESOLVED)
    return train(envs, config, run, scenario_text=compiled.loaded.text, progress=progress)


def resume(run: Path, total_steps: int | None = None, progress: bool = True) -> TrainResult:
    """Continue an interrupted run from its last checkpoint (at most one update is lost)."""
    resolved = run / RESOLVED
    if not resolved.is_file():
        raise FileNotFoundError(f"{run} is not a training run of asrl (no {RESOLVED})")
    compiled = compile_file(str(resolved))
    config = None
    if total_steps is not None:
        config = compiled.spec.training.replace(total_steps=total_steps)
    envs = ScenarioEnvs(resolved)
    return train(
        envs, config, run, scenario_text=compiled.loaded.text, resume=True, progress=progress
    )
