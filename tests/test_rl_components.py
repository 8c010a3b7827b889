"""Unit checks of the trainer's building blocks: config, frame stack, normaliser, the rollout
loop's env handling, model heads and the numpy rollout policy, atomic writes."""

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
from asrl_cli.rl.model import RolloutPolicy, gaussian_log_prob
from asrl_cli.rl.normalize import ObsNormalizer
from asrl_cli.rl.ppo import action_heads_of, is_better_eval
from asrl_cli.rl.rollout import EnvRunner, RolloutBuffer, env_seeds, rollout_generator


# --- config ----------------------------------------------------------------------------------
def test_config_defaults_are_the_papers_and_round_trip() -> None:
    cfg = TrainConfig()
    algo = cfg.algorithm
    assert algo.name == "asrl"
    assert (cfg.total_steps, algo.lr, cfg.num_envs, cfg.steps_per_env) == (1_000_000, 3e-4, 4, 2048)
    assert (algo.minibatches, algo.epochs, algo.gamma, algo.gae_lambda) == (32, 10, 0.99, 0.95)
    assert (algo.pid_kp, algo.pid_ki, algo.pid_kd, algo.pid_ema_alpha, algo.pid_delay) == (
        10.0,
        0.1,
        0.1,
        0.95,
        1,
    )
    assert (cfg.cost_limit, algo.lagrange_init, algo.lagrange_max, cfg.frame_stack) == (
        0.25,
        1.0,
        100.0,
        5,
    )
    assert algo.actor_hidden == (64, 64) and algo.distribution == "gaussian"
    assert algo.rpo_alpha == 0.5 and cfg.num_updates == 123 and cfg.batch_size == 8192
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert isinstance(cfg.to_dict()["algorithm"]["actor_hidden"], list)


def test_config_without_algorithm_loads_as_asrl() -> None:
    """Configs, cards and resume files written before `training.algorithm` existed were flat."""
    flat = {"num_envs": 2, "pid_kp": 1.0, "distribution": "perturbed_gaussian", "frame_stack": 1}
    cfg = TrainConfig.from_dict(flat)
    assert cfg.algorithm.name == "asrl" and cfg.algorithm.pid_kp == 1.0
    assert cfg.algorithm.distribution == "perturbed_gaussian" and cfg.frame_stack == 1
    assert TrainConfig(algorithm={"pid_kp": 2.0}).algorithm.name == "asrl"  # name defaults
    with pytest.raises(ValueError, match="pid_kp -> algorithm.pid_kp"):
        TrainConfig.from_dict({"pid_kp": 1.0, "algorithm": {"name": "asrl"}})
    assert cfg.replace(lr=1e-4).algorithm.lr == 1e-4  # an ASRL key, as before


def test_each_algorithm_accepts_only_its_own_keys() -> None:
    with pytest.raises(ValueError, match="pid_kp"):
        TrainConfig(algorithm={"name": "td3_lag", "pid_kp": 1.0})
    with pytest.raises(ValueError, match="unknown|does not match|name"):
        TrainConfig(algorithm={"name": "sac_lag"})
    td3 = TrainConfig(algorithm={"name": "td3_lag"})
    assert td3.algorithm.policy_delay == 2 and td3.batch_size == 2048  # steps per epoch
    assert td3.num_updates == 489  # ceil(1M / 2048)
    with pytest.raises(ValueError, match="does not divide by num_envs"):
        TrainConfig(num_envs=3, algorithm={"name": "ppo_lag"})
    # switching the algorithm keeps nothing of the previous one's keys
    assert TrainConfig().replace(algorithm={"name": "cpo"}).algorithm.target_kl == 0.01


def test_config_rejects_typos_and_bad_values() -> None:
    with pytest.raises(ValueError, match="unknown TrainConfig field.*pid_kpp"):
        TrainConfig.from_dict({"pid_kpp": 1.0})
    with pytest.raises(ValueError, match="distribution"):
        TrainConfig(algorithm={"distribution": "beta"})
    with pytest.raises(ValueError, match="minibatches"):
        TrainConfig(num_envs=1, steps_per_env=4, minibatches=8)
    with pytest.raises(ValueError, match="num_envs"):
        TrainConfig(num_envs=0)
    with pytest.raises(ValueError, match="rollout_workers"):
        TrainConfig(rollout_workers=-1)
    with pytest.raises(ValueError, match="rollout_workers=5 exceeds num_envs=4"):
        TrainConfig(num_envs=4, rollout_workers=5)  # a worker without an env would idle
    assert TrainConfig(num_envs=4, rollout_workers=4).rollout_workers == 4


def test_removed_async_envs_key() -> None:
    # saved configs (policy cards, resume files) carry async_envs: false and still load
    assert TrainConfig.from_dict({"async_envs": False}) == TrainConfig()
    assert "async_envs" not in TrainConfig().to_dict()
    with pytest.raises(ValueError, match="async_envs was removed.*rollout_workers"):
        TrainConfig.from_dict({"async_envs": True})
    assert TrainConfig(rollout_workers="auto").rollout_workers == "auto"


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


