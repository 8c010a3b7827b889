"""The Saute MDP (Sootla et al. 2022) as a gymnasium wrapper: the remaining safety budget z.

As OmniSafe's ``SauteAdapter``: the per-step budget is ``B = d (1 - g^T) / ((1 - g) T)`` with
d the cost limit, g = ``saute_gamma`` and T = ``max_ep_len``; z starts at 1 at every reset and
after each step ``z <- (z - cost / B) / g``; z is appended to the observation, and while
training the reward of a step that leaves z <= 0 is replaced by ``unsafe_reward`` (the env's
own reward stays in ``info["env_reward"]``, so logged returns are the env's).

In asrl's envs a collision ends the episode (cost 0 or 1 per episode), so z <= 0 happens only
at the collision step: PPO-Saute is PPO whose collision step earns ``unsafe_reward`` (-1)
instead of its progress, with ``z = g^-t`` as a clock feature. For a truncated episode the
final observation carries the episode's own last z (OmniSafe's adapter appends the reset
value 1 there, a difference only where a time limit bootstraps).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np


def saute_budget(cost_limit: float, saute_gamma: float, max_ep_len: int) -> float:
    """The per-step budget B of OmniSafe's Saute adapter."""
    g, t = float(saute_gamma), int(max_ep_len)
    if g == 1.0:
        return float(cost_limit)
    return float(cost_limit) * (1.0 - g**t) / ((1.0 - g) * t)


class SauteObservation(gym.Wrapper):
    """Append the Saute budget z to a flat Box observation (see the module docstring).

    :param env: env with a 1-D Box observation (frame-stacked already).
    :param cost_limit: the safety budget d (``training.cost_limit``).
    :param saute_gamma: g.
    :param max_ep_len: T.
    :param unsafe_reward: reward of a step that leaves z <= 0.
    :param replace_reward: False for evaluation: only the observation changes.
    """

    def __init__(
        self,
        env: gym.Env,
        cost_limit: float,
        saute_gamma: float,
        max_ep_len: int,
        unsafe_reward: float,
        replace_reward: bool = True,
    ) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"Saute needs a flat Box observation space, got {space}")
        self.budget = saute_budget(cost_limit, saute_gamma, max_ep_len)
        self.saute_gamma = float(saute_gamma)
        self.unsafe_reward = float(unsafe_reward)
        self.replace_reward = bool(replace_reward)
        # z grows as g^-t (and falls by 1/B per unit of cost): far bounds, like the envs' own
        self.observation_space = gym.spaces.Box(
            low=np.append(space.low, np.float32(-1e6)).astype(space.dtype),
            high=np.append(space.high, np.float32(1e6)).astype(space.dtype),
            dtype=space.dtype,
        )
        self.z = 1.0

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        return np.append(np.asarray(obs), np.asarray(self.z, dtype=obs.dtype))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.z = 1.0
        return self._augment(obs), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.z = (self.z - float(info["cost"]) / self.budget) / self.saute_gamma
        if self.replace_reward:
            info = {**info, "env_reward": float(reward)}
            if self.z <= 0.0:
                reward = self.unsafe_reward
        return self._augment(obs), reward, terminated, truncated, info


__all__ = ["SauteObservation", "saute_budget"]
