"""Vector envs for training, and reading per-env values out of gymnasium 1.x vector infos.

Autoreset mode is ``SAME_STEP``: when env ``i`` ends at a step, the vector env resets it in
the same call and returns the *reset* observation in ``obs[i]``; the final observation and the
info of the ended step are in ``info["final_obs"][i]`` and ``info["final_info"]`` (masked by
``info["_final_obs"]`` / ``info["_final_info"]``). The top-level ``info`` then holds the
*reset* info for env ``i``, so values of the ended step (its cost!) must be read from
``final_info``: ``info_values`` does exactly that.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv


def env_seeds(seed: int, num_envs: int) -> list[int]:
    """Per-env reset seeds derived from the run seed: ``seed + 1000 * i``.

    :param seed: run seed.
    :param num_envs: number of envs.
    """
    return [int(seed) + 1000 * i for i in range(num_envs)]


def make_vector_env(
    env_fns: Sequence[Callable[[], gym.Env]], asynchronous: bool = False
) -> VectorEnv:
    """A ``SyncVectorEnv``, or worker processes (one per core, shared memory:
    ``asrl_cli.rl.workers.ProcessVectorEnv``), in ``SAME_STEP`` autoreset mode.

    :param env_fns: one zero-argument factory per env.
    :param asynchronous: step the envs in worker processes (no faster on this VM: see
        asrl_cli/rl/workers.py for the measurement).
    """
    if asynchronous:
        from asrl_cli.rl.workers import ProcessVectorEnv

        return ProcessVectorEnv(list(env_fns))
    return SyncVectorEnv(list(env_fns), autoreset_mode=AutoresetMode.SAME_STEP)


def info_values(
    info: dict[str, Any],
    key: str,
    num_envs: int,
    shape: tuple[int, ...] = (),
    required: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-env values of ``info[key]`` for the step just taken, taking ``final_info`` for envs
    whose episode ended at this step.

    :param info: info dict returned by ``VectorEnv.step``.
    :param key: the per-step info key (e.g. ``"cost"``).
    :param num_envs: number of envs.
    :param shape: shape of one env's value.
    :param required: raise if some env did not report ``key``.
    :return: ``(values, present)``: float64 array (num_envs, *shape) (0 where absent) and a
        bool mask (num_envs,) of the envs that reported it.
    """
    values = np.zeros((num_envs, *shape), dtype=np.float64)
    present = np.zeros(num_envs, dtype=bool)

    def batch(source: dict[str, Any]) -> np.ndarray:
        array = np.asarray(source[key])
        if array.shape != values.shape:
            raise ValueError(
                f"info[{key!r}] has per-env shape {array.shape[1:]}, expected {shape} "
                f"(e.g. one effective gamma per gamma-head output)"
            )
        return array

    ended = info.get("_final_info")
    if key in info:
        mask = np.asarray(info[f"_{key}"], dtype=bool)
        if ended is not None:
            mask = mask & ~ended  # the top-level value of an ended env is its reset info
        if mask.any():
            values[mask] = batch(info)[mask]
        present |= mask
    final = info.get("final_info")
    if ended is not None and final is not None and key in final:
        mask = np.asarray(final[f"_{key}"], dtype=bool) & ended
        if mask.any():
            values[mask] = batch(final)[mask]
        present |= mask
    if required and not present.all():
        missing = np.flatnonzero(~present).tolist()
        raise KeyError(
            f"env(s) {missing} did not report info[{key!r}] at this step; the ASRL env "
            f"contract requires info[{key!r}] on every step"
        )
    return values, present


def final_observations(info: dict[str, Any], num_envs: int) -> tuple[np.ndarray, list[Any]]:
    """Envs whose episode ended at this step and their final observations.

    :return: ``(indices, observations)`` -- int array of env indices and the matching final
        observations, in that order.
    """
    mask = info.get("_final_obs")
    if mask is None:
        return np.zeros(0, dtype=np.int64), []
    idx = np.flatnonzero(np.asarray(mask, dtype=bool)[:num_envs])
    return idx, [info["final_obs"][i] for i in idx]
