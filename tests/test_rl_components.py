"""Unit checks of the trainer's building blocks: config, frame stack, normaliser, vector-env
info handling, model heads, atomic writes."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from asrl_cli.rl import ActorCritic, FrameStack, RewardScaler, RunningMeanStd, TrainConfig
from asrl_cli.rl.checkpoint import atomic_torch_save, check_plain, safe_torch_load
from asrl_cli.rl.ppo import action_heads_of, is_better_eval
from asrl_cli.rl.vec import env_seeds, final_observations, info_values, make_vector_env


# --- config ----------------------------------------------------------------------------------
def test_config_defaults_are_the_papers_and_round_trip() -> None:
    cfg = TrainConfig()
    assert (cfg.total_steps, cfg.lr, cfg.num_envs, cfg.steps_per_env) == (1_000_000, 3e-4, 4, 2048)
    assert (cfg.minibatches, cfg.epochs, cfg.gamma, cfg.gae_lambda) == (32, 10, 0.99, 0.95)
    assert (cfg.pid_kp, cfg.pid_ki, cfg.pid_kd, cfg.pid_ema_alpha, cfg.pid_delay) == (
        10.0,
        0.1,
        0.1,
        0.95,
        1,
    )
    assert (cfg.cost_limit, cfg.lagrange_init, cfg.lagrange_max, cfg.frame_stack) == (
        0.25,
        1.0,
        100.0,
        5,
    )
    assert cfg.actor_hidden == (64, 64) and cfg.distribution == "gaussian"
    assert cfg.rpo_alpha == 0.5 and cfg.num_updates == 123 and cfg.batch_size == 8192
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert isinstance(cfg.to_dict()["actor_hidden"], list)


def test_config_rejects_typos_and_bad_values() -> None:
    with pytest.raises(ValueError, match="unknown TrainConfig field.*pid_kpp"):
        TrainConfig.from_dict({"pid_kpp": 1.0})
    with pytest.raises(ValueError, match="distribution"):
        TrainConfig(distribution="beta")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="minibatches"):
        TrainConfig(num_envs=1, steps_per_env=4, minibatches=8)
    with pytest.raises(ValueError, match="num_envs"):
        TrainConfig(num_envs=0)


# --- frame stack -----------------------------------------------------------------------------
class _Counter(gym.Env):
    """Observation = [step count, -step count]."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0, 0.0], dtype=np.float32), {}

    def step(self, action: Any) -> Any:
        self.t += 1
        obs = np.array([self.t, -self.t], dtype=np.float32)
        return obs, 0.0, False, self.t >= 3, {"cost": float(self.t == 3)}


def test_frame_stack_fills_with_first_obs_and_shifts() -> None:
    env = FrameStack(_Counter(), 3)
    assert env.observation_space.shape == (6,)
    np.testing.assert_array_equal(env.observation_space.low, np.full(6, -10.0))
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0, 0, 0, 0, 0, 0])
    obs, *_ = env.step(np.zeros(1))
    np.testing.assert_array_equal(obs, [0, 0, 0, 0, 1, -1])
    obs, *_ = env.step(np.zeros(1))
    np.testing.assert_array_equal(obs, [0, 0, 1, -1, 2, -2])
    obs2, *_ = env.step(np.zeros(1))
    np.testing.assert_array_equal(obs2, [1, -1, 2, -2, 3, -3])
    np.testing.assert_array_equal(obs, [0, 0, 1, -1, 2, -2])  # returned arrays are copies
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, np.zeros(6))
    assert FrameStack(_Counter(), 1).reset()[0].shape == (2,)


class _ImageEnv(_Counter):
    def __init__(self) -> None:
        super().__init__()
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(2, 2), dtype=np.float32)


def test_frame_stack_rejects_non_flat_spaces() -> None:
    with pytest.raises(ValueError, match="flat"):
        FrameStack(_ImageEnv(), 2)


