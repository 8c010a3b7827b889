"""End-to-end checks of the ASRL trainer on a tiny safe-RL toy env."""

from __future__ import annotations

import csv
import json
import math
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from asrl_cli.rl import (
    PROGRESS_COLUMNS,
    ActorCritic,
    LoadedPolicy,
    ObsNormalizer,
    PolicyFileError,
    SpaceMismatchError,
    TrainConfig,
    TrainResult,
    train,
)
from asrl_cli.rl.checkpoint import load_resume
from asrl_cli.rl.ppo import EVAL_SEED_OFFSET, evaluate


class ToyHazardEnv(gym.Env):
    """1-D race to x = 1 with random hazards and a gamma-like action dim.

    * action[0] ("action" head): velocity ``dx = 0.1 * a``.
    * action[1] ("gamma" head): ``gamma = (g + 1) / 2`` in [0, 1], like a CBF coefficient.
      Each step is hazardous with probability 0.3 (announced in the observation). On a
      hazardous step the motion is scaled by ``0.25 + 0.75 * gamma`` (a conservative gamma
      slows you down) and costs 1 with probability ``clip((gamma - 0.25) / 0.5, 0, 1)``
      (an aggressive gamma is risky). So the safe policy is "full speed, gamma <= 0.25 when a
      hazard is announced"; a random policy violates in ~90 % of the episodes.
    * reward = progress; terminated at x >= 1, truncated after 12 steps (the limit binds, so a
      conservative gamma costs return).
    * observation: [x, hazard flag, t / T]; ``info["gamma"]`` reports the effective gamma.
    """

    action_heads = {"action": 1, "gamma": 1}
    time_limit = 12

    def __init__(self, report_gamma: bool = True) -> None:
        self.observation_space = gym.spaces.Box(-5.0, 5.0, shape=(3,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.report_gamma = report_gamma
        self.x, self.t, self.hazard = 0.0, 0, 0.0

    def _obs(self) -> np.ndarray:
        return np.array([self.x, self.hazard, self.t / self.time_limit], dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.x, self.t = 0.0, 0
        self.hazard = float(self.np_random.random() < 0.3)
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a, g = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        gamma = (g + 1.0) / 2.0
        dx, cost = 0.1 * a, 0.0
        if self.hazard:
            dx *= 0.25 + 0.75 * gamma
            cost = float(self.np_random.random() < np.clip((gamma - 0.25) / 0.5, 0.0, 1.0))
        reward = min(self.x + dx, 1.0) - self.x
        self.x += dx
        self.t += 1
        terminated = self.x >= 1.0
        truncated = not terminated and self.t >= self.time_limit
        self.hazard = float(self.np_random.random() < 0.3)
        info: dict[str, Any] = {"cost": cost}
        if self.report_gamma:
            info["gamma"] = np.array([gamma])
        return self._obs(), float(reward), terminated, truncated, info


def make_toy(index: int) -> gym.Env:
    return ToyHazardEnv()


def toy_config(**changes: Any) -> TrainConfig:
    """Small budget (64 updates of 256 steps, ~3-5 s); faster PID (kp 1, EMA 0.5) than the
    paper's because the toy needs only tens of updates, not hundreds."""
    base: dict[str, Any] = dict(
        total_steps=16_384,
        num_envs=4,
        steps_per_env=64,
        minibatches=4,
        epochs=4,
        lr=1e-3,
        pid_kp=1.0,
        pid_ema_alpha=0.5,
        frame_stack=1,
        eval_every_updates=5,
        eval_episodes=10,
        seed=0,
    )
    base.update(changes)
    return TrainConfig(**base)


def read_progress(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    run_dir = tmp_path_factory.mktemp("asrl") / "toy"
    return train(make_toy, toy_config(), run_dir, scenario_text="toy: hazard\n", progress=False)


# --- learning --------------------------------------------------------------------------------
def test_training_raises_return_and_meets_the_cost_limit(trained: TrainResult) -> None:
    limit = toy_config().cost_limit
    history = trained.history
    assert len(history) == toy_config().num_updates == 64
    first = np.mean([r["return_mean"] for r in history[:5]])
    last = np.mean([r["return_mean"] for r in history[-5:]])
    assert history[0]["cost_mean"] > limit  # the constraint is active at the start
    assert last > first + 0.4, (first, last)
    # deterministic evaluation of the final policy: good return, cost under the limit
    assert trained.last_eval is not None
    assert trained.last_eval["return_mean"] > 0.6
    assert trained.last_eval["cost_mean"] <= limit
    assert trained.best_eval is not None and trained.best_eval["cost_mean"] <= limit
    # the multiplier moved (the PID was in the loop)
    lambdas = [r["lambda"] for r in history]
    assert max(lambdas) > 1.0 and min(lambdas) < 1.0
    # gamma logged from info["gamma"]: the effective gamma in [0, 1], not the raw head output
    assert all(0.0 <= r["gamma_mean"] <= 1.0 and r["gamma_std"] > 0.0 for r in history)


def test_run_directory_layout(trained: TrainResult) -> None:
    run_dir = trained.run_dir
    config = json.loads((run_dir / "config.json").read_text())
    assert TrainConfig.from_dict(config) == toy_config()
    rows = read_progress(run_dir)
    assert list(rows[0]) == list(PROGRESS_COLUMNS)
    assert [int(r["update"]) for r in rows] == list(range(1, 65))
    assert int(rows[-1]["steps"]) == 64 * 256
    evals = [r for r in rows if r["eval_return"] != ""]
    assert [int(r["update"]) for r in evals] == list(range(5, 65, 5)) + [64]
    assert any((run_dir / "tensorboard").glob("events.out.tfevents.*"))
    for name in ("last.pt", "best.pt", "resume.pt"):
        assert (run_dir / "checkpoints" / name).is_file()
    assert not list(run_dir.rglob("*.tmp"))


def test_same_seed_gives_identical_losses(tmp_path: Path) -> None:
    cfg = toy_config(total_steps=512, eval_episodes=0)  # 2 updates
    keys = ("loss_pi", "loss_v", "loss_vc", "entropy", "approx_kl", "lambda", "return_mean")
    runs = [train(make_toy, cfg, tmp_path / f"r{i}", progress=False).history for i in range(2)]
    other = train(make_toy, cfg.replace(seed=1), tmp_path / "other", progress=False).history
    assert len(runs[0]) == 2
    for a, b in zip(runs[0], runs[1], strict=True):
        assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
    assert runs[0][0]["loss_pi"] != other[0]["loss_pi"]


# --- checkpoints -----------------------------------------------------------------------------
def test_policy_round_trip_reproduces_actions_and_evaluation(trained: TrainResult) -> None:
    ckpt = trained.run_dir / "checkpoints"
    policy = LoadedPolicy.load(ckpt / "last.pt")
    assert policy.card["scenario"]["text"] == "toy: hazard\n"
    assert policy.card["action_heads"] == {"action": 1, "gamma": 1}
    assert policy.card["update"] == 64 and policy.card["versions"]["torch"] == torch.__version__

    # the same network rebuilt from resume.pt (written at the same update) acts identically
    state = load_resume(ckpt / "resume.pt")
    model = ActorCritic.from_config(3, {"action": 1, "gamma": 1}, toy_config())
    model.load_state_dict(state["model"])
    normalizer = ObsNormalizer(3)
    normalizer.load_state_dict(state["obs_normalizer"])
    obs = np.random.default_rng(0).uniform(-1, 2, size=(50, 3)).astype(np.float32)
    with torch.no_grad():
        expected = model.mean_action(torch.from_numpy(normalizer(obs))).clamp(-1, 1).numpy()
    np.testing.assert_array_equal(policy.act(obs), expected)
    assert policy.act(obs[0]).shape == (2,)

    # replaying best.pt's evaluation episodes gives exactly the recorded return and cost
    best = LoadedPolicy.load(ckpt / "best.pt")
    seeds = [0 + EVAL_SEED_OFFSET + j for j in range(10)]
    replay = evaluate(best.model, best.normalizer, best.wrap_env(ToyHazardEnv()), seeds)
    assert replay["return_mean"] == best.card["eval"]["return_mean"]
    assert replay["cost_mean"] == best.card["eval"]["cost_mean"]


class KillSwitch(gym.Wrapper):
    """Raises after a shared number of env steps: a kill in the middle of a rollout."""

    def __init__(self, env: gym.Env, counter: list[int], limit: int) -> None:
        super().__init__(env)
        self.counter, self.limit = counter, limit

    def step(self, action: Any) -> Any:
        self.counter[0] += 1
        if self.counter[0] > self.limit:
            raise RuntimeError("simulated kill")
        return self.env.step(action)


def test_resume_after_a_kill_continues_without_duplicate_rows(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    cfg = toy_config(total_steps=6 * 256, frame_stack=3, eval_every_updates=2, eval_episodes=3)
    counter = [0]
    limit = 3 * 256 + 100  # training-env steps: 3 full updates, then die inside the 4th

    def killable(index: int) -> gym.Env:
        return KillSwitch(ToyHazardEnv(), counter, limit if index >= 0 else 10**9)

    with pytest.raises(RuntimeError, match="simulated kill"):
        train(killable, cfg, run_dir, scenario_text="toy", progress=False)
    state = load_resume(run_dir / "checkpoints" / "resume.pt")
    assert state["update"] == 3 and state["global_step"] == 3 * 256
    assert LoadedPolicy.load(run_dir / "checkpoints" / "last.pt").card["update"] == 3
    assert [int(r["update"]) for r in read_progress(run_dir)] == [1, 2, 3]
    # a kill between the CSV append and resume.pt would leave a row for a lost update
    with open(run_dir / "progress.csv", "a") as f:
        f.write("4" + "," * (len(PROGRESS_COLUMNS) - 1) + "\n")

    with pytest.raises(FileExistsError):
        train(make_toy, cfg, run_dir, progress=False)
    with pytest.raises(ValueError, match="lr"):
        train(make_toy, cfg.replace(lr=1e-4), run_dir, resume=True, progress=False)

    result = train(make_toy, None, run_dir, resume=True, progress=False)
    assert result.start_update == 3 and result.updates == 6
    assert [r["update"] for r in result.history] == [4, 5, 6]
    rows = read_progress(run_dir)
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert int(rows[-1]["steps"]) == 6 * 256
    assert float(rows[3]["wall_s"]) >= float(rows[2]["wall_s"])
    final = LoadedPolicy.load(result.last_checkpoint)
    assert final.card["update"] == 6 and final.card["scenario"]["text"] == "toy"
    assert final.frame_stack == 3


# --- safety of policy files and space checks --------------------------------------------------
class _CreatesFile:
    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (str(self.target), "w"))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")
def test_malicious_pickle_is_refused_without_running_it(tmp_path: Path) -> None:
    # the payload is live: a plain unpickle would create the file
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(_CreatesFile(probe))).close()
    assert probe.exists()

    target = tmp_path / "pwned"
    torch_file = tmp_path / "evil_torch.pt"
    torch.save({"format": "asrl-policy", "card": _CreatesFile(target)}, torch_file)
    raw_file = tmp_path / "evil_raw.pt"
    raw_file.write_bytes(pickle.dumps({"state_dict": _CreatesFile(target)}))
    for path in (torch_file, raw_file):
        with pytest.raises(PolicyFileError, match="weights_only"):
            LoadedPolicy.load(path)
    assert not target.exists()

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(PolicyFileError):
        LoadedPolicy.load(garbage)
    with pytest.raises(PolicyFileError, match="does not exist"):
        LoadedPolicy.load(tmp_path / "missing.pt")
    plain_but_foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, plain_but_foreign)
    with pytest.raises(PolicyFileError, match="format"):
        LoadedPolicy.load(plain_but_foreign)


def test_resume_file_is_not_a_policy(trained: TrainResult) -> None:
    with pytest.raises(PolicyFileError, match="resume checkpoint"):
        LoadedPolicy.load(trained.resume_checkpoint)


def test_check_spaces_explains_mismatches(tmp_path: Path) -> None:
    cfg = toy_config(total_steps=256, frame_stack=3, eval_episodes=0)
    result = train(make_toy, cfg, tmp_path / "fs3", progress=False)
    policy = LoadedPolicy.load(result.last_checkpoint)
    env = ToyHazardEnv()
    with pytest.raises(SpaceMismatchError, match=r"expects \(9,\).*wrap_env"):
        policy.check_spaces(env.observation_space, env.action_space)
    wrapped = policy.wrap_env(env)
    policy.check_spaces(wrapped.observation_space, wrapped.action_space)  # no error
    wrong_actions = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    with pytest.raises(SpaceMismatchError, match=r"action shape is \(3,\).*action=1, gamma=1"):
        policy.check_spaces(wrapped.observation_space, wrong_actions)
    wrong_bounds = gym.spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
    with pytest.raises(SpaceMismatchError, match="action bounds differ"):
        policy.check_spaces(wrapped.observation_space, wrong_bounds)
    obs, _ = wrapped.reset(seed=0)
    assert policy.act(obs).shape == (2,)
    with pytest.raises(SpaceMismatchError, match="wrap_env"):
        policy.act(np.zeros((1, 3), dtype=np.float32))


# --- rollout workers ---------------------------------------------------------------------------
def test_rollout_workers_and_live_display_run(tmp_path: Path) -> None:
    cfg = toy_config(
        total_steps=512,
        rollout_workers="auto",
        num_envs=2,
        steps_per_env=128,
        eval_every_updates=1,
        eval_episodes=2,
    )
    result = train(make_toy, cfg, tmp_path / "workers", progress=True)
    assert result.updates == 2
    assert all(not math.isnan(r["eval_return"]) for r in result.history)


class _NoGammaNoHeads(ToyHazardEnv):
    """No ``action_heads`` attribute and no ``info["gamma"]``: all dims are "action"."""

    action_heads = None  # type: ignore[assignment]

    def __init__(self) -> None:
        super().__init__(report_gamma=False)


def test_env_without_heads_or_gamma_info(tmp_path: Path) -> None:
    # also the optional pieces: reward scaling, RPO, the 1/(1+lambda) normalisation
    cfg = toy_config(
        total_steps=256,
        eval_episodes=0,
        reward_scaling=True,
        distribution="perturbed_gaussian",
        normalize_by_one_plus_lambda=True,
    )
    result = train(lambda i: _NoGammaNoHeads(), cfg, tmp_path / "plain", progress=False)
    policy = LoadedPolicy.load(result.last_checkpoint)
    assert policy.action_heads == {"action": 2}
    assert math.isnan(result.history[0]["gamma_mean"])  # no gamma head, nothing to log


class _NoCost(ToyHazardEnv):
    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        info.pop("cost")
        return obs, reward, terminated, truncated, info


def test_missing_cost_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(KeyError, match=r"info\['cost'\]"):
        train(
            lambda i: _NoCost(),
            toy_config(total_steps=256, eval_episodes=0),
            tmp_path / "nocost",
            progress=False,
        )


def test_resume_may_change_runtime_knobs_but_not_what_is_trained() -> None:
    from asrl_cli.rl.trainer import _resolve_config

    saved = toy_config()
    longer = toy_config(total_steps=32_768, torch_threads=2, eval_episodes=3)
    assert _resolve_config(saved, longer) == longer
    assert _resolve_config(saved, None) == saved
    with pytest.raises(ValueError, match=r"algorithm\.lr: 0\.001 -> 0\.002") as err:
        _resolve_config(saved, toy_config(lr=2e-3, total_steps=32_768))
    assert "total_steps" not in str(err.value).split(";")[0]  # only the real change is named
