"""DDPG-Lagrangian (OmniSafe DDPGLag): one reward critic and one cost critic, both bootstrapped
from the target critics at the *online* actor's next action (as OmniSafe's DDPG does), the
actor stepped with every critic step. Everything else is ``off_policy.OffPolicyLagrangian``."""

from __future__ import annotations

from typing import ClassVar

import torch

from asrl_cli.rl.algorithms import register
from asrl_cli.rl.algorithms.off_policy import OffPolicyLagrangian


@register
class DdpgLag(OffPolicyLagrangian):
    name: ClassVar[str] = "ddpg_lag"
    reward_critics: ClassVar[int] = 1

    def next_values(self, next_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q = self.target_critics(next_obs, self.actor(next_obs))  # (2, B): Q_R', Q_C'
        return q[0], q[1]
