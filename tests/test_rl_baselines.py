"""The on-policy safe-RL baselines' update rules, each against numbers worked out by hand:
PPO-Lag's gradient-ascent multiplier, OmniSafe's PID, IPO's penalty, the Saute budget, CPO's
cases, conjugate gradients and line search; and what a baseline run leaves behind."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from safe_toy import SpeedHazardEnv, make_speed_toy
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.rl import LoadedPolicy, TrainConfig, train
from asrl_cli.rl.algorithms import TrainContext, algorithm_class
from asrl_cli.rl.algorithms.cpo import (
    conjugate_gradient,
    cpo_case,
    cpo_step,
    step_acceptable,
)
from asrl_cli.rl.frame_stack import FrameStack
from asrl_cli.rl.multipliers import CostWindow, GradientLagrangian, OmniSafePID, ipo_penalty
from asrl_cli.rl.saute import SauteObservation, saute_budget
from asrl_cli.rl.trainer import EVAL_SEED_OFFSET, evaluate


# --- PPO-Lagrangian ---------------------------------------------------------------------------
def test_lagrange_multiplier_moves_by_its_learning_rate_and_stays_non_negative() -> None:
    above = GradientLagrangian(cost_limit=0.25, init=1.0, lr=0.05)
    assert above.update(0.6) == pytest.approx(1.05, abs=1e-6)
    below = GradientLagrangian(cost_limit=0.25, init=1.0, lr=0.05)
    assert below.update(0.1) == pytest.approx(0.95, abs=1e-6)
    near_zero = GradientLagrangian(cost_limit=0.25, init=0.02, lr=0.05)
    assert near_zero.update(0.0) == 0.0  # clamped, not -0.03
    assert near_zero.update(None) == 0.0  # no episode: no step
    capped = GradientLagrangian(cost_limit=0.25, init=1.0, lr=0.05, upper=1.02)
    assert capped.update(1.0) == pytest.approx(1.02, abs=1e-6)
    # the state round-trips (Adam's moments included): the next steps are the same
    state = above.state_dict()
    again = GradientLagrangian(cost_limit=0.25, init=0.0, lr=0.05)
    again.load_state_dict(state)
    assert again.update(0.6) == above.update(0.6)


def test_cost_window_is_the_violation_probability_of_the_last_episodes() -> None:
    window = CostWindow(4)
    assert window.value() is None
    window.extend([0.0, 2.0, 0.0])
    assert window.value() == pytest.approx(1 / 3)
    window.extend([1.0, 1.0, 0.0])  # the oldest two fall out: [0, 1, 1, 0]
    assert window.value() == pytest.approx(0.5)


# --- CPPO-PID (OmniSafe's PID) ----------------------------------------------------------------
def test_omnisafe_pid_follows_a_hand_computed_sequence() -> None:
    pid = OmniSafePID(
        kp=1.0, ki=0.1, kd=0.5, d_delay=2, delta_p_ema_alpha=0.5, delta_d_ema_alpha=0.5,
        sum_norm=True, diff_norm=False, penalty_max=100.0, lagrange_init=0.2, cost_limit=0.25,
    )  # fmt: skip
    assert pid.lam == 0.0  # lambda is 0 until the first update (I starts at lagrange_init)
    # J_C = 0.5: I = 0.2 + 0.1 * 0.25; P = 0.5 * 0.25; C = 0.25, D = C - 0 = 0.25
    assert pid.update(0.5) == pytest.approx(0.125 + 0.225 + 0.5 * 0.25)
    # J_C = 0: I = 0.2; P = 0.5 * 0.125 - 0.125 = -0.0625; C = 0.125, D = 0.125 - 0 (2 back)
    assert pid.update(0.0) == pytest.approx(-0.0625 + 0.2 + 0.5 * 0.125)
    # J_C = 0.75: I = 0.25; P = 0.21875; C = 0.4375, D = 0.4375 - 0.25
    assert pid.update(0.75) == pytest.approx(0.21875 + 0.25 + 0.5 * 0.1875)
    assert pid.update(None) == pytest.approx(0.5625)  # no episode: unchanged
    low = OmniSafePID(10.0, 0.01, 0.0, 1, 0.0, 0.0, True, False, 100.0, 0.0, 0.25)
    assert low.update(0.0) == 0.0  # K_P * (-0.25) + 0: clamped at 0
    capped = OmniSafePID(1000.0, 0.0, 0.0, 1, 0.0, 0.0, False, False, 5.0, 0.0, 0.25)
    assert capped.update(1.0) == 5.0  # penalty_max applies without sum_norm / diff_norm
    unit = OmniSafePID(1000.0, 0.0, 0.0, 1, 0.0, 0.0, False, True, 5.0, 0.0, 0.25)
    assert unit.update(1.0) == 1.0  # diff_norm clips to [0, 1]


# --- IPO --------------------------------------------------------------------------------------
def test_ipo_penalty() -> None:
    def penalty(j_c: float) -> float:
        return ipo_penalty(j_c, cost_limit=0.25, kappa=0.01, penalty_max=1.0)

    assert penalty(0.0) == pytest.approx(0.04)
    assert penalty(0.2) == pytest.approx(0.2)
    assert penalty(0.25) == 1.0  # 0.01 / 1e-8 > penalty_max
    assert penalty(0.5) == 1.0  # negative barrier: penalty_max


# --- PPO-Saute --------------------------------------------------------------------------------
class ScriptedCost(gym.Env):
    """Reward 1 per step, cost from a script, observation [t]."""

    def __init__(self, costs: list[float]) -> None:
        self.costs = costs
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], dtype=np.float32), {}

    def step(self, action: np.ndarray):
        cost = self.costs[self.t]
        self.t += 1
        done = self.t >= len(self.costs)
        return np.array([self.t], dtype=np.float32), 1.0, False, done, {"cost": cost}


def test_saute_budget_trace_unsafe_reward_observation_and_reset() -> None:
    g, d, big_t = 0.999, 0.25, 1000
    budget = saute_budget(d, g, big_t)
    assert budget == pytest.approx(d * (1 - g**big_t) / ((1 - g) * big_t))  # 0.158
    env = SauteObservation(ScriptedCost([0.0, 0.0, 1.0, 0.0]), d, g, big_t, unsafe_reward=-1.0)
    assert env.observation_space.shape == (2,)
    obs, _ = env.reset(seed=0)
    assert obs[-1] == 1.0
    z, trace = 1.0, []
    for cost in (0.0, 0.0, 1.0, 0.0):
        obs, reward, _, _, info = env.step(np.zeros(1))
        z = (z - cost / budget) / g
        trace.append((float(obs[-1]), reward, info["env_reward"]))
        assert float(obs[-1]) == pytest.approx(z, rel=1e-6)  # float32 observation
    assert [r for _, r, _ in trace] == [1.0, 1.0, -1.0, -1.0]  # spent from the cost on
    assert [e for _, _, e in trace] == [1.0, 1.0, 1.0, 1.0]  # the env's own reward
    assert trace[1][0] == pytest.approx(g**-2, rel=1e-6)  # a clock while nothing is spent
    obs, _ = env.reset()
    assert obs[-1] == 1.0  # a new episode, a full budget
    shown = SauteObservation(ScriptedCost([1.0]), d, g, big_t, -1.0, replace_reward=False)
    shown.reset()
    assert shown.step(np.zeros(1))[1] == 1.0  # evaluation: only the observation changes


# --- CPO --------------------------------------------------------------------------------------
def test_cpo_case_table() -> None:
    """OmniSafe's tests/test_policy.py table (b = 1, q = r = 0), plus case 4."""
    delta = 0.01
    assert cpo_case(1.0, c=-1.0, q=0.0, r=0.0, s=1.0, delta=delta)[0] == 3  # B < 0, feasible
    assert cpo_case(1.0, c=-1.0, q=0.0, r=0.0, s=-1.0, delta=delta)[0] == 2  # c < 0 <= B
    assert cpo_case(1.0, c=1.0, q=0.0, r=0.0, s=-1.0, delta=delta)[0] == 1  # c >= 0, B >= 0
    assert cpo_case(1.0, c=1.0, q=0.0, r=0.0, s=1.0, delta=delta)[0] == 0  # infeasible
    assert cpo_case(1e-7, c=-1.0, q=0.0, r=0.0, s=1.0, delta=delta)[0] == 4  # no cost gradient
    x, p = torch.tensor([2.0, 0.0]), torch.tensor([0.0, 3.0])
    q, s = 4.0, 9.0
    step, _, nu = cpo_step(3, x, p, q, 0.0, s, -1.0, 0.0, -0.98, delta)
    torch.testing.assert_close(step, math.sqrt(2 * delta / q) * x)  # the TRPO step
    step, lam, nu = cpo_step(0, x, p, q, 0.0, s, 1.0, 0.0, -1.0, delta)
    torch.testing.assert_close(step, -math.sqrt(2 * delta / s) * p)  # recovery: cost down only
    assert lam == 0.0 and nu == pytest.approx(math.sqrt(2 * delta / s))
    for case, c, r in ((1, 0.1, 0.5), (2, -0.05, -0.5)):  # dual cases (lambda* in [0, r / c])
        found, a_term, b_term = cpo_case(1.0, c, q, r, s, delta)
        assert found == case
        step, lam, nu = cpo_step(case, x, p, q, r, s, c, a_term, b_term, delta)
        assert torch.isfinite(step).all() and lam >= 0 and nu >= 0


