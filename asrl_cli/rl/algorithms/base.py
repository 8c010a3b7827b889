"""The seam between the training loop and a learning algorithm.

The loop (``asrl_cli/rl/trainer.py``: run directory, resume, seeding, logging, evaluation,
checkpoints) knows nothing of a loss. It builds the evaluation env, hands the spaces to an
``Algorithm`` and then, once per update, calls ``iterate(update)``: collect the update's env
steps and learn from them (on-policy: one rollout, the multiplier, the update; off-policy: an
epoch of steps interleaved with gradient steps). What comes back is the episodes that ended and
the algorithm's columns of ``progress.csv``. That is Stable-Baselines3's ``learn()`` /
``train()`` split with the collection inside the algorithm, because off-policy learners
interleave the two.

``OnPolicyAlgorithm`` is the shared base of the rollout-based learners (ASRL and OmniSafe's
on-policy family): the actor-critic, the observation normaliser and the rollout collectors
(in process or rollout workers). A subclass implements ``learn(stats, update)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, Protocol

import gymnasium as gym
import numpy as np
from torch import nn

from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.frame_stack import FrameStack
from asrl_cli.rl.model import ActorCritic
from asrl_cli.rl.normalize import ObsNormalizer, RewardScaler
from asrl_cli.rl.rollout import LocalRollout, RolloutStats
from asrl_cli.rl.workers import RolloutWorkers, resolve_workers


@dataclass
class TrainContext:
    """What the loop knows about the envs when it builds an algorithm."""

    make_env: Callable[[int], gym.Env]
    """The trainer's unstacked env factory (index 0..num_envs-1; -1 is the evaluation env)."""
    observation_space: gym.spaces.Box
    """What the network sees: frame-stacked, after the algorithm's env wrapper."""
    action_space: gym.spaces.Box
    action_heads: dict[str, int]
    state_dir: Path | None = None
    """Where the algorithm may keep state too large for resume.pt (the run's checkpoints/
    folder; None: keep it in memory, and a resume starts without it)."""

    @property
    def obs_dim(self) -> int:
        return int(self.observation_space.shape[0])

    @property
    def act_dim(self) -> int:
        return int(self.action_space.shape[0])


@dataclass
class Iteration:
    """What one update reports to the loop."""

    stats: RolloutStats
    """Episodes that ended during the update (raw returns and costs) and collection timings."""
    row: dict[str, float] = field(default_factory=dict)
    """The algorithm's columns of progress.csv (multiplier, losses, ...)."""
    update_s: float = 0.0
    """Time of the learning part (gradient steps)."""


class Algorithm(Protocol):
    """A learning algorithm as the training loop drives it (see the module docstring)."""

    name: ClassVar[str]
    normalizer: ObsNormalizer

    def __init__(self, config: TrainConfig, context: TrainContext) -> None: ...

    def start(self, seeds: list[int]) -> None:
        """Build the envs that collect data (after a resume's state has been loaded)."""

    def iterate(self, update: int) -> Iteration:
        """Collect update ``update``'s env steps (1-based) and learn from them."""

    @property
    def multiplier(self) -> float:
        """The cost weight the last update used (lambda, IPO's penalty; NaN if none)."""

    def acting_model(self) -> nn.Module:
        """The network the policy file holds; ``mean_action(obs)`` is the deterministic action."""

    def state_dict(self) -> dict[str, Any]:
        """Everything a resume needs besides the loop's counters (tensors and plain types)."""

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def close(self) -> None: ...


