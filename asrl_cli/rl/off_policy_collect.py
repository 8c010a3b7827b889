"""Off-policy collection: chunks of vector-env steps acted by a frozen actor, in the trainer's
process (``LocalSteps``) or in ``training.rollout_workers`` processes (``StepWorkers``), with one
message pair per chunk and worker.

A chunk is ``chunk_steps`` (K) steps of every env. At each step the behaviour action is uniform
in [-1, 1] before learning starts, else the actor's plus Gaussian noise, clipped
(``behaviour_actions``). The random numbers come from ``rollout_generator(seed, share, update)``
(share 0 in-process, else the worker's index), drawn on across the chunks of an update. So a
run is reproducible for a given ``(seed, W)``, and ``W = 1`` gives the same bytes as
in-process, as with the on-policy workers (``asrl_cli/rl/workers.py``).

Worker ``w`` owns envs ``a..b-1`` (``share_bounds``). Per chunk:

* trainer -> worker: ``("chunk", update, actor weights as numpy, random-phase flag per step)``;
* worker -> trainer: ``("done", Chunk)`` of its envs.

The trainer joins the shares along the env axis in worker order, which is env order, and
orders the episodes that ended by (step, env), as the in-process loop meets them. Why chunks:
a message per vector step makes the waiting vCPU halt on this VM (workers.py), so workers pay
only with K of tens of steps. K = 1 is OmniSafe's loop; ``rollout_workers: auto`` collects
in-process for the off-policy algorithms.
"""

from __future__ import annotations

import copy
import pickle
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.rollout import rollout_generator
from asrl_cli.rl.workers import EnvShare, WorkerPool, env_shares


@dataclass
class Chunk:
    """K vector steps of n envs, as the replay buffer takes them."""

    actions: np.ndarray  # (K, n, A) float32
    reward: np.ndarray  # (K, n)
    cost: np.ndarray  # (K, n)
    terminated: np.ndarray  # (K, n) bool
    truncated: np.ndarray  # (K, n) bool
    next_obs: np.ndarray  # (K, n, O) float32: after a reset, the reset observation
    finals: list[dict[int, np.ndarray]]  # per step: env -> final observation of a truncation
    episodes: list[tuple[int, int, float, float, int]]  # (step, env, return, cost, length)
    env_s: float  # in env.step / env.reset (of several workers: the slowest's)


def behaviour_actions(
    actor: nn.Module,
    obs: np.ndarray,
    rng: np.random.Generator,
    random_phase: bool,
    noise: float,
    act_dim: int,
) -> np.ndarray:
    """Uniform actions before learning starts, else the actor's plus ``noise`` x N(0, 1),
    clipped to [-1, 1]; float32 (n, act_dim)."""
    if random_phase:
        actions = rng.uniform(-1.0, 1.0, size=(obs.shape[0], act_dim))
    else:
        with torch.no_grad():
            mean = actor(torch.from_numpy(obs)).numpy()
        eps = rng.standard_normal(mean.shape).astype(np.float32)
        actions = np.clip(mean + noise * eps, -1.0, 1.0)
    return actions.astype(np.float32)


class StepCollector:
    """Steps a list of frame-stacked envs one vector step at a time, keeping the current
    observations and the running episode sums.

    :param envs: frame-stacked envs, global indices ``first..``.
    :param seeds: first reset seed per env.
    :param first: global index of ``envs[0]``.
    """

    def __init__(self, envs: list[gym.Env], seeds: list[int], first: int = 0) -> None:
        self.envs, self.first = envs, first
        self.obs = np.stack(
            [
                np.asarray(e.reset(seed=int(s))[0], dtype=np.float32)
                for e, s in zip(envs, seeds, strict=True)
            ]
        )
        n = len(envs)
        self.ep_return, self.ep_cost = np.zeros(n), np.zeros(n)
        self.ep_length = np.zeros(n, dtype=np.int64)

    def chunk(
        self,
        actor: nn.Module,
        rng: np.random.Generator,
        random_flags: Sequence[bool],
        noise: float,
        act_dim: int,
    ) -> Chunk:
        """One step of every env per flag, acting with ``behaviour_actions``."""
        n, steps = len(self.envs), len(random_flags)
        actions = np.zeros((steps, n, act_dim), dtype=np.float32)
        reward, cost = np.zeros((steps, n)), np.zeros((steps, n))
        term, trunc = np.zeros((steps, n), dtype=bool), np.zeros((steps, n), dtype=bool)
        next_obs = np.zeros((steps, *self.obs.shape), dtype=np.float32)
        finals: list[dict[int, np.ndarray]] = []
        episodes: list[tuple[int, int, float, float, int]] = []
        env_s = 0.0
        for t, random_phase in enumerate(random_flags):
            actions[t] = behaviour_actions(actor, self.obs, rng, random_phase, noise, act_dim)
            finals.append({})
            t0 = time.perf_counter()
            for k, env in enumerate(self.envs):
                o, r, terminated, truncated, info = env.step(actions[t, k])
                c = float(info["cost"])
                reward[t, k], cost[t, k], term[t, k], trunc[t, k] = r, c, terminated, truncated
                self.ep_return[k] += r
                self.ep_cost[k] += c
                self.ep_length[k] += 1
                if terminated or truncated:
                    episodes.append(
                        (t, self.first + k, float(self.ep_return[k]), float(self.ep_cost[k]),
                         int(self.ep_length[k]))
                    )  # fmt: skip
                    self.ep_return[k] = self.ep_cost[k] = self.ep_length[k] = 0
                    if truncated and not terminated:
                        finals[t][self.first + k] = np.asarray(o, dtype=np.float32)
                    o, _ = env.reset()
                self.obs[k] = o
            env_s += time.perf_counter() - t0
            next_obs[t] = self.obs
        return Chunk(actions, reward, cost, term, trunc, next_obs, finals, episodes, env_s)

    def close(self) -> None:
        for env in self.envs:
            env.close()