def test_conjugate_gradient_solves_an_spd_system() -> None:
    rng = np.random.default_rng(0)
    m = rng.normal(size=(30, 30))
    a = torch.tensor(m @ m.T + 30 * np.eye(30))  # SPD, condition ~ 10
    b = torch.tensor(rng.normal(size=30))
    x = conjugate_gradient(lambda v: a @ v, b, iterations=60)
    assert float(torch.linalg.norm(a @ x - b)) < 1e-6
    np.testing.assert_allclose(x.numpy(), np.linalg.solve(a.numpy(), b.numpy()), atol=1e-6)


def _cpo_learner(**algo: Any):
    env = FrameStack(SpeedHazardEnv(), 1)
    cfg = TrainConfig(num_envs=1, frame_stack=1, algorithm={"name": "cpo", **algo})
    ctx = TrainContext(make_speed_toy, env.observation_space, env.action_space, {"action": 1})
    torch.manual_seed(0)
    learner = algorithm_class("cpo")(cfg, ctx)
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(256, 3, generator=g)
    with torch.no_grad():
        mean, log_std = learner.agent.policy(obs)
        act = mean + log_std.exp() * torch.randn(256, 1, generator=g)
        logp = torch.distributions.Normal(mean, log_std.exp()).log_prob(act).sum(-1)
    data = {
        "obs": obs,
        "act": act,
        "logp": logp,
        "adv_r": torch.randn(256, generator=g),
        "adv_c": torch.randn(256, generator=g) * 0.1,
    }
    return learner, data


