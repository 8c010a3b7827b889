"""TD3-Lagrangian (OmniSafe TD3Lag): twin reward critics whose target is
``min(Q'_1, Q'_2)`` at the *target* actor's next action plus clipped Gaussian noise; the cost
critic's target, inherited from DDPG, uses the online actor's action; actor and target networks
every ``policy_delay`` critic steps. The rest is ``off_policy.OffPolicyLagrangian``."""

from __future__ import annotations

from typing import ClassVar

import torch

from asrl_cli.rl.algorithms import register
from asrl_cli.rl.algorithms.off_policy import OffPolicyLagrangian


def td3_target_action(
    target_action: torch.Tensor, noise_std: float, noise_clip: float, noise: torch.Tensor
) -> torch.Tensor:
    """``clip(a' + clip(noise_std * eps, -c, c), -1, 1)`` for standard normal ``noise``."""
    return (target_action + (noise * noise_std).clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)


@register
class Td3Lag(OffPolicyLagrangian):
    name: ClassVar[str] = "td3_lag"
    reward_critics: ClassVar[int] = 2

    def policy_delay(self) -> int:
        return self.config.algorithm.policy_delay

    def next_values(self, next_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        algo = self.config.algorithm
        target = self.target_actor(next_obs)
        smoothed = td3_target_action(
            target, algo.policy_noise, algo.policy_noise_clip, torch.randn_like(target)
        )
        online = self.actor(next_obs)
        # one batched call: Q'_1 and Q'_2 at the smoothed target action, Q'_C at the online one
        actions = torch.stack([smoothed, smoothed, online])
        q = self.target_critics(next_obs, actions)
        return torch.min(q[0], q[1]), q[2]
