"""`check_safe_env`: hold an env to the asrl contract (`asrl_cli.envs.contract`), in the
manner of gymnasium's `check_env` — every problem found is reported at once."""

from __future__ import annotations

import types
import typing

import gymnasium as gym
import numpy as np

from asrl_cli.envs.contract import EnvDescription, SafeEnv, StepInfo

_NUMBER = (int, float, np.integer, np.floating)
_ACCEPTS = {
    float: _NUMBER,
    int: (int, np.integer),
    bool: (bool, np.bool_),
    str: (str,),
    np.ndarray: (np.ndarray,),
    dict: (dict,),
}


class SafeEnvProblems(AssertionError):
    """The env breaks the contract; the message lists every broken rule."""


def _accepted(annotation) -> tuple[type, ...]:
    """The runtime types an info annotation admits (`X | None` admits None)."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return tuple(t for a in args for t in _accepted(a))
    if annotation is type(None):
        return (type(None),)
    origin = typing.get_origin(annotation) or annotation
    return _ACCEPTS.get(origin, (origin,))


def info_problems(info: dict, info_type: type, where: str) -> list[str]:
    """Missing keys and values of the wrong type in one step's info."""
    hints = typing.get_type_hints(info_type, include_extras=True)
    optional = getattr(info_type, "__optional_keys__", frozenset())
    problems = []
    for key, annotation in hints.items():
        if typing.get_origin(annotation) is typing.NotRequired:
            annotation, required = typing.get_args(annotation)[0], False
        else:
            required = key not in optional
        if key not in info:
            if required:
                problems.append(f"{where}: info has no '{key}'")
            continue
        if not isinstance(info[key], _accepted(annotation)):
            problems.append(
                f"{where}: info['{key}'] is {type(info[key]).__name__}, expected {annotation}"
            )
    return problems


def _rollout(env: SafeEnv, seed: int, steps: int):
    """(observations, rewards, infos) of a seeded episode under the built-in controller."""
    obs, _ = env.reset(seed=seed)
    observations, rewards, infos = [obs], [], []
    heads = env.action_heads
    for _ in range(steps):
        own = env.builtin_action() if heads.get("action", 0) else np.zeros(0)
        action = np.concatenate([own, np.zeros(heads.get("gamma", 0))])  # gamma: mid-range
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        observations.append(obs)
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            break
    return observations, rewards, infos


def check_safe_env(env: gym.Env, seed: int = 0, steps: int = 5) -> None:
    """Check an env against the contract: its declared members, its spaces, the reset/step
    contract, every step's info keys and types (`info_type`), `h` reported and finite where a
    row is active, and determinism (the same seed gives the same episode).

    :param env: the env (wrappers allowed; the unwrapped env is checked).
    :param seed: the episode seed to run.
    :param steps: steps per episode checked (fewer if the episode ends).
    :raises SafeEnvProblems: listing every problem found.
    """
    base = env.unwrapped
    if not isinstance(base, SafeEnv):
        missing = [
            n for n in ("metrics", "info_type", "episodes", "action_heads", "compiled",
                        "n_agents", "elapsed_s", "builtin_action", "describe")
            if not hasattr(base, n)
        ]  # fmt: skip
        raise SafeEnvProblems(f"{type(base).__name__} is not a SafeEnv: no {', '.join(missing)}")
    problems: list[str] = []
    act, obs_space = base.action_space, base.observation_space
    if not isinstance(act, gym.spaces.Box) or act.shape is None or len(act.shape) != 1:
        problems.append(f"action_space must be a flat Box, got {act}")
    elif not (np.all(act.low == -1.0) and np.all(act.high == 1.0)):
        problems.append("action_space must be [-1, 1] (the env maps actions to its ranges)")
    elif sum(base.action_heads.values()) != act.shape[0]:
        problems.append(f"action_heads {base.action_heads} do not sum to {act.shape[0]} dims")
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        problems.append(f"observation_space must be a flat Box, got {obs_space}")
    if not (isinstance(base.info_type, type) and issubclass(base.info_type, dict)):
        problems.append("info_type must be a TypedDict")
    elif not set(typing.get_type_hints(StepInfo)) <= set(typing.get_type_hints(base.info_type)):
        problems.append("info_type must extend StepInfo (every key of StepInfo)")
    if base.episodes != 1:
        problems.append(f"episodes is {base.episodes}: batched envs have no checker yet")
    spec = base.metrics
    if len(spec.headline) != 3 or not all(isinstance(m, str) for m in spec.headline):
        problems.append(f"metrics.headline must be 3 metric names, got {spec.headline}")
    if problems:
        raise SafeEnvProblems("\n".join(problems))

    observations, rewards, infos = _rollout(base, seed, steps)
    for t, obs in enumerate(observations):
        where = "reset" if t == 0 else f"step {t}"
        if not obs_space.contains(np.asarray(obs, dtype=obs_space.dtype)):
            problems.append(f"{where}: observation outside observation_space")
        if np.asarray(obs).dtype != obs_space.dtype:
            problems.append(f"{where}: observation dtype {np.asarray(obs).dtype}")
    if not 1 <= base.n_agents:
        problems.append(f"n_agents is {base.n_agents}")
    for t, (reward, info) in enumerate(zip(rewards, infos, strict=True), start=1):
        where = f"step {t}"
        if not isinstance(reward, float) or not np.isfinite(reward):
            problems.append(f"{where}: reward {reward!r} is not a finite float")
        problems += info_problems(info, base.info_type, where)
        h = np.asarray(info.get("h", []), dtype=float)
        if h.size == 0:
            problems.append(f"{where}: info['h'] reports no barrier value")
        elif np.isnan(h).any():
            problems.append(f"{where}: info['h'] has NaN")
    described = base.describe()
    if not isinstance(described, EnvDescription):
        problems.append(f"describe() returned {type(described).__name__}, not EnvDescription")
    elif described.observation_size != obs_space.shape[0]:
        problems.append("describe().observation_size differs from the observation space")
    elif infos and sum(described.rows_per_barrier) != np.asarray(infos[0]["h"]).size:
        problems.append("describe().rows_per_barrier do not add up to the rows of info['h']")

    again, rewards_again, _ = _rollout(base, seed, steps)
    same = len(again) == len(observations) and all(
        np.array_equal(a, b) for a, b in zip(again, observations, strict=True)
    )
    if not same or rewards_again != rewards:
        problems.append(f"seed {seed} does not give the same episode twice")
    if problems:
        raise SafeEnvProblems("\n".join(problems))
