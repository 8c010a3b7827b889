"""The `training:` block of a scenario: every setting of a training run, one typed model.

The block holds what any run has (budget, envs, cost limit, frame stack, evaluation, runtime)
and `algorithm:`, the learner with its own keys (`asrl_cli/scenario/algorithms.py`; default
ASRL). Defaults are the paper's values (Table "Experiments Hyperparameters", end-to-end
multi-robot navigation column); a description names the source of each, and what differs per
experiment (racing: 2 envs, PID kp 1; ablation: frame stack 1, perturbed Gaussian) is set in
the shipped scenario files. The trainer (`asrl_cli.rl`) takes this model as its config.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from asrl_cli.scenario import limits
from asrl_cli.scenario.algorithms import PAPER, AlgorithmConfig, AsrlConfig

Hidden = Annotated[
    tuple[Annotated[int, Field(ge=1, le=limits.MAX_HIDDEN)], ...],
    Field(max_length=limits.MAX_LAYERS),
]
"""Hidden layer widths of one MLP."""


class TrainConfig(BaseModel):
    """What every training run has (budget, envs, cost limit, observations, evaluation, runtime)
    and `algorithm`, the learner with its own hyperparameters (default: ASRL)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)

    # --- budget, envs, the constraint
    total_steps: int = Field(
        1_000_000,
        ge=1,
        le=limits.MAX_TRAIN_STEPS,
        description=f"Env steps summed over envs ({PAPER}: 1M).",
    )
    num_envs: int = Field(
        4,
        ge=1,
        le=limits.MAX_ENVS,
        description=f"Parallel envs ({PAPER}: 4 navigation, 2 racing).",
    )
    cost_limit: float = Field(
        0.25, ge=0, description=f"Limit d on the per-episode violation probability ({PAPER})."
    )

    # --- observations
    frame_stack: int = Field(
        5,
        ge=1,
        le=limits.MAX_FRAME_STACK,
        description=f"Frames stacked ({PAPER}: 5 e2e, 1 ablation).",
    )
    obs_clip: float = Field(10.0, gt=0, description="Clip of normalised observations (CleanRL).")

    # --- evaluation
    eval_every_updates: int = Field(
        10, ge=1, le=limits.MAX_TRAIN_STEPS, description=f"Evaluation frequency ({PAPER})."
    )
    eval_episodes: int = Field(
        20, ge=0, le=limits.MAX_EVAL_EPISODES, description=f"Episodes per evaluation ({PAPER})."
    )

    # --- runtime (not hyperparameters of the method)
    seed: int = Field(
        0,
        ge=0,
        le=2**63 - 1,
        description="Run seed (envs and networks derive theirs from it; numpy and torch take "
        "0 to 2^63 - 1).",
    )
    torch_threads: int = Field(
        1,
        ge=1,
        le=limits.MAX_ENVS,
        description="torch threads (1 measured fastest for the PPO family's 64-wide nets; the "
        "off-policy 256-wide gradient step takes 14.1 ms with 2 against 19.1 ms with 1 on a "
        "2-core machine that runs nothing else: asrl_cli/rl/README.md).",
    )
    rollout_workers: (
        Annotated[int, Field(ge=0, le=limits.MAX_ENVS, strict=True)] | Literal["auto"]
    ) = Field(
        0,
        description="Processes that each collect the rollout of num_envs/W envs with their own "
        "copy of the policy, one message per update (off-policy: per chunk): 0 = in the "
        "trainer's process, N = N processes (at most num_envs), auto = min(num_envs, CPU count) "
        "(off-policy: 0, since a message per step of OmniSafe's chunk_steps 1 costs more than "
        "it saves). Results are reproducible for a given seed and W; 1 equals 0. Measured "
        "speed: asrl_cli/rl/README.md.",
    )
    extra: dict[str, Any] = Field(default_factory=dict, description="Free metadata for the card.")

    algorithm: AlgorithmConfig = Field(
        default_factory=AsrlConfig,
        description="The learner: `name` picks it (asrl, ppo_lag, cppo_pid, ipo, ppo_saute, "
        "cpo, ddpg_lag, td3_lag), the other keys are that algorithm's own.",
    )

    @model_validator(mode="before")
    @classmethod
    def _migrate(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        data = dict(data)
        # async_envs (per-step worker processes) was superseded by rollout_workers; saved
        # configs (policy cards, resume files) still carry `async_envs: false`.
        if "async_envs" in data and data.pop("async_envs"):
            raise ValueError(
                "async_envs was removed (per-step hand-offs to worker processes gave no "
                "speed-up); use rollout_workers: auto (or a number of processes) instead"
            )
        # Before `algorithm` existed the ASRL keys sat at this level: configs, policy cards
        # and resume files written then still load (as ASRL).
        flat = [k for k in data if k in LEGACY_ASRL_KEYS]
        if flat:
            if "algorithm" in data:
                moved = ", ".join(f"{k} -> algorithm.{k}" for k in flat)
                raise ValueError(
                    f"{', '.join(flat)} belong(s) to training.algorithm now ({moved}); write "
                    "them there"
                )
            data["algorithm"] = {"name": "asrl", **{k: data.pop(k) for k in flat}}
        algorithm = data.get("algorithm")
        if isinstance(algorithm, Mapping) and "name" not in algorithm:
            data["algorithm"] = {"name": "asrl", **algorithm}
        return data

    @model_validator(mode="after")
    def _fits(self) -> TrainConfig:
        self.algorithm.check_envs(self.num_envs)
        if isinstance(self.rollout_workers, int) and self.rollout_workers > self.num_envs:
            raise ValueError(
                f"rollout_workers={self.rollout_workers} exceeds num_envs={self.num_envs}: each "
                "worker steps at least one env (use auto, or raise num_envs)"
            )
        return self

    @property
    def steps_per_env(self) -> int:
        """Steps of each env per update."""
        return self.algorithm.env_steps_per_update(self.num_envs)

    @property
    def batch_size(self) -> int:
        """Env steps per update, summed over envs (ASRL: num_envs * steps_per_env)."""
        return self.num_envs * self.steps_per_env

    @property
    def num_updates(self) -> int:
        """Updates needed to reach at least total_steps (ceil; 1M steps -> 123 ASRL updates)."""
        return max(1, math.ceil(self.total_steps / self.batch_size))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (tuples become lists)."""
        return self.model_dump(mode="json")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Build from to_dict() output or a subset (an old flat ASRL config loads too); an
        unknown key is a ValueError."""
        known = set(cls.model_fields) | {"async_envs"} | LEGACY_ASRL_KEYS
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(
                f"unknown TrainConfig field(s): {', '.join(unknown)}; "
                f"known fields: {', '.join(sorted(cls.model_fields))}"
            )
        return cls.model_validate(dict(data))

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed, validated again. ``algorithm`` may be given as a
        dict of the algorithm's keys to change (``replace(algorithm={"lr": 1e-4})``)."""
        data = self.model_dump()
        algorithm = changes.pop("algorithm", None)
        asrl_keys = {k: changes.pop(k) for k in list(changes) if k in LEGACY_ASRL_KEYS}
        if asrl_keys:  # replace(lr=...) on an ASRL config, as before `algorithm` existed
            if data["algorithm"]["name"] != "asrl" or algorithm is not None:
                raise ValueError(f"{', '.join(asrl_keys)}: give them as algorithm={{...}}")
            algorithm = asrl_keys
        if isinstance(algorithm, Mapping):
            base = (
                {}
                if algorithm.get("name", data["algorithm"]["name"]) != data["algorithm"]["name"]
                else data["algorithm"]
            )
            data["algorithm"] = {**base, **algorithm}
        elif algorithm is not None:
            data["algorithm"] = algorithm
        return self.model_validate({**data, **changes})

    def flat(self) -> dict[str, Any]:
        """``to_dict()`` with the algorithm's keys as ``algorithm.<key>`` (for diffs, cards)."""
        data = self.to_dict()
        algorithm = data.pop("algorithm")
        return {**data, **{f"algorithm.{k}": v for k, v in algorithm.items()}}


RUNTIME_FIELDS = frozenset(
    {
        "total_steps",
        "torch_threads",
        "rollout_workers",
        "eval_every_updates",
        "eval_episodes",
        "extra",
    }
)
"""Fields of `training:` that a resumed run may change (runtime knobs and the budget): they do
not change what is being trained, so runs that differ only in them are one experiment."""

LEGACY_ASRL_KEYS = frozenset(AsrlConfig.model_fields) - {"name"}
"""ASRL keys that sat directly under `training:` before `training.algorithm` existed."""


__all__ = ["LEGACY_ASRL_KEYS", "RUNTIME_FIELDS", "TrainConfig", "ValidationError"]
