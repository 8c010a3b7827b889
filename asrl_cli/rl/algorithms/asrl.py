"""ASRL (the paper): PPO with a reward and a cost critic and a PID-Lagrangian multiplier.

One update, top to bottom:

1. **Rollout** (``OnPolicyAlgorithm``, ``asrl_cli/rl/rollout.py``): ``steps_per_env`` steps of
   ``num_envs`` envs into the ``(T, N, ...)`` buffer, in this process or in rollout workers.
2. **PID-Lagrangian step** (``PIDLagrangian.update``): lambda from the per-episode violation
   probability J_C of the episodes that ended in this rollout (unchanged if none ended).
3. **ASRL update** (``asrl_update``): reward and cost GAE from the two critics, advantage
   normalisation, then ``epochs x minibatches`` of gradient steps on::

       L_R   = E[min(r A_R, clip(r, 1-eps, 1+eps) A_R)]       reward surrogate (pessimistic)
       L_C   = E[max(r A_C, clip(r, 1-eps, 1+eps) A_C)]       cost surrogate (pessimistic)
       loss  = -(L_R - lambda L_C) [/ (1 + lambda)] - ent_coef H
               + vf_coef (L_V(V_R) + L_V(V_C))                 clipped value losses

   The paper writes L_C with ``min`` like L_R; for a cost that is the *optimistic* bound (the
   authors' crpo did this, reference notes 8.11); ``max`` keeps the clipped objective a lower
   bound of the Lagrangian ``J_R - lambda J_C``.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import torch
from torch import nn

from asrl_cli.rl.algorithms import register
from asrl_cli.rl.algorithms.base import Iteration, OnPolicyAlgorithm, TrainContext
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.gae import compute_gae
from asrl_cli.rl.model import ActorCritic
from asrl_cli.rl.normalize import RewardScaler
from asrl_cli.rl.pid_lagrangian import PIDLagrangian
from asrl_cli.rl.rollout import RolloutBuffer, RolloutStats


@register
class Asrl(OnPolicyAlgorithm):
    """PPO + PID-Lagrangian with the multi-head (action, gamma) actor."""

    name: ClassVar[str] = "asrl"

    def __init__(self, config: TrainConfig, context: TrainContext) -> None:
        super().__init__(config, context)
        algo = config.algorithm
        self.optimizer = torch.optim.Adam(
            self.agent.parameters(), lr=algo.lr, eps=algo.adam_eps, foreach=True
        )
        self.reward_scaler = (
            RewardScaler(config.num_envs, algo.gamma) if algo.reward_scaling else None
        )
        self.pid = PIDLagrangian.from_config(config)

    def before_rollout(self, update: int) -> None:
        algo = self.config.algorithm
        if algo.anneal_lr:  # linear to 0 over the run
            for group in self.optimizer.param_groups:
                group["lr"] = algo.lr * (1.0 - (update - 1) / self.config.num_updates)

    def learn(self, stats: RolloutStats, update: int) -> Iteration:
        assert self.rollout is not None
        lam = self.pid.update(stats.episode_costs)
        t_learn = time.perf_counter()
        losses = asrl_update(self.agent, self.optimizer, self.rollout.buffer, lam, self.config)
        update_s = time.perf_counter() - t_learn
        pid = self.pid.state
        row = {
            "lambda": lam,
            "gamma_mean": stats.gamma_all_mean,
            "gamma_std": stats.gamma_all_std,
            "pid_p": pid.p_term,
            "pid_i": pid.i_term,
            "pid_d": pid.d_term,
            **losses,
        }
        return Iteration(stats, row, update_s)

    @property
    def multiplier(self) -> float:
        return self.pid.lam

    # the layout of the resume files written before algorithms were pluggable
    def state_dict(self) -> dict[str, Any]:
        return {
            "model": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "pid": self.pid.state_dict(),
            "obs_normalizer": self.normalizer.state_dict(),
            "reward_scaler": None
            if self.reward_scaler is None
            else self.reward_scaler.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.pid.load_state_dict(state["pid"])
        self.normalizer.load_state_dict(state["obs_normalizer"])
        if self.reward_scaler is not None and state["reward_scaler"] is not None:
            self.reward_scaler.load_state_dict(state["reward_scaler"])


def _value_loss(
    pred: torch.Tensor, old: torch.Tensor, target: torch.Tensor, clip: float, clip_value: bool
) -> torch.Tensor:
    """0.5 * E[(V - target)^2], with PPO value clipping around the rollout values."""
    unclipped = (pred - target) ** 2
    if not clip_value:
        return 0.5 * unclipped.mean()
    clipped = (old + (pred - old).clamp(-clip, clip) - target) ** 2
    return 0.5 * torch.max(unclipped, clipped).mean()


def asrl_update(
    agent: ActorCritic,
    optimizer: torch.optim.Optimizer,
    buf: RolloutBuffer,
    lam: float,
    config: TrainConfig,
) -> dict[str, float]:
    """One ASRL policy/critic update on a full rollout, for a fixed multiplier ``lam``.

    :param agent: the actor-critic (updated in place).
    :param optimizer: its Adam optimiser (learning rate already annealed).
    :param buf: the rollout.
    :param lam: Lagrange multiplier lambda_k for this update.
    :param config: the run's config (its ``algorithm`` block is ASRL's).
    :return: mean losses and diagnostics over all minibatches.
    """
    cfg = config.algorithm
    num_steps, num_envs = buf.rewards.shape

    # --- 1. advantages and targets of both critics (T, N) ---
    adv_r, ret_r = compute_gae(
        buf.rewards,
        buf.values,
        buf.next_values,
        buf.terminated,
        buf.truncated,
        buf.final_values,
        cfg.gamma,
        cfg.gae_lambda,
    )
    adv_c, ret_c = compute_gae(
        buf.costs,
        buf.cost_values,
        buf.next_cost_values,
        buf.terminated,
        buf.truncated,
        buf.final_cost_values,
        cfg.gamma,
        cfg.gae_lambda,
    )

    # --- 2. flatten (T, N, ...) -> (B, ...) ---
    b = num_steps * num_envs
    b_obs = buf.obs.reshape(b, -1)  # (B, obs_dim)
    b_actions = buf.actions.reshape(b, -1)  # (B, A)
    b_log_probs = buf.log_probs.reshape(b)
    b_values, b_cost_values = buf.values.reshape(b), buf.cost_values.reshape(b)
    b_ret_r, b_ret_c = ret_r.reshape(b), ret_c.reshape(b)
    b_adv_r, b_adv_c = adv_r.reshape(b), adv_c.reshape(b)

    # --- 3. advantage normalisation over the whole batch (not per minibatch: with sparse
    # costs a minibatch may hold no cost at all and its std would blow up the rest) ---
    if cfg.norm_adv:
        b_adv_r = (b_adv_r - b_adv_r.mean()) / (b_adv_r.std() + 1e-8)
    if cfg.norm_cost:
        # Centring shifts every A_C by the same constant. For the unclipped surrogate that
        # term's gradient, c * E_old[grad r] = c * grad E_new[1], is zero in expectation, so
        # centring only reduces variance (it does move clipping boundaries slightly). Scaling
        # makes lambda act on a unit-variance cost signal regardless of how rare costs are.
        b_adv_c = (b_adv_c - b_adv_c.mean()) / (b_adv_c.std() + 1e-8)

    # --- 4. epochs x minibatches of the clipped Lagrangian surrogate ---
    scale = 1.0 / (1.0 + lam) if cfg.normalize_by_one_plus_lambda else 1.0
    sums = {k: 0.0 for k in ("loss_pi", "loss_v", "loss_vc", "entropy", "approx_kl", "clipfrac")}
    steps = 0
    for _ in range(cfg.epochs):
        for mb in torch.randperm(b).tensor_split(cfg.minibatches):
            log_prob, entropy, value, cost_value = agent.evaluate_actions(b_obs[mb], b_actions[mb])
            log_ratio = log_prob - b_log_probs[mb]
            ratio = log_ratio.exp()  # r_t(theta), (M,)
            ratio_clipped = ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip)
            a_r, a_c = b_adv_r[mb], b_adv_c[mb]

            surrogate_r = torch.min(ratio * a_r, ratio_clipped * a_r).mean()  # L_R, maximise
            surrogate_c = torch.max(ratio * a_c, ratio_clipped * a_c).mean()  # L_C, pessimistic
            loss_pi = -(surrogate_r - lam * surrogate_c) * scale
            loss_v = _value_loss(value, b_values[mb], b_ret_r[mb], cfg.clip, cfg.clip_value)
            loss_vc = _value_loss(
                cost_value, b_cost_values[mb], b_ret_c[mb], cfg.clip, cfg.clip_value
            )
            entropy_mean = entropy.mean()
            loss = loss_pi - cfg.ent_coef * entropy_mean + cfg.vf_coef * (loss_v + loss_vc)

            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm, foreach=True)
            optimizer.step()

            with torch.no_grad():
                sums["loss_pi"] += loss_pi.item()
                sums["loss_v"] += loss_v.item()
                sums["loss_vc"] += loss_vc.item()
                sums["entropy"] += entropy_mean.item()
                sums["approx_kl"] += ((ratio - 1.0) - log_ratio).mean().item()
                sums["clipfrac"] += ((ratio - 1.0).abs() > cfg.clip).float().mean().item()
            steps += 1
    return {k: v / steps for k, v in sums.items()}


__all__ = ["Asrl", "asrl_update"]
