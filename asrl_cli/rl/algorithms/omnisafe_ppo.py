"""OmniSafe's on-policy machinery, shared by the baselines PPO-Lag, CPPO-PID, IPO, PPO-Saute
(the PPO update here) and CPO (its own actor step, ``cpo.py``).

Per update, as OmniSafe's ``PolicyGradient`` does it (``../shared/baselines-notes.md`` 2.1):

1. the rollout (asrl's collectors, ``steps_per_epoch`` steps in total over the envs);
2. J_C = violation probability of the last ``cost_window`` training episodes; the subclass
   turns it into the cost weight w (lambda, IPO's penalty; 0 for Saute);
3. optional per-step reward / cost standardisation (OmniSafe's RewardNormalize /
   CostNormalize wrappers), GAE(gamma, lambda) for reward and cost;
4. reward advantages standardised (population std), cost advantages only centred;
5. ``update_iters`` epochs over shuffled minibatches of ``batch_size``: one MSE step of the
   reward critic and of the cost critic (separate Adams, L2 on the weights, gradient clip),
   then one actor step on the clipped surrogate of ``A = (A_R - w A_C) / (1 + w)``; after
   each epoch KL(old || new) over the batch, stop once it exceeds ``target_kl``.

Networks are asrl's ``ActorCritic`` with the baselines' sizes and torch's default init
(OmniSafe's kaiming_uniform), a single action head (no gamma).
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar

import torch
from torch import nn

from asrl_cli.rl.algorithms.base import Iteration, OnPolicyAlgorithm, TrainContext
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.gae import compute_gae
from asrl_cli.rl.model import gaussian_log_prob
from asrl_cli.rl.multipliers import CostWindow
from asrl_cli.rl.normalize import StepNormalizer
from asrl_cli.rl.rollout import RolloutBuffer, RolloutStats


def gaussian_kl(
    mean_p: torch.Tensor, log_std_p: torch.Tensor, mean_q: torch.Tensor, log_std_q: torch.Tensor
) -> torch.Tensor:
    """KL(p || q) of diagonal Gaussians, per element (B, A)."""
    var_p, var_q = torch.exp(2 * log_std_p), torch.exp(2 * log_std_q)
    return log_std_q - log_std_p + (var_p + (mean_p - mean_q) ** 2) / (2 * var_q) - 0.5


def episodes_in_time_order(stats: RolloutStats) -> list[float]:
    """Summed costs of the episodes that ended, ordered by when they ended (rollout workers
    report their shares one after the other)."""
    ends = stats.episode_end_steps or list(range(len(stats.episode_costs)))
    order = sorted(range(len(ends)), key=lambda i: ends[i])
    return [stats.episode_costs[i] for i in order]


class OnPolicyBaseline(OnPolicyAlgorithm):
    """OmniSafe's on-policy learner up to the actor update (see the module docstring)."""

    weight_init: ClassVar[str] = "torch"

    def __init__(self, config: TrainConfig, context: TrainContext) -> None:
        if context.action_heads.get("gamma", 0):
            raise ValueError(
                f"{self.name} trains without the safety layer, but this scenario's filter has a "
                f"gamma head ({context.action_heads['gamma']} dims, adaptive gamma): train it on "
                "a scenario with agents.ego.safety.filter: false (e.g. navigation_e2e_nofilter)"
            )
        super().__init__(config, context)
        algo = config.algorithm
        self.reward_critic_optimizer = torch.optim.Adam(
            self.agent.reward_critic.parameters(), lr=algo.critic_lr, foreach=True
        )
        self.cost_critic_optimizer = torch.optim.Adam(
            self.agent.cost_critic.parameters(), lr=algo.critic_lr, foreach=True
        )
        self.window = CostWindow(algo.cost_window)
        self.reward_norm = StepNormalizer() if algo.reward_normalize else None
        self.cost_norm = StepNormalizer() if algo.cost_normalize else None
        self.weight = math.nan  # the cost weight of the last update

    def actor_parameters(self) -> list[nn.Parameter]:
        """Representation, heads and log-stds (the critics have their own optimisers)."""
        agent = self.agent
        return [
            *agent.representation.parameters(),
            *agent.heads.parameters(),
            *agent.log_stds.parameters(),
        ]

    # --- what a subclass decides ------------------------------------------------------------
    def cost_weight(self, j_c: float | None) -> float:
        """The weight w of A_C in this update, from J_C (None while no episode has ended)."""
        raise NotImplementedError

    def update(self, data: dict[str, torch.Tensor], weight: float) -> dict[str, float]:
        """The actor and critic steps on the prepared batch."""
        raise NotImplementedError

    def extra_row(self) -> dict[str, float]:
        """Further progress.csv columns of the subclass (multiplier terms)."""
        return {}

    # --- the update -------------------------------------------------------------------------
    def learn(self, stats: RolloutStats, update: int) -> Iteration:
        assert self.rollout is not None
        self.window.extend(episodes_in_time_order(stats))
        j_c = self.window.value()
        self.weight = self.cost_weight(j_c)
        t0 = time.perf_counter()
        data = self.prepare(self.rollout.buffer)
        losses = self.update(data, self.weight)
        update_s = time.perf_counter() - t0
        row = {
            "lambda": self.weight,
            "cost_window": math.nan if j_c is None else j_c,
            **losses,
            **self.extra_row(),
        }
        return Iteration(stats, row, update_s)

    def prepare(self, buf: RolloutBuffer) -> dict[str, torch.Tensor]:
        """GAE targets and the flattened batch with OmniSafe's advantage treatment."""
        algo = self.config.algorithm
        rewards, costs = buf.rewards, buf.costs
        if self.reward_norm is not None:
            rewards = torch.from_numpy(self.reward_norm.normalize_rows(rewards.numpy())).float()
        if self.cost_norm is not None:
            costs = torch.from_numpy(self.cost_norm.normalize_rows(costs.numpy())).float()
        gae = (algo.gamma, algo.gae_lambda)
        adv_r, ret_r = compute_gae(
            rewards, buf.values, buf.next_values, buf.terminated, buf.truncated,
            buf.final_values, *gae,
        )  # fmt: skip
        adv_c, ret_c = compute_gae(
            costs, buf.cost_values, buf.next_cost_values, buf.terminated, buf.truncated,
            buf.final_cost_values, *gae,
        )  # fmt: skip
        b = adv_r.numel()
        adv_r, adv_c = adv_r.reshape(b), adv_c.reshape(b)
        adv_r = (adv_r - adv_r.mean()) / (adv_r.std(unbiased=False) + 1e-8)
        adv_c = adv_c - adv_c.mean()  # OmniSafe centres the cost advantage, no scaling
        return {
            "obs": buf.obs.reshape(b, -1),
            "act": buf.actions.reshape(b, -1),
            "logp": buf.log_probs.reshape(b),
            "target_r": ret_r.reshape(b),
            "target_c": ret_c.reshape(b),
            "adv_r": adv_r,
            "adv_c": adv_c,
        }

    def critic_step(
        self,
        critic: nn.Module,
        optimizer: torch.optim.Optimizer,
        obs: torch.Tensor,
        target: torch.Tensor,
    ) -> float:
        """One MSE step with OmniSafe's L2 on the critic's weights and gradient clip."""
        algo = self.config.algorithm
        params = list(critic.parameters())
        loss = nn.functional.mse_loss(critic(obs).squeeze(-1), target)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        value = float(loss.item())
        coef = algo.critic_norm_coef
        if coef > 0:  # + coef * sum ||W||^2: its gradient 2 coef W added directly (no graph)
            with torch.no_grad():
                torch._foreach_add_([p.grad for p in params], params, alpha=2.0 * coef)
                norms = torch._foreach_norm(params, 2.0)
                value += coef * float(torch.stack(norms).pow(2).sum())
        nn.utils.clip_grad_norm_(params, algo.max_grad_norm, foreach=True)
        optimizer.step()
        return value

    def critic_epochs(self, data: dict[str, torch.Tensor]) -> dict[str, float]:
        """``update_iters`` epochs of minibatch critic steps (CPO's critics, after its actor)."""
        algo = self.config.algorithm
        agent, b = self.agent, data["obs"].shape[0]
        loss_v = loss_vc = 0.0
        steps = 0
        for _ in range(algo.update_iters):
            for mb in torch.randperm(b).split(algo.batch_size):
                loss_v += self.critic_step(
                    agent.reward_critic, self.reward_critic_optimizer, data["obs"][mb],
                    data["target_r"][mb],
                )  # fmt: skip
                loss_vc += self.critic_step(
                    agent.cost_critic, self.cost_critic_optimizer, data["obs"][mb],
                    data["target_c"][mb],
                )  # fmt: skip
                steps += 1
        return {"loss_v": loss_v / steps, "loss_vc": loss_vc / steps}

    # --- resume -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "model": self.agent.state_dict(),
            "reward_critic_optimizer": self.reward_critic_optimizer.state_dict(),
            "cost_critic_optimizer": self.cost_critic_optimizer.state_dict(),
            "obs_normalizer": self.normalizer.state_dict(),
            "cost_window": self.window.state_dict(),
            "reward_norm": None if self.reward_norm is None else self.reward_norm.state_dict(),
            "cost_norm": None if self.cost_norm is None else self.cost_norm.state_dict(),
            "weight": self.weight,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["model"])
        self.reward_critic_optimizer.load_state_dict(state["reward_critic_optimizer"])
        self.cost_critic_optimizer.load_state_dict(state["cost_critic_optimizer"])
        self.normalizer.load_state_dict(state["obs_normalizer"])
        self.window.load_state_dict(state["cost_window"])
        if self.reward_norm is not None:
            self.reward_norm.load_state_dict(state["reward_norm"])
        if self.cost_norm is not None:
            self.cost_norm.load_state_dict(state["cost_norm"])
        self.weight = float(state["weight"])

    @property
    def multiplier(self) -> float:
        return self.weight


