"""Frame stacking for flat Box observations: the input o_{t-k+1:t} of the representation model.

Training wraps every env with it (``TrainConfig.frame_stack``); a caller running a saved policy
re-creates the same wrapper from ``card["config"]["frame_stack"]`` (``LoadedPolicy.wrap_env``).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np


class FrameStack(gym.ObservationWrapper):
    """Concatenate the last ``k`` observations of a flat Box env, oldest first.

    After ``reset`` every slot holds the first observation. The stacked observation of an env
    with observation size ``d`` has size ``k * d``; ``obs[-d:]`` is always the newest frame.

    :param env: env with a 1-D ``Box`` observation space.
    :param k: number of frames (>= 1; ``k = 1`` is the identity).
    """

    def __init__(self, env: gym.Env, k: int) -> None:
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"FrameStack needs a flat (1-D) Box observation space, got {space}")
        if k < 1:
            raise ValueError(f"FrameStack k must be >= 1, got {k}")
        super().__init__(env)
        self.k = int(k)
        self._frame_dim = space.shape[0]
        self.observation_space = gym.spaces.Box(
            low=np.tile(space.low, self.k),
            high=np.tile(space.high, self.k),
            dtype=space.dtype,
        )
        self._frames = np.zeros((self.k, self._frame_dim), dtype=space.dtype)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env and fill all ``k`` slots with its first observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._frames[:] = obs
        return self._stacked(), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and push its observation as the newest frame."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.observation(obs), reward, terminated, truncated, info

    def observation(self, observation: Any) -> np.ndarray:
        """Push ``observation`` and return the stack (a fresh array)."""
        if self.k > 1:
            self._frames[:-1] = self._frames[1:]
        self._frames[-1] = observation
        return self._stacked()

    def _stacked(self) -> np.ndarray:
        return self._frames.reshape(-1).copy()
