"""Rollout workers (`training.rollout_workers`): one worker gives the in-process bytes, two
workers are reproducible, failures and Ctrl-C leave no processes behind, resume works."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import shutil
import signal
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from safe_toy import BreaksAt
from test_rl_train import ToyHazardEnv, make_toy, read_progress, toy_config

from asrl_cli.rl import ActorCritic, ObsNormalizer, RewardScaler, train
from asrl_cli.rl import workers as rl_workers
from asrl_cli.rl.checkpoint import load_resume
from asrl_cli.rl.frame_stack import FrameStack
from asrl_cli.rl.model import RolloutPolicy, gaussian_log_prob
from asrl_cli.rl.rollout import LocalRollout, env_seeds
from asrl_cli.rl.workers import RolloutWorkerError, RolloutWorkers, WorkerPool

LOSSES = ("loss_pi", "loss_v", "loss_vc", "entropy", "approx_kl", "lambda", "return_mean")


def _children() -> list[int]:
    """PIDs of this process's live children, except multiprocessing's resource tracker (one
    helper per trainer process that outlives the workers by design)."""
    mp.active_children()  # reaps finished ones
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            except OSError:
                continue
            if int(fields[1]) == os.getpid() and fields[0] != "Z":
                if b"resource_tracker" not in cmdline:
                    pids.append(int(entry))
    return pids


@pytest.fixture
def no_orphans() -> Any:
    """Fails the test if it leaves child processes behind (other tests' pools excepted)."""
    before = set(_children())
    yield
    assert set(_children()) - before == set()


def _stacked_toy(index: int) -> gym.Env:
    return FrameStack(ToyHazardEnv(), 2)


def _collectors(workers: int, num_envs: int = 4, steps: int = 32) -> tuple[Any, ActorCritic]:
    cfg = toy_config(num_envs=num_envs, steps_per_env=steps, frame_stack=2, seed=3)
    torch.manual_seed(0)
    agent = ActorCritic(6, {"action": 1, "gamma": 1})
    probe = _stacked_toy(0)
    spaces = (probe.observation_space, probe.action_space)
    args = (env_seeds(cfg.seed, num_envs),)
    if workers == 0:
        fns = [lambda i=i: _stacked_toy(i) for i in range(num_envs)]
        rollout = LocalRollout(fns, *args, slice(1, 2), steps, 6, 2, cfg.seed, spaces=spaces)
    else:
        rollout = RolloutWorkers(
            make_toy, cfg, workers, *args, {"action": 1, "gamma": 1}, 6, 2, slice(1, 2), spaces
        )
    return rollout, agent


def _two_rollouts(workers: int) -> list[dict[str, Any]]:
    """Two updates' rollouts (weights changed in between), with a reward scaler."""
    rollout, agent = _collectors(workers)
    normalizer, scaler = ObsNormalizer(6), RewardScaler(4, 0.99)
    out = []
    try:
        for update in (1, 2):
            stats = rollout.collect(agent, normalizer, scaler, update)
            buf = rollout.buffer
            out.append(
                {
                    "buffer": {k: getattr(buf, k).clone() for k in buf.__dataclass_fields__},
                    "episodes": (stats.episode_returns, stats.episode_costs, stats.episode_lengths),
                    "gamma": (stats.gamma_all_mean, stats.gamma_all_std),
                    "normalizer": normalizer.rms.moments(),
                    "scaler": (scaler.rms.moments(), scaler.returns.copy()),
                    "policy": RolloutPolicy(agent),
                }
            )
            with torch.no_grad():  # stands in for a gradient update
                for param in agent.parameters():
                    param.add_(0.05 * torch.randn_like(param))
    finally:
        rollout.close()
    return out


def _assert_same(a: Any, b: Any) -> None:
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    elif isinstance(a, RolloutPolicy):
        return
    else:
        assert a == b


def test_one_worker_collects_the_in_process_bytes(no_orphans: None) -> None:
    local, worker = _two_rollouts(0), _two_rollouts(1)
    _assert_same(local, worker)  # buffers, episodes, normaliser and reward-scaler statistics


def test_two_workers_fill_the_buffer_consistently(no_orphans: None) -> None:
    (first, second) = _two_rollouts(2)
    for rollout in (first, second):
        buf, policy = rollout["buffer"], rollout["policy"]
        t, n = buf["rewards"].shape
        assert buf["obs"].shape == (t, n, 6) and buf["actions"].shape == (t, n, 2)
        # values and log-probs are those of the acting policy at the stored observations
        obs = buf["obs"].reshape(t * n, 6).numpy()
        values, cost_values = policy.values(obs)
        np.testing.assert_allclose(buf["values"].reshape(-1).numpy(), values, atol=1e-5)
        np.testing.assert_allclose(buf["cost_values"].reshape(-1).numpy(), cost_values, atol=1e-5)
        mean, _, _ = policy.forward(obs)
        log_prob = gaussian_log_prob(
            buf["actions"].reshape(t * n, 2),
            torch.from_numpy(mean),
            torch.from_numpy(policy.log_std),
        )
        np.testing.assert_allclose(buf["log_probs"].reshape(-1).numpy(), log_prob, atol=1e-4)
        # bootstraps: exactly where a time limit cut an episode, and at the rollout end
        cut = (buf["truncated"] > 0) & (buf["terminated"] == 0)
        assert cut.any()
        assert (buf["final_values"][cut] != 0).all() and (buf["final_values"][~cut] == 0).all()
        assert (buf["next_values"] != 0).all()
        ended = int(((buf["terminated"] + buf["truncated"]) > 0).sum())
        assert len(rollout["episodes"][0]) == ended
    # the normaliser merged every observation of both workers, every update
    assert first["normalizer"][0] == pytest.approx(32 * 4 + 1e-4)
    assert second["normalizer"][0] == pytest.approx(2 * 32 * 4 + 1e-4)


def test_runs_are_reproducible_and_one_worker_equals_in_process(
    tmp_path: Path, no_orphans: None
) -> None:
    cfg = toy_config(total_steps=512, eval_episodes=2, eval_every_updates=1)  # 2 updates
    runs = {
        name: train(make_toy, cfg.replace(rollout_workers=w), tmp_path / name, progress=False)
        for name, w in (("w2a", 2), ("w2b", 2), ("w1", 1), ("w0", 0))
    }
    losses = {name: [{k: r[k] for k in LOSSES} for r in run.history] for name, run in runs.items()}
    assert len(losses["w2a"]) == 2
    assert losses["w2a"] == losses["w2b"]
    assert losses["w1"] == losses["w0"]
    assert losses["w2a"] != losses["w0"]  # W shares act on their own normaliser statistics
    assert runs["w1"].last_eval == runs["w0"].last_eval


class FailingToy:
    """make_env whose env ``index`` raises at its ``after``-th step (inside a worker)."""

    def __init__(self, index: int, after: int) -> None:
        self.index, self.after = index, after

    def __call__(self, index: int) -> gym.Env:
        return BreaksAt(ToyHazardEnv(), self.after) if index == self.index else ToyHazardEnv()


def test_worker_failure_stops_the_run_and_resume_continues(
    tmp_path: Path, no_orphans: None
) -> None:
    run_dir = tmp_path / "run"
    before = set(_children())
    cfg = toy_config(total_steps=6 * 256, rollout_workers=2, eval_every_updates=2, eval_episodes=3)
    # env 3 (worker 1) breaks inside update 4 (64 steps per env and update)
    with pytest.raises(RolloutWorkerError, match="(?s)worker 1 .*Traceback.*toy env broke at"):
        train(FailingToy(3, 3 * 64 + 10), cfg, run_dir, scenario_text="toy", progress=False)
    assert set(_children()) == before  # both workers are gone, not only the failed one
    state = load_resume(run_dir / "checkpoints" / "resume.pt")
    assert state["update"] == 3 and [int(r["update"]) for r in read_progress(run_dir)] == [1, 2, 3]

    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    result = train(make_toy, None, run_dir, resume=True, progress=False)
    assert result.start_update == 3 and [r["update"] for r in result.history] == [4, 5, 6]
    assert [int(r["update"]) for r in read_progress(run_dir)] == [1, 2, 3, 4, 5, 6]
    # resuming is deterministic: the workers' action noise is derived from (seed, worker, update)
    again = train(make_toy, None, copy, resume=True, progress=False)
    assert [{k: r[k] for k in LOSSES} for r in again.history] == [
        {k: r[k] for k in LOSSES} for r in result.history
    ]


@pytest.fixture
def _sigint_restored() -> Any:
    previous = signal.getsignal(signal.SIGINT)
    yield
    signal.signal(signal.SIGINT, previous)


def _default_ctrl_c() -> None:
    """Python's own Ctrl-C handler, unblocked: in the full suite something earlier leaves
    SIGINT ignored or blocked (not found yet), and these tests would then train forever."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@pytest.mark.usefixtures("_sigint_restored")
def test_ctrl_c_terminates_the_workers(
    tmp_path: Path, no_orphans: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C while the workers collect the second rollout: the run stops and no worker is
    left. The signal is raised from the trainer's wait itself, not by a timer, so it cannot
    land in some library's lazy import (where a bare except may swallow it)."""
    real, calls = WorkerPool.gather, []

    def gather(self: WorkerPool, *args: Any, **kwargs: Any) -> Any:
        calls.append(args)
        if len(calls) == 3:  # "ready", the first rollout, then during the second
            signal.raise_signal(signal.SIGINT)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(WorkerPool, "gather", gather)
    _default_ctrl_c()
    cfg = toy_config(total_steps=10_000_000, rollout_workers=2, eval_episodes=0)
    with pytest.raises(KeyboardInterrupt):
        train(make_toy, cfg, tmp_path / "run", progress=False)
    assert len(calls) == 3


@pytest.mark.usefixtures("_sigint_restored")
def test_ctrl_c_while_a_worker_starts_is_not_lost(
    tmp_path: Path, no_orphans: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A Ctrl-C that arrives while a worker process is being started stops the run (it used
    to be ignored there, and training went on). Raised from inside the start-up window itself,
    so the test does not depend on timing (a timer can land in a lazy import instead)."""
    real = rl_workers._sigint_blocked

    @contextlib.contextmanager
    def interrupted() -> Any:
        with real():
            signal.raise_signal(signal.SIGINT)  # pending: this thread blocks SIGINT here
            yield

    monkeypatch.setattr(rl_workers, "_sigint_blocked", interrupted)
    _default_ctrl_c()
    cfg = toy_config(total_steps=10_000_000, rollout_workers=2, eval_episodes=0)
    with pytest.raises(KeyboardInterrupt):
        train(make_toy, cfg, tmp_path / "run", progress=False)


def test_unpicklable_make_env_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="picklable make_env"):
        train(lambda i: ToyHazardEnv(), toy_config(rollout_workers=2), tmp_path, progress=False)


def test_a_failed_rollout_worker_stops_training_with_its_traceback_and_checkpoint(
    tmp_path: Path,
) -> None:
    # `asrl train` then prints the worker's traceback, the last checkpoint and the resume
    # command (exit 2), as for a full disk, instead of a traceback of the trainer
    from asrl_cli.rl import session
    from asrl_cli.rl.workers import RolloutWorkerError

    failure = "rollout worker 1 (envs 2..3) failed:\nTraceback (most recent call last): ..."
    with pytest.raises(session.TrainingStopped) as stopped:
        with session._held(tmp_path / "run"):
            raise RolloutWorkerError(failure)
    assert not stopped.value.interrupted and stopped.value.reason == failure
    assert stopped.value.run_dir == tmp_path / "run"
