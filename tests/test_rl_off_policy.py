"""DDPG-/TD3-Lagrangian: the TD3 target, Polyak averaging, the replay ring (wrap-around,
truncations that bootstrap and terminations that do not), policy files, and runs that resume
after a kill -9."""

from __future__ import annotations

import csv
import errno
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from safe_toy import BreaksAt, SpeedHazardEnv, make_speed_toy

from asrl_cli.outputs import NoSpace
from asrl_cli.rl import LoadedPolicy, TrainConfig, train
from asrl_cli.rl.algorithms import TrainContext, algorithm_class
from asrl_cli.rl.algorithms.off_policy import ReplayBuffer
from asrl_cli.rl.algorithms.td3_lag import td3_target_action
from asrl_cli.rl.trainer import EVAL_SEED_OFFSET, evaluate

OBS, ACT = 3, 1


def _learner(name: str, **algo: Any):
    space = gym.spaces.Box(-5.0, 5.0, (OBS,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32)
    cfg = TrainConfig(
        num_envs=2,
        frame_stack=1,
        algorithm={"name": name, "actor_hidden": (8, 8), "critic_hidden": (8, 8), **algo},
    )
    torch.manual_seed(0)
    return algorithm_class(name)(cfg, TrainContext(make_speed_toy, space, act, {"action": ACT}))


def _member(ensemble, i: int, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """Member i of a QEnsemble evaluated as a plain MLP, layer by layer."""
    x = torch.cat([obs, act], dim=-1)
    last = len(ensemble.weights) - 1
    for k, (w, b) in enumerate(zip(ensemble.weights, ensemble.biases, strict=True)):
        x = x @ w[i] + b[i, 0]
        if k < last:
            x = torch.relu(x)
    return x.squeeze(-1)


def test_td3_target_is_the_min_of_the_twin_targets_with_clipped_noise() -> None:
    td3 = _learner("td3_lag")
    obs = torch.randn(16, OBS)
    torch.manual_seed(7)
    q_r, q_c = td3.next_values(obs)
    torch.manual_seed(7)
    with torch.no_grad():
        target = td3.target_actor(obs)
        smoothed = td3_target_action(target, 0.2, 0.5, torch.randn_like(target))
        q1 = _member(td3.target_critics, 0, obs, smoothed)
        q2 = _member(td3.target_critics, 1, obs, smoothed)
        qc = _member(td3.target_critics, 2, obs, td3.actor(obs))  # cost: the online actor
    torch.testing.assert_close(q_r, torch.minimum(q1, q2))
    torch.testing.assert_close(q_c, qc)
    assert not torch.equal(q1, q2)  # two critics, initialised apart

    # the noise is clipped before it is added, and the action stays in [-1, 1]
    a = torch.tensor([[0.9], [0.0], [-0.2]])
    eps = torch.tensor([[10.0], [-10.0], [0.5]])
    out = td3_target_action(a, noise_std=0.2, noise_clip=0.5, noise=eps)
    torch.testing.assert_close(out, torch.tensor([[1.0], [-0.5], [-0.1]]))


def test_polyak_update_of_actor_and_critics() -> None:
    td3 = _learner("td3_lag", polyak=0.1)
    with torch.no_grad():
        for p in [*td3.actor.parameters(), *td3.critics.parameters()]:
            p.add_(1.0)
    before = [p.clone() for p in [*td3.target_actor.parameters(), *td3.target_critics.parameters()]]
    online = [p.clone() for p in [*td3.actor.parameters(), *td3.critics.parameters()]]
    td3.polyak()
    after = [*td3.target_actor.parameters(), *td3.target_critics.parameters()]
    for b, o, a in zip(before, online, after, strict=True):
        torch.testing.assert_close(a, 0.9 * b + 0.1 * o)


def _fill(buf: ReplayBuffer, steps: int, start: int = 0) -> None:
    """Step t: obs 10 t + env, action t, reward t, cost 0; env 1 truncates at odd t (final obs
    -10 t), env 0 terminates at t = 2."""
    for t in range(start, start + steps):
        trunc = np.array([False, t % 2 == 1])
        term = np.array([t == 2, False])
        finals = {1: np.full(OBS, -10.0 * t, dtype=np.float32)} if trunc[1] else {}
        nxt = np.stack([np.full(OBS, 10.0 * (t + 1) + k, dtype=np.float32) for k in range(2)])
        buf.add(np.full((2, ACT), t, np.float32), np.full(2, float(t)), np.zeros(2), term, trunc,
                nxt, finals)  # fmt: skip


def test_replay_ring_wraps_around_and_keeps_only_whole_transitions() -> None:
    buf = ReplayBuffer(capacity=8, num_envs=2, obs_dim=OBS, act_dim=ACT)  # 4 rows
    buf.start(np.stack([np.full(OBS, float(k), dtype=np.float32) for k in range(2)]))
    _fill(buf, 7)
    assert buf.rows == 4 and buf.size == 3 and len(buf) == 6  # the newest row is pending
    obs, act, reward, _, _, next_obs = buf.sample(500, torch.Generator().manual_seed(0))
    steps = sorted({int(a) for a in act[:, 0]})
    assert steps == [4, 5, 6]  # steps 0..3 were overwritten
    for i in range(500):
        t, env = int(act[i, 0]), int(obs[i, 0]) % 10
        assert obs[i, 0] == 10.0 * t + env  # the observation the step started from
        assert reward[i] == t
    assert len(buf.finals) == 1  # only step 5's truncation (row of step 1 and 3 reused)


def test_truncations_bootstrap_from_their_final_observation_terminations_do_not() -> None:
    buf = ReplayBuffer(capacity=20, num_envs=2, obs_dim=OBS, act_dim=ACT)
    buf.start(np.stack([np.full(OBS, float(k), dtype=np.float32) for k in range(2)]))
    _fill(buf, 4)
    obs, act, _, _, done, next_obs = buf.sample(400, torch.Generator().manual_seed(1))
    for i in range(400):
        t, env = int(act[i, 0]), int(obs[i, 0]) % 10
        if env == 1 and t % 2 == 1:  # truncated: its own final observation, no done
            assert next_obs[i, 0] == -10.0 * t and done[i] == 0.0
        elif env == 0 and t == 2:  # terminated: done, the bootstrap is masked
            assert done[i] == 1.0
        else:  # running on: the next row's observation
            assert next_obs[i, 0] == 10.0 * (t + 1) + env and done[i] == 0.0

    # in the critic target, a terminated transition is its reward alone
    ddpg = _learner("ddpg_lag", batch_size=8)
    ddpg.buffer = buf
    reward = torch.tensor([2.0, 2.0])
    with torch.no_grad():
        q_next, _ = ddpg.next_values(torch.zeros(2, OBS))
    y = reward + 0.99 * (1.0 - torch.tensor([1.0, 0.0])) * q_next
    assert y[0] == 2.0 and y[1] != 2.0


def test_a_mapped_replay_ring_reopens_with_what_it_held(tmp_path: Path) -> None:
    """A buffer in files comes back from its state_dict with the same transitions, and the
    transitions that led to the pending row keep their next observations when a resumed run
    starts fresh episodes there."""
    first_obs = np.stack([np.full(OBS, float(k), dtype=np.float32) for k in range(2)])
    buf = ReplayBuffer(capacity=20, num_envs=2, obs_dim=OBS, act_dim=ACT, directory=tmp_path)
    buf.start(first_obs)
    _fill(buf, 6)  # step 5: env 1 truncates, env 0 runs on into the pending row
    state = buf.state_dict()
    before = buf.sample(300, torch.Generator().manual_seed(2))
    del buf

    again = ReplayBuffer(20, 2, OBS, ACT, directory=tmp_path, state=state)
    assert again.restored and (again.row, again.size, len(again)) == (6, 6, 12)
    after = again.sample(300, torch.Generator().manual_seed(2))
    for b, a in zip(before, after, strict=True):
        torch.testing.assert_close(a, b)
    again.start(np.full((2, OBS), -1.0, dtype=np.float32))  # the resumed envs' first obs
    obs, act, _, _, done, next_obs = again.sample(400, torch.Generator().manual_seed(3))
    last = act[:, 0] == 5
    env = obs[:, 0].long() % 10
    assert bool((last & (env == 0)).any()) and bool((last & (env == 1)).any())
    torch.testing.assert_close(
        next_obs[last & (env == 0), 0], torch.full_like(next_obs[last & (env == 0), 0], 60.0)
    )
    torch.testing.assert_close(
        next_obs[last & (env == 1), 0], torch.full_like(next_obs[last & (env == 1), 0], -50.0)
    )
    assert float(done[last].sum()) == 0.0  # both still bootstrap


def test_a_wrapped_ring_resumed_after_a_kill_skips_the_rows_written_after_its_state(
    tmp_path: Path,
) -> None:
    """A run killed mid-epoch had written rows past its saved state; their truncation finals
    died with it. The reopened ring samples only whole, consistent transitions of its state."""
    buf = ReplayBuffer(capacity=20, num_envs=2, obs_dim=OBS, act_dim=ACT, directory=tmp_path)
    buf.start(np.stack([np.full(OBS, float(k), dtype=np.float32) for k in range(2)]))
    _fill(buf, 12)  # 10 rows: wrapped, steps 3..11 held, row 2 pending
    state = buf.state_dict()
    _fill(buf, 3, start=12)  # the killed epoch: steps 12..14, truncations at 13 (in memory)
    del buf

    again = ReplayBuffer(20, 2, OBS, ACT, directory=tmp_path, state=state, unsaved_rows=3)
    assert again.restored and (again.row, again.size) == (2, 6)
    obs, act, reward, _, done, next_obs = again.sample(2000, torch.Generator().manual_seed(4))
    assert sorted({int(a) for a in act[:, 0]}) == list(range(6, 12))  # rows 3..5 left out
    for i in range(2000):
        t, env = int(act[i, 0]), int(obs[i, 0]) % 10
        assert obs[i, 0] == 10.0 * t + env and reward[i] == t
        if env == 1 and t % 2 == 1:
            assert next_obs[i, 0] == -10.0 * t
        elif t < 11:  # step 11 leads to the pending row, which the resumed envs replace
            assert next_obs[i, 0] == 10.0 * (t + 1) + env
    # as the resumed run writes those rows again, they count again
    again.start(np.full((2, OBS), 120.0, dtype=np.float32))
    _fill(again, 4, start=12)
    assert again.size == 9


def test_replay_files_of_another_shape_are_not_reopened(tmp_path: Path) -> None:
    buf = ReplayBuffer(capacity=20, num_envs=2, obs_dim=OBS, act_dim=ACT, directory=tmp_path)
    buf.start(np.zeros((2, OBS), dtype=np.float32))
    _fill(buf, 4)
    state = buf.state_dict()
    other = ReplayBuffer(20, 2, OBS + 1, ACT, directory=tmp_path, state=state)
    assert not other.restored and len(other) == 0
    (tmp_path / "act.npy").unlink()
    assert not ReplayBuffer(20, 2, OBS + 1, ACT, directory=tmp_path / "x", state=state).restored
    assert ReplayBuffer(20, 2, OBS, ACT).state_dict() == {}  # in memory: nothing to reopen


def test_a_full_disk_refuses_the_replay_files_with_a_message(tmp_path: Path, monkeypatch) -> None:
    """Blocks are reserved when the ring is created: a full disk is a NoSpace error naming
    the file, not a SIGBUS hours later when a page is first written."""

    def full(fd: int, offset: int, length: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "posix_fallocate", full, raising=False)
    with pytest.raises(NoSpace, match=r"no space left on device writing .*obs\.npy"):
        ReplayBuffer(capacity=20, num_envs=2, obs_dim=OBS, act_dim=ACT, directory=tmp_path)


def tiny(name: str, **changes: Any) -> TrainConfig:
    algo = {
        "name": name,
        "steps_per_epoch": 64,
        "actor_hidden": (16, 16),
        "critic_hidden": (16, 16),
        "batch_size": 32,
        "start_learning_steps": 64,
        "warmup_epochs": 1,
        "buffer_size": 2000,
    }
    return TrainConfig(
        **{
            "total_steps": 256,
            "num_envs": 2,
            "frame_stack": 1,
            "eval_episodes": 3,
            "eval_every_updates": 2,
            "algorithm": algo,
            **changes,
        }
    )


@pytest.mark.parametrize("name", ["ddpg_lag", "td3_lag"])
def test_same_seed_same_losses_and_policy_round_trip(name: str, tmp_path: Path) -> None:
    keys = ("loss_q", "loss_qc", "loss_pi", "lambda", "return_mean", "gradient_steps")
    runs = [train(make_speed_toy, tiny(name), tmp_path / f"r{i}", progress=False) for i in (0, 1)]
    other = train(make_speed_toy, tiny(name, seed=1), tmp_path / "other", progress=False)
    first = [{k: r[k] for k in keys} for r in runs[0].history]
    assert first == [{k: r[k] for k in keys} for r in runs[1].history]
    assert runs[0].history[-1]["loss_q"] != other.history[-1]["loss_q"]
    # 32 vector steps per epoch; steps <= start_learning_steps (64) act at random, unlearned
    assert first[0]["gradient_steps"] == 0 and first[1]["gradient_steps"] == 31

    last = LoadedPolicy.load(runs[0].last_checkpoint)  # written with resume.pt
    assert last.algorithm == name
    env = last.wrap_env(SpeedHazardEnv())
    last.check_spaces(env.observation_space, env.action_space)
    state = torch.load(runs[0].resume_checkpoint, weights_only=True)
    actor = algorithm_class(name).build_network(last.config, OBS, {"action": ACT})
    actor.load_state_dict(state["actor"])
    obs = np.random.default_rng(0).uniform(-1, 1, size=(20, OBS)).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_array_equal(last.act(obs), actor(torch.from_numpy(obs)).numpy())
    best = LoadedPolicy.load(runs[0].best_checkpoint)
    seeds = [EVAL_SEED_OFFSET + j for j in range(3)]
    replay = evaluate(best.model, best.normalizer, best.wrap_env(SpeedHazardEnv()), seeds)
    assert replay["return_mean"] == best.card["eval"]["return_mean"]


RUNNER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    from safe_toy import make_speed_toy
    from asrl_cli.rl import TrainConfig, train
    cfg = TrainConfig.model_validate_json({config!r})
    train(make_speed_toy, cfg, {run!r}, progress=False)
    """
)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("name", ["ppo_lag", "td3_lag"])
def test_resume_after_kill_9(name: str, tmp_path: Path) -> None:
    if name == "td3_lag":
        cfg = tiny(name, total_steps=64 * 12, eval_episodes=2)
    else:
        algo = {"name": name, "steps_per_epoch": 64, "update_iters": 2, "batch_size": 32}
        cfg = TrainConfig(
            total_steps=64 * 12, num_envs=2, frame_stack=1, eval_episodes=2,
            eval_every_updates=2, algorithm=algo,
        )  # fmt: skip
    run = tmp_path / "run"
    script = RUNNER.format(
        tests=str(Path(__file__).parent), config=cfg.model_dump_json(), run=str(run)
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            progress = run / "progress.csv"
            if progress.exists() and len(_rows(progress)) >= 3:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    done_before = len(_rows(run / "progress.csv"))
    result = train(make_speed_toy, None, run, resume=True, progress=False)
    assert result.start_update >= 2 and result.updates == 12
    rows = _rows(run / "progress.csv")
    assert [int(r["update"]) for r in rows] == list(range(1, 13))
    assert result.start_update >= done_before - 1  # at most the update in flight is lost
    episodes = _rows(run / "training_episodes.csv")
    updates = [int(r["update"]) for r in episodes]
    assert updates == sorted(updates) and updates[-1] == 12
    steps = [int(r["steps"]) for r in episodes]
    assert steps == sorted(steps)  # no rows of the lost update left behind
    assert LoadedPolicy.load(result.last_checkpoint).card["update"] == 12
    if name == "td3_lag":  # the replay ring came back: learning went on from the first step
        assert (run / "checkpoints" / "replay" / "obs.npy").exists()
        resumed = rows[result.start_update]
        assert float(resumed["gradient_steps"]) == cfg.algorithm.steps_per_epoch // 2


# --- rollout workers: one message pair per chunk of steps ---------------------------------
def _chunked(name: str, **changes: Any) -> TrainConfig:
    """tiny() collected in chunks of 8 steps of each env (32 per env and epoch)."""
    return tiny(name, total_steps=192, **changes).replace(algorithm={"chunk_steps": 8})


def _trace(result) -> list[dict[str, Any]]:
    keys = ("loss_q", "loss_qc", "loss_pi", "lambda", "return_mean", "cost_mean", "episodes")
    return [{k: r[k] for k in keys} for r in result.history]


def test_step_workers_one_equals_in_process_two_reproduce(tmp_path: Path) -> None:
    """W = 1 gives the in-process bytes ("auto" collects in-process); W = 2 repeats itself
    and differs from in-process only by its per-worker action noise."""
    from test_rl_workers import _children

    before = set(_children())
    runs = {
        label: train(
            make_speed_toy, _chunked("td3_lag", rollout_workers=w), tmp_path / label, progress=False
        )  # fmt: skip
        for label, w in (("w0", 0), ("auto", "auto"), ("w1", 1), ("w2a", 2), ("w2b", 2))
    }
    traces = {label: _trace(run) for label, run in runs.items()}
    assert traces["w0"][-1]["loss_q"] == traces["w0"][-1]["loss_q"]  # learned (not NaN)
    assert traces["w1"] == traces["w0"] == traces["auto"]
    assert traces["w2a"] == traces["w2b"]
    assert traces["w2a"] != traces["w0"]
    episodes = {label: _rows(tmp_path / label / "training_episodes.csv") for label in runs}
    assert episodes["w1"] == episodes["w0"] and episodes["w2a"] == episodes["w2b"]
    assert set(_children()) == before  # every worker closed


def broken_second_env(index: int) -> gym.Env:
    """make_env whose env 1 (worker 1 of 2) raises in its 50th step."""
    return BreaksAt(SpeedHazardEnv(), 50) if index == 1 else SpeedHazardEnv()


def test_a_step_worker_failure_stops_the_run_with_its_traceback(tmp_path: Path) -> None:
    from test_rl_workers import _children

    from asrl_cli.rl.workers import RolloutWorkerError

    before = set(_children())
    cfg = _chunked("ddpg_lag", rollout_workers=2)
    with pytest.raises(RolloutWorkerError, match="(?s)worker 1 .*Traceback.*broke at step 50"):
        train(broken_second_env, cfg, tmp_path / "run", progress=False)
    assert set(_children()) == before  # both workers are gone, not only the failed one
    # the first epoch (32 steps per env) was saved before the failure in the second
    assert [r["update"] for r in _rows(tmp_path / "run" / "progress.csv")] == ["1"]