class OnPolicyAlgorithm:
    """Shared base of the rollout learners: actor-critic, normaliser, collectors.

    Subclasses set ``name``, build their optimisers and multiplier in ``__init__`` (after
    ``super().__init__``) and implement ``learn``. The order of construction is the seeded
    order of the original trainer: network first, then optimisers, so a seed gives the same
    weights.
    """

    name: ClassVar[str] = ""
    reward_scaler: RewardScaler | None = None

    def __init__(self, config: TrainConfig, context: TrainContext) -> None:
        self.config, self.context = config, context
        self.agent = self.build_network(config, context.obs_dim, context.action_heads)
        self.normalizer = self.make_normalizer(config, context.obs_dim)
        self.rollout: LocalRollout | RolloutWorkers | None = None

    # --- construction shared with LoadedPolicy ---------------------------------------------
    @classmethod
    def build_network(
        cls, config: TrainConfig, obs_dim: int, action_heads: dict[str, int]
    ) -> nn.Module:
        """The network of a policy file of this algorithm (the actor-critic)."""
        algo = config.algorithm
        return ActorCritic(
            obs_dim,
            action_heads,
            actor_hidden=algo.actor_hidden,
            critic_hidden=algo.critic_hidden,
            activation=algo.activation,
            distribution=getattr(algo, "distribution", "gaussian"),
            rpo_alpha=getattr(algo, "rpo_alpha", 0.5),
            init_log_std=algo.init_log_std,
            init=cls.weight_init,
        )

    weight_init: ClassVar[str] = "orthogonal"
    """``orthogonal`` (CleanRL, ASRL) or ``torch`` (nn.Linear's default, OmniSafe's
    kaiming_uniform)."""

    @classmethod
    def make_normalizer(cls, config: TrainConfig, obs_dim: int) -> ObsNormalizer:
        return ObsNormalizer(obs_dim, clip=config.obs_clip)

    @classmethod
    def wrap_env(cls, env: gym.Env, config: TrainConfig, training: bool) -> gym.Env:
        """The algorithm's wrapper over the frame-stacked env (identity by default)."""
        return env

    # --- the loop's calls -------------------------------------------------------------------
    def start(self, seeds: list[int]) -> None:
        cfg, ctx = self.config, self.context
        heads = ctx.action_heads
        gamma_slice = self.agent.head_slices().get("gamma", slice(0, 0))
        spaces = (ctx.observation_space, ctx.action_space)
        workers = resolve_workers(cfg.rollout_workers, cfg.num_envs)
        if workers == 0:
            self.rollout = LocalRollout(
                [partial(training_env, ctx.make_env, cfg, i) for i in range(cfg.num_envs)],
                seeds,
                gamma_slice,
                cfg.steps_per_env,
                ctx.obs_dim,
                ctx.act_dim,
                cfg.seed,
                spaces=spaces,
            )
        else:
            self.rollout = RolloutWorkers(
                ctx.make_env,
                cfg,
                workers,
                seeds,
                heads,
                ctx.obs_dim,
                ctx.act_dim,
                gamma_slice,
                spaces=spaces,
            )

    def iterate(self, update: int) -> Iteration:
        self.before_rollout(update)
        assert self.rollout is not None, "start() first"
        stats = self.rollout.collect(self.agent, self.normalizer, self.reward_scaler, update)
        return self.learn(stats, update)

    def before_rollout(self, update: int) -> None:
        """Per-update settings before collecting (learning-rate schedules)."""

    def learn(self, stats: RolloutStats, update: int) -> Iteration:
        """The multiplier step and the update on ``self.rollout.buffer``."""
        raise NotImplementedError

    def acting_model(self) -> nn.Module:
        return self.agent

    @property
    def multiplier(self) -> float:
        return float("nan")

    def close(self) -> None:
        if self.rollout is not None:
            self.rollout.close()
            self.rollout = None


def training_env(
    make_env: Callable[[int], gym.Env], config: TrainConfig, index: int, training: bool = True
) -> gym.Env:
    """Env ``index`` as an algorithm sees it: ``FrameStack(config.frame_stack)``, then the
    algorithm's own wrapper (Saute's budget feature). Rollout workers call it in their
    process; evaluation uses ``training=False`` (observation changes only)."""
    from asrl_cli.rl.algorithms import algorithm_class  # the registry imports this module

    env = FrameStack(make_env(index), config.frame_stack)
    return algorithm_class(config.algorithm.name).wrap_env(env, config, training)


def mean_or_nan(values: list[float] | list[int] | np.ndarray) -> float:
    return float(np.mean(values)) if len(values) > 0 else float("nan")


__all__ = [
    "Algorithm",
    "Iteration",
    "OnPolicyAlgorithm",
    "TrainContext",
    "mean_or_nan",
    "training_env",
]