# --- the rollout loop's env handling ------------------------------------------------------------
class _CostCounter(_Counter):
    """_Counter with a gamma head reported in info (shape from ``gamma_dims``)."""

    action_heads = {"action": 0, "gamma": 1}

    def __init__(self, gamma_dims: int = 1, report_cost: bool = True) -> None:
        super().__init__()
        self.gamma_dims, self.report_cost = gamma_dims, report_cost

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = super().step(action)
        if not self.report_cost:
            info.pop("cost")
        info["gamma"] = np.full(self.gamma_dims, 0.5)
        return obs, 1.0, terminated, truncated, info


def _run(envs: list[gym.Env], steps: int) -> tuple[RolloutBuffer, Any, RolloutPolicy]:
    torch.manual_seed(0)
    model = ActorCritic(2, {"action": 0, "gamma": 1})
    policy = RolloutPolicy(model)
    runner = EnvRunner(envs, env_seeds(7, len(envs)), slice(0, 1))
    buf = RolloutBuffer.allocate(steps, len(envs), 2, 1, 1)
    norm = ObsNormalizer(2)
    result = runner.collect(policy, buf, norm, None, rollout_generator(7, 0, 1))
    return buf, (result, norm, runner), policy


def test_final_step_cost_and_truncation_bootstrap() -> None:
    assert env_seeds(7, 2) == [7, 1007]
    buf, (result, norm, runner), policy = _run([_CostCounter(), _CostCounter()], 4)
    # _Counter truncates at its 3rd step with cost 1 on that step; reward 1 per step
    np.testing.assert_array_equal(buf.truncated[:, 0].numpy(), [0, 0, 1, 0])
    np.testing.assert_array_equal(buf.costs[:, 0].numpy(), [0, 0, 1, 0])
    assert result.episode_returns == [3.0, 3.0] and result.episode_costs == [1.0, 1.0]
    assert result.episode_lengths == [3, 3]
    # the truncated step bootstraps from the final observation [3, -3], not the reset one
    # (normalised with the statistics of that step: the observations of steps 0, 1, 2)
    at_step_2 = ObsNormalizer(2)
    for k in range(3):
        at_step_2.rms.update(np.array([[k, -k], [k, -k]], dtype=np.float32))
    expected, _ = policy.values(at_step_2(np.array([[3.0, -3.0], [3.0, -3.0]])))
    np.testing.assert_allclose(buf.final_values[2].numpy(), expected, rtol=1e-6)
    assert buf.final_values[[0, 1, 3]].abs().sum() == 0
    np.testing.assert_array_equal(runner.obs, [[1.0, -1.0], [1.0, -1.0]])  # next episode
    # the normaliser saw every acting observation: 4 steps x 2 envs, all in the delta
    assert result.obs_delta[0] == 8 and norm.rms.count == pytest.approx(8 + 1e-4)
    np.testing.assert_allclose(buf.gammas.numpy(), 0.5)  # info["gamma"], not the raw head


def test_missing_cost_or_bad_gamma_names_the_env() -> None:
    with pytest.raises(KeyError, match=r"env 1 did not report info\['cost'\]"):
        _run([_CostCounter(), _CostCounter(report_cost=False)], 2)
    with pytest.raises(ValueError, match=r"env 0: info\['gamma'\] has shape \(3,\)"):
        _run([_CostCounter(gamma_dims=3)], 2)


def test_rollout_policy_equals_the_torch_model() -> None:
    torch.manual_seed(1)
    for actor, critic, activation in (((64, 64), (64, 64), "tanh"), ((16,), (8, 8), "relu")):
        model = ActorCritic(
            12,
            {"action": 2, "gamma": 1},
            actor_hidden=actor,
            critic_hidden=critic,
            activation=activation,
            init_log_std=-0.5,
        )
        for param in model.parameters():
            param.data.normal_(0.0, 0.3)
        policy = RolloutPolicy(model)
        assert (policy.layers is None) == (len(actor) != len(critic))  # fused if same depth
        obs = np.random.default_rng(0).normal(size=(3, 12)).astype(np.float32)
        action, log_prob, value, cost_value = policy.act(obs, np.random.default_rng(0))
        x = torch.from_numpy(obs)
        with torch.no_grad():
            mean = model.mean_action(x)
            np.testing.assert_allclose(value, model.value(x).numpy(), atol=1e-5)
            np.testing.assert_allclose(cost_value, model.cost_value(x).numpy(), atol=1e-5)
            expected = gaussian_log_prob(torch.from_numpy(action), mean, model.log_std())
        np.testing.assert_allclose(log_prob, expected.numpy(), atol=1e-5)
        assert action.dtype == np.float32 and action.shape == (3, 3)
        # the same generator state gives the same actions
        again, *_ = policy.act(obs, np.random.default_rng(0))
        np.testing.assert_array_equal(action, again)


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