class PPOBaseline(OnPolicyBaseline):
    """OmniSafe's PPO update with the combined advantage ``(A_R - w A_C) / (1 + w)``."""

    def __init__(self, config: TrainConfig, context: TrainContext) -> None:
        super().__init__(config, context)
        algo = config.algorithm
        self.actor_optimizer = torch.optim.Adam(
            self.actor_parameters(), lr=algo.actor_lr, foreach=True
        )

    def before_rollout(self, update: int) -> None:
        algo = self.config.algorithm
        if algo.anneal_lr:  # OmniSafe's LinearLR over the epochs, on the actor only
            for group in self.actor_optimizer.param_groups:
                group["lr"] = algo.actor_lr * (1.0 - (update - 1) / self.config.num_updates)

    def update(self, data: dict[str, torch.Tensor], weight: float) -> dict[str, float]:
        algo = self.config.algorithm
        agent = self.agent
        obs, act, logp = data["obs"], data["act"], data["logp"]
        adv = (data["adv_r"] - weight * data["adv_c"]) / (1.0 + weight)
        with torch.no_grad():
            old_mean, old_log_std = agent.policy(obs)
        actor_params = self.actor_parameters()
        b = obs.shape[0]
        sums = {"loss_pi": 0.0, "loss_v": 0.0, "loss_vc": 0.0, "entropy": 0.0, "clipfrac": 0.0}
        steps, epochs, kl = 0, 0, 0.0
        for _ in range(algo.update_iters):
            for mb in torch.randperm(b).split(algo.batch_size):
                sums["loss_v"] += self.critic_step(
                    agent.reward_critic, self.reward_critic_optimizer, obs[mb], data["target_r"][mb]
                )
                sums["loss_vc"] += self.critic_step(
                    agent.cost_critic, self.cost_critic_optimizer, obs[mb], data["target_c"][mb]
                )
                mean, log_std = agent.policy(obs[mb])
                ratio = torch.exp(gaussian_log_prob(act[mb], mean, log_std) - logp[mb])
                clipped = ratio.clamp(1.0 - algo.clip, 1.0 + algo.clip)
                entropy = (0.5 + 0.5 * math.log(2 * math.pi) + log_std).sum()
                loss_pi = -torch.min(ratio * adv[mb], clipped * adv[mb]).mean()
                loss = loss_pi - algo.entropy_coef * entropy
                self.actor_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(actor_params, algo.max_grad_norm, foreach=True)
                self.actor_optimizer.step()
                sums["loss_pi"] += float(loss_pi.item())
                sums["entropy"] += float(entropy.item())
                sums["clipfrac"] += float(((ratio - 1.0).abs() > algo.clip).float().mean().item())
                steps += 1
            epochs += 1
            with torch.no_grad():
                mean, log_std = agent.policy(obs)
                kl = float(gaussian_kl(old_mean, old_log_std, mean, log_std).sum(-1).mean())
            if algo.kl_early_stop and kl > algo.target_kl:
                break
        out = {k: v / steps for k, v in sums.items()}
        out["approx_kl"] = kl
        out["update_epochs"] = float(epochs)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "actor_optimizer": self.actor_optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])


__all__ = [
    "OnPolicyBaseline",
    "PPOBaseline",
    "episodes_in_time_order",
    "gaussian_kl",
]