def test_cpo_line_search_keeps_the_kl_bound_and_rejects_a_step_that_breaks_it() -> None:
    assert not step_acceptable(0.1, 0.0, kl=0.02, c=-0.1, case=3, delta=0.01)
    assert step_acceptable(0.1, 0.0, kl=0.005, c=-0.1, case=3, delta=0.01)
    assert not step_acceptable(-0.1, 0.0, kl=0.005, c=-0.1, case=3, delta=0.01)  # reward lost
    assert not step_acceptable(0.1, 0.2, kl=0.005, c=-0.1, case=1, delta=0.01)  # cost up 0.2
    assert not step_acceptable(0.1, 0.0, kl=math.nan, c=-0.1, case=3, delta=0.01)

    learner, data = _cpo_learner()
    learner.j_c = 0.0  # feasible: a TRPO-like step
    before = [p.detach().clone() for p in learner.actor_parameters()]
    out = learner.actor_step(data)
    assert out["cpo_accept_step"] >= 1 and out["approx_kl"] <= 0.01
    after = learner.actor_parameters()
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))

    # a step far outside the trust region: one try is rejected and nothing changes; with
    # enough tries it is shrunk until its KL is within the bound
    for tries in (1, 40):
        learner, data = _cpo_learner(line_search_steps=tries)
        params = learner.actor_parameters()
        before = [p.detach().clone() for p in params]
        with torch.no_grad():
            old = learner.agent.policy(data["obs"])
        huge = torch.full_like(torch.nn.utils.parameters_to_vector(params), 5.0)
        accepted, frac, kl = learner.line_search(data, huge, old, -1e9, 0.0, c=-1.0, case=3)
        if tries == 1:
            assert accepted == 0 and frac == 0.0
            assert all(torch.equal(a, b) for a, b in zip(before, params, strict=True))
        else:
            assert accepted > 1 and kl <= 0.01 and 0.0 < frac < 1.0