# --- normaliser ------------------------------------------------------------------------------
def test_running_mean_std_matches_numpy_over_batches() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(1000, 4)) * np.array([1.0, 10.0, 0.1, 1.0])
    rms = RunningMeanStd((4,), epsilon=0.0)
    for chunk in np.array_split(data, [1, 7, 100, 555]):
        rms.update(chunk)
    np.testing.assert_allclose(rms.mean, data.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(rms.var, data.var(axis=0), rtol=1e-10)
    assert rms.count == 1000 and rms.mean.dtype == np.float64
    restored = RunningMeanStd((4,))
    restored.load_state_dict(rms.state_dict())
    np.testing.assert_array_equal(restored.mean, rms.mean)


def test_reward_scaler_divides_by_return_std_and_round_trips() -> None:
    scaler = RewardScaler(num_envs=2, gamma=0.9)
    rng = np.random.default_rng(1)
    for _ in range(200):
        out = scaler(rng.normal(0.0, 5.0, size=2), ended=rng.random(2) < 0.1)
    assert out.shape == (2,) and 1.0 < math.sqrt(float(scaler.rms.var)) < 50.0
    restored = RewardScaler(num_envs=2, gamma=0.9)
    restored.load_state_dict(scaler.state_dict())
    np.testing.assert_array_equal(restored.returns, scaler.returns)
    assert float(restored.rms.var) == float(scaler.rms.var)


# --- vector env infos --------------------------------------------------------------------------
def test_cost_of_the_final_step_is_read_from_final_info() -> None:
    envs = make_vector_env([_Counter, _Counter])
    envs.reset(seed=env_seeds(7, 2))
    assert env_seeds(7, 2) == [7, 1007]
    for _ in range(2):
        envs.step(np.zeros((2, 1)))
    obs, _, _, truncated, info = envs.step(np.zeros((2, 1)))
    assert truncated.all()
    # the top level holds the reset info (no cost); the ended step's cost is in final_info
    cost, present = info_values(info, "cost", 2, required=True)
    np.testing.assert_array_equal(cost, [1.0, 1.0])
    assert present.all()
    idx, finals = final_observations(info, 2)
    assert idx.tolist() == [0, 1]
    np.testing.assert_array_equal(finals[0], [3, -3])
    np.testing.assert_array_equal(obs[0], [0, 0])  # reset observation of the next episode
    envs.close()


def test_missing_required_info_names_the_env() -> None:
    info = {"cost": np.array([0.0, 1.0]), "_cost": np.array([True, False])}
    with pytest.raises(KeyError, match=r"env\(s\) \[1\]"):
        info_values(info, "cost", 2, required=True)
    gamma = {"gamma": np.zeros((2, 3)), "_gamma": np.array([True, True])}
    with pytest.raises(ValueError, match=r"per-env shape \(3,\), expected \(2,\)"):
        info_values(gamma, "gamma", 2, shape=(2,))


# --- model -----------------------------------------------------------------------------------
def test_model_heads_layout_and_rpo_perturbation() -> None:
    torch.manual_seed(0)
    model = ActorCritic(
        6, {"action": 2, "gamma": 3}, distribution="perturbed_gaussian", rpo_alpha=0.5
    )
    assert model.action_dim == 5
    assert model.head_slices() == {"action": slice(0, 2), "gamma": slice(2, 5)}
    assert set(model.log_stds) == {"action", "gamma"}
    obs = torch.randn(8, 6)
    action, log_prob, value, cost_value = model.act(obs)
    assert action.shape == (8, 5) and log_prob.shape == value.shape == cost_value.shape == (8,)
    # re-evaluation in the update is perturbed (RPO), rollouts are not
    lp1, ent, _, _ = model.evaluate_actions(obs, action)
    lp2, _, _, _ = model.evaluate_actions(obs, action)
    assert not torch.allclose(lp1, lp2) and ent.shape == (8,)
    plain = ActorCritic(6, {"action": 2, "gamma": 3})
    plain.load_state_dict(model.state_dict())
    lp3, _, _, _ = plain.evaluate_actions(obs, action)
    lp4, _, _, _ = plain.evaluate_actions(obs, action)
    assert torch.equal(lp3, lp4)


def test_zero_size_heads() -> None:
    only_gamma = ActorCritic(4, {"action": 0, "gamma": 2})
    assert list(only_gamma.heads) == ["gamma"]
    assert only_gamma.mean_action(torch.zeros(1, 4)).shape == (1, 2)
    assert only_gamma.head_slices() == {"action": slice(0, 0), "gamma": slice(0, 2)}
    with pytest.raises(ValueError, match="1 dim"):
        ActorCritic(4, {"action": 0, "gamma": 0})


def test_action_heads_are_read_and_checked() -> None:
    class WithHeads(_Counter):
        def __init__(self, heads: dict[str, int] | None) -> None:
            super().__init__()
            self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
            self.action_heads = heads

    assert action_heads_of(WithHeads({"action": 2, "gamma": 1})) == {"action": 2, "gamma": 1}
    assert action_heads_of(WithHeads(None)) == {"action": 3}
    with pytest.raises(ValueError, match="sums to 2"):
        action_heads_of(WithHeads({"action": 1, "gamma": 1}))
    wide = WithHeads(None)
    wide.action_space = gym.spaces.Box(-2.0, 2.0, shape=(3,), dtype=np.float32)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        action_heads_of(wide)


# --- best-checkpoint rule --------------------------------------------------------------------
def test_best_eval_rule() -> None:
    limit = 0.25
    unsafe_good = {"return_mean": 5.0, "cost_mean": 0.5}
    unsafe_better = {"return_mean": 1.0, "cost_mean": 0.3}
    safe_low = {"return_mean": 0.5, "cost_mean": 0.2}
    safe_high = {"return_mean": 0.9, "cost_mean": 0.25}
    assert is_better_eval(unsafe_good, None, limit)
    assert is_better_eval(unsafe_better, unsafe_good, limit)  # lower cost while infeasible
    assert is_better_eval(safe_low, unsafe_better, limit)  # feasible beats infeasible
    assert not is_better_eval(unsafe_good, safe_low, limit)
    assert is_better_eval(safe_high, safe_low, limit)  # among feasible: higher return
    assert not is_better_eval(safe_low, safe_high, limit)


# --- atomic writes and plain-type checks --------------------------------------------------------
def test_atomic_save_replaces_and_leaves_no_tmp(tmp_path: Path) -> None:
    path = tmp_path / "x.pt"
    atomic_torch_save({"a": torch.ones(2), "n": 1}, path)
    atomic_torch_save({"a": torch.zeros(2), "n": 2}, path)
    assert safe_torch_load(path)["n"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["x.pt"]


def test_check_plain_rejects_what_weights_only_would_refuse(tmp_path: Path) -> None:
    check_plain({"a": [1, 2.0, "s", None, (True,)], "t": torch.zeros(1)})
    with pytest.raises(TypeError, match="numpy"):
        check_plain({"x": np.float64(1.0)})
    with pytest.raises(TypeError, match="TorchVersion"):
        atomic_torch_save({"v": torch.__version__}, tmp_path / "v.pt")
    assert not (tmp_path / "v.pt").exists()
