"""A small safe-RL env for the baselines' tests: speed against hazards, no gamma head.

A 1-D run to x = 1 within 12 steps. action[0] in [-1, 1] sets the speed v = (a + 1) / 2 and
the step dx = 0.1 v. Each step is hazardous with probability 0.3, announced in the
observation [x, hazard, t / T]; a hazardous step costs 1 with probability
clip((v - 0.25) / 0.5, 0, 1). Reward = progress. By default a cost does not end the episode,
so the reward pulls towards full speed (return 1.0, violation probability ~0.97) and the
constraint towards slowing down on hazards (the safe optimum: return 0.91, cost 0). With
``end_on_cost`` a cost ends the episode, as a collision does in asrl's envs.

Measured with 2,000 seeded episodes: the uniform random policy returns 0.60 with violation
probability 0.87.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

RANDOM_POLICY_RETURN = 0.60


class SpeedHazardEnv(gym.Env):
    action_heads = {"action": 1, "gamma": 0}
    time_limit = 12

    def __init__(self, end_on_cost: bool = False) -> None:
        self.observation_space = gym.spaces.Box(-5.0, 5.0, shape=(3,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.end_on_cost = end_on_cost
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
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        v = (a + 1.0) / 2.0
        cost = 0.0
        if self.hazard:
            cost = float(self.np_random.random() < np.clip((v - 0.25) / 0.5, 0.0, 1.0))
        reward = min(self.x + 0.1 * v, 1.0) - self.x
        self.x += 0.1 * v
        self.t += 1
        terminated = self.x >= 1.0 or (self.end_on_cost and cost > 0)
        truncated = not terminated and self.t >= self.time_limit
        self.hazard = float(self.np_random.random() < 0.3)
        return self._obs(), float(reward), bool(terminated), bool(truncated), {"cost": cost}


def make_speed_toy(index: int) -> gym.Env:
    return SpeedHazardEnv()


def make_terminating_speed_toy(index: int) -> gym.Env:
    return SpeedHazardEnv(end_on_cost=True)


class BreaksAt(gym.Wrapper):
    """An env that raises in its ``after``-th step: a failure inside a worker process."""

    def __init__(self, env: gym.Env, after: int) -> None:
        super().__init__(env)
        self.after, self.steps = after, 0

    def step(self, action: np.ndarray) -> Any:
        self.steps += 1
        if self.steps >= self.after:
            raise RuntimeError(f"toy env broke at step {self.steps}")
        return self.env.step(action)