class LocalSteps:
    """The envs of one share with their noise generator, renewed each update: all envs in the
    trainer's process (``rollout_workers = 0``, share 0), or a worker's share.

    :param collector: the share's envs.
    :param seed: the run's seed.
    :param noise: exploration noise scale.
    :param act_dim: action size.
    :param share: 0 in-process, else the worker's index.
    """

    def __init__(
        self, collector: StepCollector, seed: int, noise: float, act_dim: int, share: int = 0
    ) -> None:
        self.collector = collector
        self.seed, self.noise, self.act_dim, self.share = seed, noise, act_dim, share
        self._update, self._rng = 0, rollout_generator(seed, share, 0)

    @property
    def obs(self) -> np.ndarray:
        return self.collector.obs

    def collect(self, actor: nn.Module, update: int, random_flags: Sequence[bool]) -> Chunk:
        if update != self._update:
            self._update, self._rng = update, rollout_generator(self.seed, self.share, update)
        return self.collector.chunk(actor, self._rng, random_flags, self.noise, self.act_dim)

    def close(self) -> None:
        self.collector.close()


class _StepServer:
    """A step worker: its share's ``LocalSteps`` and a copy of the actor, serving ``chunk``."""

    def __init__(self, index: int, share: EnvShare, actor: bytes, act_dim: int) -> None:
        cfg, envs = share.build()
        collector = StepCollector(envs, share.seeds, first=share.bounds[0])
        noise = cfg.algorithm.exploration_noise
        self.steps = LocalSteps(collector, cfg.seed, noise, act_dim, share=index)
        self.actor: nn.Module = pickle.loads(actor)
        self.ready = collector.obs.copy()

    def handle(self, message: tuple) -> Chunk:
        _, update, weights, random_flags = message
        self.actor.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
        return self.steps.collect(self.actor, update, random_flags)

    def close(self) -> None:
        self.steps.close()


class StepWorkers:
    """Collection in ``workers`` processes, each stepping a share of the envs.

    :param make_env: the trainer's ``make_env`` (picklable; called in the workers).
    :param config: the run's config.
    :param workers: number of processes (1..num_envs).
    :param seeds: first reset seed of every env.
    :param actor: the actor (its copy in each worker gets the weights with every chunk).
    :param act_dim: action size.
    :param spaces: ``(observation_space, action_space)`` every env must have.
    """

    def __init__(
        self,
        make_env: Callable[[int], gym.Env],
        config: TrainConfig,
        workers: int,
        seeds: Sequence[int],
        actor: nn.Module,
        act_dim: int,
        spaces: tuple[gym.Space, gym.Space],
    ) -> None:
        shares = env_shares(make_env, config, workers, seeds, spaces)
        self.bounds = [share.bounds for share in shares]
        frozen = pickle.dumps(copy.deepcopy(actor).requires_grad_(False))
        args = [(share, frozen, act_dim) for share in shares]
        self.pool = WorkerPool(_StepServer, args, self.bounds)
        self.obs = np.concatenate(self.pool.ready)

    def collect(self, actor: nn.Module, update: int, random_flags: Sequence[bool]) -> Chunk:
        weights = {k: v.detach().numpy().copy() for k, v in actor.state_dict().items()}
        flags = [bool(f) for f in random_flags]
        try:
            for w in range(len(self.bounds)):
                self.pool.send(w, ("chunk", update, weights, flags))
            shares: list[Chunk] = self.pool.gather("done")
        except BaseException:
            self.pool.terminate()
            raise
        chunk = _join(shares)
        self.obs = chunk.next_obs[-1]  # the current observations, as LocalSteps.obs
        return chunk

    def close(self) -> None:
        self.pool.close()


def _join(shares: list[Chunk]) -> Chunk:
    """The shares' chunks as one, envs in worker order; episodes by (step, env)."""
    finals: list[dict[int, np.ndarray]] = [{} for _ in shares[0].finals]
    for share in shares:
        for t, found in enumerate(share.finals):
            finals[t].update(found)
    return Chunk(
        actions=np.concatenate([s.actions for s in shares], axis=1),
        reward=np.concatenate([s.reward for s in shares], axis=1),
        cost=np.concatenate([s.cost for s in shares], axis=1),
        terminated=np.concatenate([s.terminated for s in shares], axis=1),
        truncated=np.concatenate([s.truncated for s in shares], axis=1),
        next_obs=np.concatenate([s.next_obs for s in shares], axis=1),
        finals=finals,
        episodes=sorted((e for s in shares for e in s.episodes), key=lambda e: (e[0], e[1])),
        env_s=max(s.env_s for s in shares),
    )


__all__ = ["Chunk", "LocalSteps", "StepCollector", "StepWorkers", "behaviour_actions"]
