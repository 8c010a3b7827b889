"""The env contract every domain implements: what the trainer, the evaluator, the recorder,
`asrl compile` and `asrl bench` may ask of an env, declared once.

`SafeEnv` is a `typing.Protocol`, not a base class: an env conforms by having these members
(`check_safe_env` holds it to them), so an env that cannot inherit `gymnasium.Env` — one batched
over episodes, built on `gymnasium.vector.VectorEnv` or a VMAS-style simulator — conforms as
well, and the shipped envs keep their one base (`gymnasium.Env`) and no shared mutable state.

Batched envs: everything declared here is per env, not per episode (`action_heads`,
`info_type`, `metrics` (summary and headline metrics), `describe()`), so a later env stepping B
episodes in one vectorised call implements the same members with B as a leading axis of every
per-episode value — `builtin_action()` of shape (B, n_act), `n_agents` an int array of B, each
`info_type` key an array of B (gymnasium's vector-info convention) — and sets `episodes = B`
(1 here). Callers that read only these members (runner, trainer, bench, tables, compile) run
it unchanged; the per-episode loops read `episodes` to split records.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, TypedDict, runtime_checkable

import gymnasium as gym
import numpy as np


class StepInfo(TypedDict):
    """The `info` of every `step` of every domain (a domain may add keys in its own subclass).

    The ego's safety filter reports its last decision of the step (`h`, `slack`, `qp_status`,
    `gamma`), and the counts cover every filter call of the step (`qp_solves` of them)."""

    cost: float  # 1.0 on a step with a collision, else 0.0
    collision: bool
    success: bool  # the domain's goal reached (navigation: at the goal; racing: won)
    h: np.ndarray  # the ego's barrier values, one per QP row
    h_min: float  # smallest active barrier value (inf when no row is active)
    slack: np.ndarray  # the QP's slack per row (0 where a row is met)
    slack_max: float
    intervention: float  # mean |u_safe - u_nominal| over the step's filter calls
    qp_status: str
    qp_iterations: int
    qp_infeasible: int
    qp_solves: int
    fallback: int  # filter calls that applied `safety.infeasible`'s fallback input
    gamma: np.ndarray  # the gamma the filter used, one per gamma group
    gamma_requested: np.ndarray  # the gamma the action asked for
    min_distance: float  # closest approach to another agent so far
    steps: int  # simulation steps of the episode so far


@dataclass(frozen=True)
class EnvDescription:
    """What `asrl compile` prints of an env, and what the recorder and bench read from it."""

    observation_size: int
    action_heads: dict[str, int]
    rows_per_barrier: list[int]  # QP rows of each of the ego's barriers, in barrier order
    qp_variables: dict[str, int]  # u, gamma, slack
    qp_constraints: int
    gamma_groups: list[str]
    step_seconds: float  # simulated seconds per env.step
    decisions_per_step: int  # filter decisions per env.step (simulation or control steps)
    horizon_steps: int  # most env.steps an episode can take


@dataclass(frozen=True)
class MetricSpec:
    """How a domain's episodes are summarised and tabled.

    :param summary: `info["episode_metrics"]` key -> summary.json key, beyond the shared
        success/collision/timeout/length/return figures.
    :param headline: (primary rate, collision rate, length) as grids, sweeps and reports print.
    :param ranked: a metric that takes the length's place where a ranking is wanted (racing's
        mean rank), or None.
    """

    summary: Mapping[str, str]
    headline: tuple[str, str, str]
    ranked: str | None = None


@runtime_checkable
class SafeEnv(Protocol):
    """An asrl env: a gymnasium-style reset/step with the members below."""

    metrics: ClassVar[MetricSpec]
    info_type: ClassVar[type]  # the TypedDict (a StepInfo subclass) of every step's info
    episodes: ClassVar[int]  # episodes stepped per call (1; B for an env batched over episodes)
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box
    action_heads: dict[str, int]  # head name -> dims, in action order: "action", "gamma"
    compiled: Any  # the compiled scenario the env was built from

    @property
    def n_agents(self) -> int:
        """Agents of the current episode (the ego included); 0 before the first reset."""
        ...

    @property
    def elapsed_s(self) -> float:
        """Simulated seconds of the current episode (0 before the first reset)."""
        ...

    def builtin_action(self) -> np.ndarray:
        """The "action" head's value of the built-in controller (no policy), where that head
        has dims."""
        ...

    def describe(self) -> EnvDescription: ...

    def reset(self, *, seed: int | None = None, options: dict | None = None): ...

    def step(self, action): ...


def safe_env(env: gym.Env) -> SafeEnv | None:
    """The asrl env under a gymnasium env's wrappers, or None for any other env."""
    base = env.unwrapped
    return base if isinstance(base, SafeEnv) else None


@runtime_checkable
class DeclaresActionHeads(Protocol):
    """The one member of the contract a trainer needs, for envs that are not asrl's: how the
    flat action splits into heads (None: the whole action is one head)."""

    action_heads: Mapping[str, int] | None


def action_heads_of(env: gym.Env) -> dict[str, int] | None:
    """The env's action heads (an asrl env's, or any env's that declares them); None when the
    env declares none (its whole action is one head)."""
    base = env.unwrapped
    heads = base.action_heads if isinstance(base, DeclaresActionHeads) else None
    return None if heads is None else {str(k): int(v) for k, v in dict(heads).items()}


def summary_metrics_of(env: gym.Env) -> dict[str, str]:
    """The domain's extra summary figures (episode metric -> summary key)."""
    base = safe_env(env)
    return {} if base is None else dict(base.metrics.summary)
