"""PPO-Saute (Sootla et al., OmniSafe PPOSaute): plain PPO on the Saute MDP.

The constraint lives in the env (``asrl_cli/rl/saute.py``): the remaining budget z joins the
observation (after the normaliser: it passes through raw, as OmniSafe appends it after its
``ObsNormalize``) and the reward turns into ``unsafe_reward`` once z <= 0. The learner itself
is PPO with no cost term (weight 0). The cost critic is trained all the same (the authors ran
it with ``use_cost`` on) and is unused. Policy files carry the wrapper's settings in their
card, so ``LoadedPolicy.wrap_env`` adds z at evaluation.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym

from asrl_cli.rl.algorithms import register
from asrl_cli.rl.algorithms.omnisafe_ppo import PPOBaseline
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.normalize import ObsNormalizer
from asrl_cli.rl.saute import SauteObservation


@register
class PpoSaute(PPOBaseline):
    name: ClassVar[str] = "ppo_saute"

    @classmethod
    def wrap_env(cls, env: gym.Env, config: TrainConfig, training: bool) -> gym.Env:
        a = config.algorithm
        return SauteObservation(
            env, config.cost_limit, a.saute_gamma, a.max_ep_len, a.unsafe_reward, training
        )

    @classmethod
    def make_normalizer(cls, config: TrainConfig, obs_dim: int) -> ObsNormalizer:
        return ObsNormalizer(obs_dim, clip=config.obs_clip, raw_tail=1)

    def cost_weight(self, j_c: float | None) -> float:
        return 0.0  # the budget is in the state and the reward, not in the loss
