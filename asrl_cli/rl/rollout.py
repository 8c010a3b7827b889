"""Rollout collection: the buffer, and the loop that fills it from a share of the envs.

One update's rollout is ``steps_per_env`` steps of each of the ``num_envs`` envs. The envs are
split into *shares*: all of them in the trainer's process (``rollout_workers = 0``,
``LocalRollout``), or ``num_envs / W`` per worker process (``asrl_cli.rl.workers``). Every
share is stepped by the same ``EnvRunner.collect``, which writes its columns of the
``(T, N, ...)`` ``RolloutBuffer`` and returns a ``ShareResult``; ``merge_shares`` joins the
results in share order. So the in-process path and one worker produce the same bytes.

Observation normaliser during a rollout (the same rule in every share): a share acts with the
trainer's statistics frozen at the start of the update plus its *own* observations so far
(merged step by step, as a single process always did); it sends back the statistics of its
observations alone (count, mean, var), and the trainer merges them into its normaliser in
share order. With one share that is exactly the single-process normaliser for acting; with W
shares each acts on slightly different statistics within an update (never more than one
rollout apart), so results are deterministic for a given ``(seed, W)`` but differ between
values of W. The optional reward scaler follows the same rule (its per-env discounted returns
travel with their envs).

Acting: ``RolloutPolicy`` (``asrl_cli/rl/model.py``), the actor-critic's forward pass in numpy
with the weights of the update's start. Action noise: share ``w`` samples from a numpy
``Generator`` seeded from ``(seed, w, update)`` (``rollout_generator``), re-derived at every
update, so nothing needs saving for a resume and torch's global RNG (minibatch order, RPO
noise) is the update's alone.

Env handling is gymnasium's ``SAME_STEP`` autoreset, written out: an env that ends at a step
is reset in the same step (unseeded, its RNG carries on); its final observation only feeds the
critics' bootstrap values when the episode was truncated, and ``info["cost"]`` is read from the
ended step itself.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from asrl_cli.rl.model import ActorCritic, RolloutPolicy
from asrl_cli.rl.normalize import ObsNormalizer, RewardScaler

Moments = tuple[float, np.ndarray, np.ndarray]
"""``(count, mean, var)`` of a ``RunningMeanStd`` (see ``RunningMeanStd.moments``)."""


def env_seeds(seed: int, num_envs: int) -> list[int]:
    """Per-env first reset seeds derived from the run seed: ``seed + 1000 * i``.

    :param seed: run seed.
    :param num_envs: number of envs.
    """
    return [int(seed) + 1000 * i for i in range(num_envs)]


def rollout_generator(seed: int, share: int, update: int) -> np.random.Generator:
    """The action-noise generator of env share ``share`` (0 in-process, else the worker
    index) in update ``update`` (1-based): seeded from ``SeedSequence([seed, share, update])``.

    :param seed: run seed.
    :param share: share (worker) index.
    :param update: update number.
    """
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(share), int(update)]))


def share_bounds(num_envs: int, shares: int) -> list[tuple[int, int]]:
    """Env index ranges ``[a, b)`` of ``shares`` contiguous, near-equal shares."""
    edges = np.linspace(0, num_envs, shares + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


# ============================================================================================
# the buffer
# ============================================================================================
@dataclass
class RolloutBuffer:
    """Rollout storage; T = steps_per_env, N = num_envs, G = gamma-head dims.

    ``allocate`` gives fresh tensors; ``from_flat`` lays the same fields over one float32
    array (shared memory for worker processes), in ``fields`` order.
    """

    obs: torch.Tensor  # (T, N, obs_dim) normalised observations the actions were taken from
    actions: torch.Tensor  # (T, N, A) unclipped sampled actions
    log_probs: torch.Tensor  # (T, N)
    rewards: torch.Tensor  # (T, N) learning reward (scaled if reward_scaling)
    costs: torch.Tensor  # (T, N) 0/1
    values: torch.Tensor  # (T, N) V_R(obs)
    cost_values: torch.Tensor  # (T, N) V_C(obs)
    terminated: torch.Tensor  # (T, N) float 0/1
    truncated: torch.Tensor  # (T, N) float 0/1
    final_values: torch.Tensor  # (T, N) V_R(final obs) where truncated, else 0
    final_cost_values: torch.Tensor  # (T, N) V_C(final obs) where truncated, else 0
    next_values: torch.Tensor  # (N,) V_R of the observation after the last step
    next_cost_values: torch.Tensor  # (N,) V_C of the observation after the last step
    gammas: torch.Tensor  # (T, N, G) effective gamma per step (logging only)

    @staticmethod
    def fields(
        num_steps: int, num_envs: int, obs_dim: int, act_dim: int, num_gamma: int = 0
    ) -> dict[str, tuple[int, ...]]:
        """Field name -> shape."""
        t, n = num_steps, num_envs
        shapes: dict[str, tuple[int, ...]] = {"obs": (t, n, obs_dim), "actions": (t, n, act_dim)}
        for name in (
            "log_probs",
            "rewards",
            "costs",
            "values",
            "cost_values",
            "terminated",
            "truncated",
            "final_values",
            "final_cost_values",
        ):
            shapes[name] = (t, n)
        shapes["next_values"] = shapes["next_cost_values"] = (n,)
        shapes["gammas"] = (t, n, num_gamma)
        return shapes

    @classmethod
    def size(cls, *dims: int) -> int:
        """float32 elements of a buffer with these ``fields`` dims."""
        return sum(math.prod(shape) for shape in cls.fields(*dims).values())

    @classmethod
    def allocate(
        cls, num_steps: int, num_envs: int, obs_dim: int, act_dim: int, num_gamma: int = 0
    ) -> RolloutBuffer:
        """Zero tensors of the right shapes."""
        dims = (num_steps, num_envs, obs_dim, act_dim, num_gamma)
        return cls.from_flat(np.zeros(cls.size(*dims), dtype=np.float32), *dims)

    @classmethod
    def from_flat(cls, flat: np.ndarray, *dims: int) -> RolloutBuffer:
        """Views of the fields over a flat float32 array of ``size(*dims)`` elements."""
        tensors, offset = {}, 0
        for name, shape in cls.fields(*dims).items():
            count = math.prod(shape)
            tensors[name] = torch.from_numpy(flat[offset : offset + count].reshape(shape))
            offset += count
        return cls(**tensors)

    def columns(self, a: int, b: int) -> RolloutBuffer:
        """Views of envs ``a..b-1`` (what one share writes)."""
        out = {}
        for name in self.__dataclass_fields__:
            tensor = getattr(self, name)
            out[name] = tensor[a:b] if tensor.dim() == 1 else tensor[:, a:b]
        return RolloutBuffer(**out)


@dataclass
class ShareResult:
    """What one share of envs reports after its part of a rollout (picklable)."""

    episode_returns: list[float]  # raw returns of the episodes that ended, in time order
    episode_costs: list[float]  # summed cost per episode
    episode_lengths: list[int]
    episode_end_steps: list[int]  # rollout step t (0-based) at which each episode ended
    obs_delta: Moments  # normaliser statistics of this share's observations alone
    reward_delta: Moments | None  # reward-scaler statistics of this share alone
    reward_returns: np.ndarray | None  # per-env discounted returns of the reward scaler
    env_s: float  # time inside env.step / env.reset


@dataclass
class RolloutStats:
    """What the rollout measured (raw rewards, never scaled)."""

    episode_returns: list[float] = field(default_factory=list)
    episode_costs: list[float] = field(default_factory=list)  # summed cost per episode
    episode_lengths: list[int] = field(default_factory=list)
    episode_end_steps: list[int] = field(default_factory=list)
    """Env steps (summed over envs) into the update at which each episode ended."""
    gamma_mean: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (G,)
    gamma_std: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (G,)
    gamma_all_mean: float = math.nan
    gamma_all_std: float = math.nan
    rollout_s: float = 0.0
    env_s: float = 0.0  # in env.step / env.reset (with workers: the slowest worker's)


# ============================================================================================
# the collector of one share
# ============================================================================================
class EnvRunner:
    """Steps a list of frame-stacked envs with one batched forward pass per step.

    Keeps the current observations and the running episode sums between rollouts.

    :param envs: the share's envs (already frame-stacked), global indices ``first..``.
    :param seeds: first reset seed of each env.
    :param gamma_slice: where the gamma head sits in the action vector (may be empty).
    :param first: global index of ``envs[0]`` (for error messages).
    """

    def __init__(
        self, envs: Sequence[gym.Env], seeds: Sequence[int], gamma_slice: slice, first: int = 0
    ) -> None:
        self.envs = list(envs)
        self.first = first
        self.gamma_slice = gamma_slice
        self.num_gamma = gamma_slice.stop - gamma_slice.start
        n = len(self.envs)
        self.obs = np.stack(
            [
                np.asarray(env.reset(seed=int(s))[0], dtype=np.float32)
                for env, s in zip(self.envs, seeds, strict=True)
            ]
        )  # (n, obs_dim) raw current observations
        self.ep_return = np.zeros(n)
        self.ep_cost = np.zeros(n)
        self.ep_length = np.zeros(n, dtype=np.int64)

    def collect(
        self,
        policy: RolloutPolicy,
        buf: RolloutBuffer,
        normalizer: ObsNormalizer,
        reward_scaler: RewardScaler | None,
        rng: np.random.Generator,
    ) -> ShareResult:
        """Fill ``buf`` (this share's columns) with ``buf.obs.shape[0]`` steps per env.

        :param policy: the actor-critic to act with.
        :param buf: views of this share's columns of the rollout buffer.
        :param normalizer: a private copy of the trainer's normaliser as it was at the start
            of the update; updated here with this share's observations.
        :param reward_scaler: a private copy of the trainer's reward scaler restricted to this
            share's envs (``RewardScaler.share``), or None.
        :param rng: action-noise generator of this share for this update.
        """
        num_steps, n, g = buf.obs.shape[0], len(self.envs), self.num_gamma
        normalizer.rms.track_delta()
        scaler = reward_scaler
        if scaler is not None:
            scaler.rms.track_delta()

        # numpy views of the buffer: per-step writes without tensor indexing overhead
        obs_b, act_b, logp_b = buf.obs.numpy(), buf.actions.numpy(), buf.log_probs.numpy()
        val_b, cval_b = buf.values.numpy(), buf.cost_values.numpy()
        rew_b, cost_b = buf.rewards.numpy(), buf.costs.numpy()
        term_b, trunc_b = buf.terminated.numpy(), buf.truncated.numpy()
        fval_b, fcval_b = buf.final_values.numpy(), buf.final_cost_values.numpy()
        gam_b = buf.gammas.numpy()
        fval_b[:] = 0.0
        fcval_b[:] = 0.0

        returns: list[float] = []
        costs: list[float] = []
        lengths: list[int] = []
        end_steps: list[int] = []
        raw_reward = np.zeros(n)
        ended = np.zeros(n, dtype=bool)
        env_s = 0.0
        for t in range(num_steps):
            x = normalizer(self.obs, update=True)  # (n, obs_dim) float32
            obs_b[t] = x
            action, log_prob, value, cost_value = policy.act(x, rng)
            act_b[t] = action
            logp_b[t] = log_prob
            val_b[t] = value
            cval_b[t] = cost_value
            env_action = np.clip(action, -1.0, 1.0)  # (n, A)
            if g > 0:
                gam_b[t] = env_action[:, self.gamma_slice]

            finals: list[tuple[int, np.ndarray]] = []
            t_env = time.perf_counter()
            for k, env in enumerate(self.envs):
                o, r, terminated, truncated, info = env.step(env_action[k])
                try:
                    c = float(info["cost"])
                except KeyError:
                    raise KeyError(
                        f"env {self.first + k} did not report info['cost'] at this step; "
                        f"the ASRL env contract requires info['cost'] on every step"
                    ) from None
                if g > 0 and "gamma" in info:
                    gamma = np.asarray(info["gamma"])
                    if gamma.shape != (g,):
                        raise ValueError(
                            f"env {self.first + k}: info['gamma'] has shape {gamma.shape}, "
                            f"expected {(g,)} (one effective gamma per gamma-head output)"
                        )
                    gam_b[t, k] = gamma
                raw_reward[k] = r
                cost_b[t, k] = c
                term_b[t, k] = terminated
                trunc_b[t, k] = truncated
                # a wrapper that reshapes the learning reward (Saute) reports the env's own
                self.ep_return[k] += info.get("env_reward", r)
                self.ep_cost[k] += c
                self.ep_length[k] += 1
                ended[k] = terminated or truncated
                if ended[k]:
                    returns.append(float(self.ep_return[k]))
                    costs.append(float(self.ep_cost[k]))
                    lengths.append(int(self.ep_length[k]))
                    end_steps.append(t)
                    self.ep_return[k] = self.ep_cost[k] = self.ep_length[k] = 0
                    if truncated and not terminated:
                        finals.append((k, o))
                    o, _ = env.reset()
                self.obs[k] = o
            env_s += time.perf_counter() - t_env

            rew_b[t] = raw_reward if scaler is None else scaler(raw_reward, ended)
            # truncated episodes bootstrap from the value of their own final observation
            if finals:
                rows = [k for k, _ in finals]
                xf = normalizer(np.stack([o for _, o in finals]))
                fval_b[t, rows], fcval_b[t, rows] = policy.values(xf)

        next_value, next_cost_value = policy.values(normalizer(self.obs))
        buf.next_values.numpy()[:] = next_value
        buf.next_cost_values.numpy()[:] = next_cost_value

        assert normalizer.rms.delta is not None
        return ShareResult(
            episode_returns=returns,
            episode_costs=costs,
            episode_lengths=lengths,
            episode_end_steps=end_steps,
            obs_delta=normalizer.rms.delta.moments(),
            reward_delta=None
            if scaler is None or scaler.rms.delta is None
            else scaler.rms.delta.moments(),
            reward_returns=None if scaler is None else scaler.returns.copy(),
            env_s=env_s,
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()


def check_spaces(env: gym.Env, index: int, spaces: tuple[gym.Space, gym.Space]) -> None:
    """Raise ``ValueError`` unless training env ``index`` has the evaluation env's spaces."""
    if (env.observation_space, env.action_space) != tuple(spaces):
        raise ValueError(
            f"make_env({index}) spaces {env.observation_space}, {env.action_space} differ from "
            f"the evaluation env's {spaces[0]}, {spaces[1]}"
        )


def merge_shares(
    results: Sequence[ShareResult],
    bounds: Sequence[tuple[int, int]],
    buf: RolloutBuffer,
    normalizer: ObsNormalizer,
    reward_scaler: RewardScaler | None,
) -> RolloutStats:
    """Join the shares' results, in share order: episode lists concatenated, normaliser and
    reward-scaler statistics merged into the trainer's, gamma statistics from the buffer."""
    stats = RolloutStats()
    num_envs = bounds[-1][1] if bounds else 0
    for result, (a, b) in zip(results, bounds, strict=True):
        stats.episode_returns += result.episode_returns
        stats.episode_costs += result.episode_costs
        stats.episode_lengths += result.episode_lengths
        stats.episode_end_steps += [(t + 1) * num_envs for t in result.episode_end_steps]
        normalizer.rms.merge(*result.obs_delta)
        if reward_scaler is not None:
            assert result.reward_delta is not None and result.reward_returns is not None
            reward_scaler.rms.merge(*result.reward_delta)
            reward_scaler.returns[a:b] = result.reward_returns
        stats.env_s = max(stats.env_s, result.env_s)
    if buf.gammas.shape[2] > 0:
        gammas = buf.gammas.numpy().astype(np.float64)  # (T, N, G)
        stats.gamma_mean = gammas.mean(axis=(0, 1))
        stats.gamma_std = gammas.std(axis=(0, 1))
        stats.gamma_all_mean = float(gammas.mean())
        stats.gamma_all_std = float(gammas.std())
    return stats


class LocalRollout:
    """All envs in the trainer's process: one share, stepped by ``EnvRunner``.

    :param env_fns: one zero-argument factory per env (frame-stacked envs).
    :param seeds: first reset seed per env.
    :param gamma_slice: gamma head in the action vector.
    :param num_steps: steps per env per rollout.
    :param obs_dim: stacked observation size.
    :param act_dim: action size.
    :param seed: run seed (action noise).
    :param spaces: ``(observation_space, action_space)`` every env must have.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        seeds: Sequence[int],
        gamma_slice: slice,
        num_steps: int,
        obs_dim: int,
        act_dim: int,
        seed: int,
        spaces: tuple[gym.Space, gym.Space],
    ) -> None:
        envs = [fn() for fn in env_fns]
        for i, env in enumerate(envs):
            check_spaces(env, i, spaces)
        n = len(envs)
        self.runner = EnvRunner(envs, seeds, gamma_slice)
        self.bounds = [(0, n)]
        self.seed = seed
        g = gamma_slice.stop - gamma_slice.start
        self.buffer = RolloutBuffer.allocate(num_steps, n, obs_dim, act_dim, g)

    def collect(
        self,
        agent: ActorCritic,
        normalizer: ObsNormalizer,
        reward_scaler: RewardScaler | None,
        update: int,
    ) -> RolloutStats:
        """One rollout into ``self.buffer``; merges the statistics into the trainer's."""
        start = time.perf_counter()
        result = self.runner.collect(
            RolloutPolicy(agent),
            self.buffer,
            copy.deepcopy(normalizer),
            None if reward_scaler is None else reward_scaler.share(0, len(self.runner.envs)),
            rollout_generator(self.seed, 0, update),
        )
        stats = merge_shares([result], self.bounds, self.buffer, normalizer, reward_scaler)
        stats.rollout_s = time.perf_counter() - start
        return stats

    def close(self) -> None:
        self.runner.close()


__all__ = [
    "EnvRunner",
    "LocalRollout",
    "Moments",
    "RolloutBuffer",
    "RolloutStats",
    "ShareResult",
    "check_spaces",
    "env_seeds",
    "merge_shares",
    "rollout_generator",
    "share_bounds",
]