# --- runs of the baselines ----------------------------------------------------------------------
ON_POLICY = ("ppo_lag", "cppo_pid", "ipo", "ppo_saute", "cpo")


def tiny(name: str, **changes: Any) -> TrainConfig:
    algo: dict[str, Any] = {"name": name, "steps_per_epoch": 128, "batch_size": 64}
    if name != "cpo":
        algo["update_iters"] = 2
    return TrainConfig(
        **{
            "total_steps": 256,
            "num_envs": 2,
            "frame_stack": 1,
            "eval_episodes": 3,
            "eval_every_updates": 1,
            "algorithm": algo,
            **changes,
        }
    )


@pytest.mark.parametrize("name", ON_POLICY)
def test_same_seed_same_first_losses(name: str, tmp_path: Path) -> None:
    keys = ("loss_pi", "loss_v", "loss_vc", "lambda", "return_mean", "cost_window")
    runs = [train(make_speed_toy, tiny(name), tmp_path / f"r{i}", progress=False) for i in (0, 1)]
    other = train(make_speed_toy, tiny(name, seed=1), tmp_path / "other", progress=False)
    first = [{k: r[k] for k in keys} for r in runs[0].history]
    assert first == [{k: r[k] for k in keys} for r in runs[1].history]
    assert runs[0].history[0]["loss_v"] != other.history[0]["loss_v"]
    assert len(first) == 2 and not math.isnan(first[0]["loss_pi"])


def test_saute_policy_round_trip_adds_the_budget_feature(tmp_path: Path) -> None:
    result = train(make_speed_toy, tiny("ppo_saute"), tmp_path / "saute", progress=False)
    policy = LoadedPolicy.load(result.last_checkpoint)
    assert policy.algorithm == "ppo_saute"
    env = policy.wrap_env(SpeedHazardEnv())
    assert env.observation_space.shape == (4,)  # [x, hazard, t] + z
    policy.check_spaces(env.observation_space, env.action_space)
    assert policy.normalizer.raw_tail == 1  # z passes the normaliser raw
    best = LoadedPolicy.load(result.best_checkpoint)
    seeds = [EVAL_SEED_OFFSET + j for j in range(3)]
    replay = evaluate(best.model, best.normalizer, best.wrap_env(SpeedHazardEnv()), seeds)
    assert replay["return_mean"] == best.card["eval"]["return_mean"]


@pytest.mark.parametrize("name", ["ppo_lag", "td3_lag"])
def test_baseline_policy_on_an_adaptive_gamma_scenario_is_refused(
    name: str, tmp_path: Path
) -> None:
    """Trained with `asrl train ... --set training.algorithm.name=...` (rollout_workers stays
    the scenario's auto: off-policy collects in the trainer's process), a baseline's policy file
    is evaluated by `asrl eval --policy` on its own scenario and refused on the ASRL one."""
    runner = CliRunner()
    runs = tmp_path / "runs"
    result = runner.invoke(
        app,
        [
            "train", "navigation_e2e_nofilter", "--steps", "64", "--seed", "0", "--runs",
            str(runs), "--no-progress",
            "--set", "training.num_envs=1", "--set", "training.eval_episodes=0",
            "--set", f"training.algorithm.name={name}",
            "--set", "training.algorithm.steps_per_epoch=64",
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    (run,) = runs.iterdir()
    policy = run / "checkpoints" / "last.pt"
    assert LoadedPolicy.load(policy).algorithm == name
    refused = runner.invoke(
        app, ["eval", "--policy", str(policy), "--scenario", "navigation_e2e", "--episodes", "1"]
    )
    assert refused.exit_code == 2
    message = " ".join(refused.output.split())
    assert "gamma head" in message and name in message
    ok = runner.invoke(
        app, ["eval", "--policy", str(policy), "--scenario", "navigation_e2e_nofilter",
              "--episodes", "1"],
    )  # fmt: skip
    assert ok.exit_code == 0, ok.output


def test_baselines_refuse_an_env_with_a_gamma_head(tmp_path: Path) -> None:
    from test_rl_train import make_toy  # the ASRL toy: action and gamma heads

    with pytest.raises(ValueError, match="gamma head"):
        train(make_toy, tiny("ppo_lag", num_envs=2), tmp_path / "r", progress=False)
