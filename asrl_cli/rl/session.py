"""A training run of a scenario file: run directory, env factory, resume.

`asrl train` is this module plus option parsing. A run directory is named
`runs/<scenario>-<YYYYmmdd-HHMM>-s<seed>/` and holds the resolved scenario (`scenario.yaml`,
all `extends` and `--set` applied, `files_relative_to` naming the original's folder so its
relative track and model paths still resolve), so `--resume DIR` needs nothing else.

A run directory is held (`asrl_cli.outputs.claim_dir`) while it trains: a second `--resume`
of the same run is refused. Training that stops early -- Ctrl-C, a checkpoint that cannot
be written (a full disk), a rollout worker that failed -- ends in `TrainingStopped`, which
names the run and its last checkpoint so the command line can say how to resume.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import gymnasium as gym

from asrl_cli import outputs
from asrl_cli.envs.contract import action_heads_of
from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.rl.checkpoint import PolicyFileError, atomic_write_text, load_resume
from asrl_cli.rl.trainer import TrainResult, train
from asrl_cli.rl.workers import RolloutWorkerError
from asrl_cli.scenario.training import TrainConfig

RESOLVED = "scenario.yaml"
RUN_SPACE_BYTES = 16 << 20
"""Free space asked before training: config, scenario, three checkpoints and the first logs
(the shipped policies' checkpoints are 0.1-0.2 MB each, resume.pt about three times that)."""


class TrainingStopped(Exception):
    """Training ended before its last update; the run resumes from its last checkpoint.

    :param run_dir: the run directory.
    :param reason: what stopped it, for people.
    :param interrupted: True for Ctrl-C (exit 130), False for an output error or a failed
        rollout worker (exit 2).
    """

    def __init__(self, run_dir: Path, reason: str, interrupted: bool):
        super().__init__(reason)
        self.run_dir, self.reason, self.interrupted = run_dir, reason, interrupted

    def checkpoint(self) -> tuple[Path, int, int] | None:
        """(resume.pt, its update, its env steps), or None before the first update finished."""
        path = self.run_dir / "checkpoints" / "resume.pt"
        if not path.is_file():
            return None
        try:
            state = load_resume(path)
        except PolicyFileError:
            return None
        return path, int(state["update"]), int(state["global_step"])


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
    made = not root.exists()
    outputs.check_dir(root, RUN_SPACE_BYTES, "--runs", create=True)  # before the (slow) compile
    try:
        compiled = compile_file(scenario, overrides)
        _check_learnable(compiled)
    except BaseException:
        if made:  # a refused scenario leaves no --runs directory behind
            with contextlib.suppress(OSError):
                root.rmdir()
        raise
    config: TrainConfig = compiled.spec.training
    run = new_run_dir(root, compiled.name, config.seed)
    with _held(run):
        atomic_write_text(compiled.loaded.standalone_text(), run / RESOLVED)
        envs = ScenarioEnvs(run / RESOLVED)
        text = compiled.loaded.record_text
        return train(envs, config, run, scenario_text=text, progress=progress)


def _check_learnable(compiled) -> None:
    """Refuse, before a run directory exists, a scenario that leaves a policy nothing to choose
    (a fixed or OD-CBF gamma and a built-in ego controller: evaluate it instead)."""
    env = env_from_compiled(compiled)
    try:
        heads = action_heads_of(env) or {}
    finally:
        env.close()
    if sum(heads.values()) == 0:
        raise ValueError(
            f"{compiled.name} has nothing for a policy to learn: no action head (a built-in "
            "controller drives the ego) and no gamma head (safety.class_k.gamma is not "
            "adaptive). Set safety.class_k.gamma: adaptive, or give the ego an end-to-end "
            f"nominal; to score it as it is, run `asrl eval --scenario {compiled.name}`"
        )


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
    with _held(run):
        return train(
            envs,
            config,
            run,
            scenario_text=compiled.loaded.record_text,
            resume=True,
            progress=progress,
        )


@contextmanager
def _held(run: Path) -> Iterator[None]:
    """Hold the run directory while it trains; an early stop becomes TrainingStopped."""
    with outputs.claim_dir(run, command="asrl train", need_bytes=RUN_SPACE_BYTES, label="run"):
        try:
            yield
        except KeyboardInterrupt:
            raise TrainingStopped(run, "interrupted", interrupted=True) from None
        except OSError as exc:  # a log line or a checkpoint the disk had no room for
            if not outputs.is_no_space(exc):
                raise
            reason = str(outputs.no_space(Path(exc.filename or run), exc))
            raise TrainingStopped(run, reason, interrupted=False) from None
        except outputs.OutputError as exc:
            raise TrainingStopped(run, str(exc), interrupted=False) from None
        except RolloutWorkerError as exc:  # its message holds the worker's traceback
            raise TrainingStopped(run, str(exc), interrupted=False) from None
