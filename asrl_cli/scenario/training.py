"""The `training:` block of a scenario: every hyperparameter of an ASRL run, one typed model.

Defaults are the paper's values (Table "Experiments Hyperparameters", end-to-end multi-robot
navigation column); a description names the source of each, and what differs per experiment
(racing: 2 envs, PID kp 1; ablation: frame stack 1, perturbed Gaussian) is set in the shipped
scenario files. The trainer (`asrl_cli.rl`) takes this model as its config.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from asrl_cli.scenario import limits

PAPER = "paper Table 'Experiments Hyperparameters'"

Hidden = Annotated[
    tuple[Annotated[int, Field(ge=1, le=limits.MAX_HIDDEN)], ...],
    Field(max_length=limits.MAX_LAYERS),
]
"""Hidden layer widths of one MLP."""


class TrainConfig(BaseModel):
    """Hyperparameters of PPO with a PID-Lagrangian (ASRL), and the run's runtime knobs."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)

    # --- budget and PPO
    total_steps: int = Field(
        1_000_000,
        ge=1,
        le=limits.MAX_TRAIN_STEPS,
        description=f"Env steps summed over envs ({PAPER}: 1M).",
    )
    lr: float = Field(3e-4, gt=0, description=f"Adam learning rate ({PAPER}).")
    num_envs: int = Field(
        4,
        ge=1,
        le=limits.MAX_ENVS,
        description=f"Parallel envs ({PAPER}: 4 navigation, 2 racing).",
    )
    steps_per_env: int = Field(
        2048,
        ge=1,
        le=limits.MAX_BATCH,
        description=f"Rollout length per env ({PAPER}); num_envs * steps_per_env is at most "
        f"{limits.MAX_BATCH:,} transitions (the rollout buffer holds them all).",
    )
    minibatches: int = Field(
        32, ge=1, le=limits.MAX_EPOCHS, description=f"Minibatches per epoch ({PAPER})."
    )
    epochs: int = Field(10, ge=1, le=limits.MAX_EPOCHS, description=f"Update epochs ({PAPER}).")
    gamma: float = Field(0.99, gt=0, le=1, description=f"Discount, reward and cost ({PAPER}).")
    gae_lambda: float = Field(0.95, ge=0, le=1, description=f"GAE lambda, both critics ({PAPER}).")
    clip: float = Field(0.2, gt=0, description=f"PPO ratio clip, also the value clip ({PAPER}).")
    clip_value: bool = Field(True, description=f"Clipped value losses ({PAPER}).")
    vf_coef: float = Field(0.5, ge=0, description=f"Value loss weight, both critics ({PAPER}).")
    ent_coef: float = Field(0.0, ge=0, description=f"Entropy bonus ({PAPER}).")
    max_grad_norm: float = Field(0.5, gt=0, description=f"Gradient norm clip ({PAPER}).")
    anneal_lr: bool = Field(True, description=f"Linear LR annealing to 0 ({PAPER}).")
    norm_adv: bool = Field(True, description=f"Normalise reward advantages ({PAPER}).")
    norm_cost: bool = Field(True, description=f"Normalise cost advantages ({PAPER}).")
    adam_eps: float = Field(1e-5, gt=0, description="Adam epsilon (not in the paper; CleanRL's).")

    # --- PID Lagrangian (Stooke et al. 2020, paper eq. pid_lagrangian)
    lagrange_init: float = Field(1.0, ge=0, description=f"Initial lambda ({PAPER}).")
    lagrange_max: float = Field(100.0, ge=0, description=f"Upper clip of lambda ({PAPER}).")
    pid_kp: float = Field(10.0, ge=0, description=f"K_P ({PAPER}: 10 navigation, 1 racing).")
    pid_ki: float = Field(0.1, ge=0, description=f"K_I ({PAPER}).")
    pid_kd: float = Field(0.1, ge=0, description=f"K_D ({PAPER}).")
    pid_ema_alpha: float = Field(
        0.95, ge=0, lt=1, description=f"EMA weight of the old value ({PAPER})."
    )
    pid_delay: int = Field(
        1, ge=1, le=limits.MAX_EPOCHS, description=f"Updates between derivative samples ({PAPER})."
    )
    cost_limit: float = Field(
        0.25, ge=0, description=f"Limit d on the per-episode violation probability ({PAPER})."
    )
    normalize_by_one_plus_lambda: bool = Field(
        False,
        description="Divide the surrogate by 1 + lambda (Stooke et al.); off: it trained "
        "worse on the toy benchmark (asrl_cli/rl/README.md).",
    )

    # --- observations
    frame_stack: int = Field(
        5,
        ge=1,
        le=limits.MAX_FRAME_STACK,
        description=f"Frames stacked ({PAPER}: 5 e2e, 1 ablation).",
    )
    obs_clip: float = Field(10.0, gt=0, description="Clip of normalised observations (CleanRL).")
    reward_scaling: bool = Field(
        False, description="Scale rewards by the running return std (not in the paper; off)."
    )

    # --- agent
    actor_hidden: Hidden = Field((64, 64), description=f"Actor MLP ({PAPER}).")
    critic_hidden: Hidden = Field((64, 64), description=f"Critic MLPs ({PAPER}).")
    activation: Literal["tanh", "relu"] = Field("tanh", description=f"Activation ({PAPER}).")
    distribution: Literal["gaussian", "perturbed_gaussian"] = Field(
        "gaussian", description=f"Actor distribution ({PAPER}: Perturbed Gaussian in ablation)."
    )
    rpo_alpha: float = Field(0.5, ge=0, description=f"Perturbed Gaussian alpha ({PAPER}).")
    init_log_std: float = Field(0.0, description="Initial log std (CleanRL's; sigma = 1).")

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
        1, ge=1, le=limits.MAX_ENVS, description="torch threads (1 measured fastest)."
    )
    rollout_workers: (
        Annotated[int, Field(ge=0, le=limits.MAX_ENVS, strict=True)] | Literal["auto"]
    ) = Field(
        0,
        description="Processes that each collect the rollout of num_envs/W envs with their own "
        "copy of the policy, one message per update: 0 = in the trainer's process, N = N "
        "processes (at most num_envs), auto = min(num_envs, CPU count). Results are "
        "reproducible for a given seed and W; 1 equals 0. Measured speed: asrl_cli/rl/README.md.",
    )
    extra: dict[str, Any] = Field(default_factory=dict, description="Free metadata for the card.")

    @model_validator(mode="before")
    @classmethod
    def _removed_keys(cls, data: Any) -> Any:
        # async_envs (per-step worker processes) was superseded by rollout_workers; saved
        # configs (policy cards, resume files) still carry `async_envs: false`.
        if isinstance(data, Mapping) and "async_envs" in data:
            data = dict(data)
            if data.pop("async_envs"):
                raise ValueError(
                    "async_envs was removed (per-step hand-offs to worker processes gave no "
                    "speed-up); use rollout_workers: auto (or a number of processes) instead"
                )
        return data

    @model_validator(mode="after")
    def _fits(self) -> TrainConfig:
        if self.batch_size > limits.MAX_BATCH:
            raise ValueError(
                f"num_envs * steps_per_env = {self.batch_size:,} transitions per update; at most "
                f"{limits.MAX_BATCH:,} are allowed (the rollout buffer holds them in memory)"
            )
        if self.minibatches > self.batch_size:
            raise ValueError(
                f"minibatches={self.minibatches} exceeds the batch size num_envs * "
                f"steps_per_env = {self.batch_size}"
            )
        if isinstance(self.rollout_workers, int) and self.rollout_workers > self.num_envs:
            raise ValueError(
                f"rollout_workers={self.rollout_workers} exceeds num_envs={self.num_envs}: each "
                "worker steps at least one env (use auto, or raise num_envs)"
            )
        if self.lagrange_init > self.lagrange_max:
            raise ValueError("lagrange_init must not exceed lagrange_max")
        return self

    @property
    def batch_size(self) -> int:
        """Transitions per update: num_envs * steps_per_env."""
        return self.num_envs * self.steps_per_env

    @property
    def num_updates(self) -> int:
        """Updates needed to reach at least total_steps (ceil; 1M steps -> 123 updates)."""
        return max(1, math.ceil(self.total_steps / self.batch_size))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (tuples become lists)."""
        return self.model_dump(mode="json")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Build from to_dict() output or a subset; an unknown key is a ValueError."""
        unknown = sorted(set(data) - set(cls.model_fields) - {"async_envs"})
        if unknown:
            raise ValueError(
                f"unknown TrainConfig field(s): {', '.join(unknown)}; "
                f"known fields: {', '.join(sorted(cls.model_fields))}"
            )
        return cls.model_validate(dict(data))

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed, validated again."""
        return self.model_validate({**self.model_dump(), **changes})


__all__ = ["TrainConfig", "ValidationError"]
