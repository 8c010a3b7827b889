"""Hyperparameters of the ASRL trainer, as one typed dataclass.

Every default is the paper's value (Table "Experiments Hyperparameters", end-to-end multi-robot
navigation column) unless the comment says otherwise. Values the paper does not state carry a
comment naming where they come from.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

Distribution = Literal["gaussian", "perturbed_gaussian"]
Activation = Literal["tanh", "relu"]


@dataclass
class TrainConfig:
    """Everything that determines an ASRL training run.

    ``to_dict``/``from_dict`` round-trip through plain JSON types; ``config.json`` in the run
    directory and the ``card`` of every checkpoint hold ``to_dict()``.
    """

    # --- budget and PPO (paper Table "Experiments Hyperparameters") ---
    total_steps: int = 1_000_000  # "Total Timesteps 1M" (env steps summed over all envs)
    lr: float = 3e-4  # "Learning Rate 3e-4"
    num_envs: int = 4  # "Nr Environments 4" (navigation; racing uses 2)
    steps_per_env: int = 2048  # "Nr Steps 2048" (rollout length per env)
    minibatches: int = 32  # "Nr Minibatches 32"
    epochs: int = 10  # "Update Epochs 10"
    gamma: float = 0.99  # "Discount Factor 0.99" (reward and cost)
    gae_lambda: float = 0.95  # "GAE lambda 0.95" (reward and cost)
    clip: float = 0.2  # "Clip Coeff. 0.2" (ratio clip; also the value-clip range)
    clip_value: bool = True  # "Clip Value Loss True"
    vf_coef: float = 0.5  # "Value Function Coeff. 0.5" (both critics)
    ent_coef: float = 0.0  # "Entropy Bonus 0.0"
    max_grad_norm: float = 0.5  # "Max Grad Norm 0.5"
    anneal_lr: bool = True  # "LR Annealing True" (linear to 0 over the run)
    norm_adv: bool = True  # "Normalize Advantages True"
    norm_cost: bool = True  # "Normalize Costs True" (cost advantages: centre and scale)
    adam_eps: float = 1e-5  # not in the paper; CleanRL/authors' crpo value

    # --- PID Lagrangian (paper Table; rule of Stooke et al. 2020, paper eq. pid_lagrangian) ---
    lagrange_init: float = 1.0  # "Lagrange Multiplier Init 1.0"
    lagrange_max: float = 100.0  # "Lagrange Multiplier Max 100"
    pid_kp: float = 10.0  # "PID Lagrangian Gains [10.0, 0.1, 0.1]" (navigation; racing kp=1)
    pid_ki: float = 0.1  # idem
    pid_kd: float = 0.1  # idem
    pid_ema_alpha: float = 0.95  # "PID Lagrangian EMA Alpha 0.95" (weight of the old value)
    pid_delay: int = 1  # "PID Lagrangian Delay 1" (updates between derivative samples)
    cost_limit: float = 0.25  # "Cost Limit 0.25" (per-episode violation probability)
    normalize_by_one_plus_lambda: bool = False
    """Divide the policy surrogate by ``1 + lambda`` (Stooke et al.). Not in the paper's table.
    Off by default: on the toy benchmark (see ``asrl_cli/rl/README.md``) it made no measurable
    difference, because Adam is invariant to a slowly varying loss scale, so we keep the loss
    exactly as the paper writes it (``L_R - lambda * L_C``)."""

    # --- observation pipeline ---
    frame_stack: int = 5  # "Frame Stack 5" (end-to-end; ablation study uses 1)
    obs_clip: float = 10.0  # not in the paper; clip of the normalised obs (CleanRL/crpo value)
    reward_scaling: bool = False
    """Scale rewards by the running std of the discounted return (learning signal only, never
    the logged returns). Not in the paper's table. Off by default: ASRL rewards are already
    O(1) per episode, and the authors' racing runs normalised rewards twice (reference notes
    section 8.12); the scaler lives only here so that it can never be applied twice."""

    # --- agent (paper Table, "Agent" rows) ---
    actor_hidden: tuple[int, ...] = (64, 64)  # "Actor Architecture [64, 64]"
    critic_hidden: tuple[int, ...] = (64, 64)  # "Critic Architecture [64, 64]"
    activation: Activation = "tanh"  # "Actor/Critic Activation Tanh"
    distribution: Distribution = "gaussian"  # "Actor Distribution Gaussian" (ablation: perturbed)
    rpo_alpha: float = 0.5  # "Perturbed Gaussian (alpha=0.5)"
    init_log_std: float = 0.0  # not in the paper; CleanRL/crpo value (sigma = 1)

    # --- evaluation (paper Table) ---
    eval_every_updates: int = 10  # "Evaluation frequency 10" (updates)
    eval_episodes: int = 20  # "Nr Evaluation Episodes 20"

    # --- runtime (not hyperparameters of the method) ---
    seed: int = 0
    torch_threads: int = 1  # 1 is fastest for 64-unit MLPs on CPU (benchmarks/bench_trainer.py)
    async_envs: bool = False  # True: gymnasium AsyncVectorEnv (one process per env)

    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form metadata recorded in the card (e.g. a run name); ignored by the trainer."""

    def __post_init__(self) -> None:
        self.actor_hidden = tuple(int(h) for h in self.actor_hidden)
        self.critic_hidden = tuple(int(h) for h in self.critic_hidden)
        positive_ints = (
            "total_steps", "num_envs", "steps_per_env", "minibatches", "epochs",
            "frame_stack", "pid_delay", "eval_every_updates", "torch_threads",
        )
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"TrainConfig.{name} must be an integer >= 1, got {value!r}")
        if self.eval_episodes < 0:
            raise ValueError(f"TrainConfig.eval_episodes must be >= 0, got {self.eval_episodes}")
        if self.minibatches > self.batch_size:
            raise ValueError(
                f"TrainConfig.minibatches={self.minibatches} exceeds the batch size "
                f"num_envs * steps_per_env = {self.batch_size}"
            )
        if self.distribution not in ("gaussian", "perturbed_gaussian"):
            raise ValueError(
                f"TrainConfig.distribution must be 'gaussian' or 'perturbed_gaussian', "
                f"got {self.distribution!r}"
            )
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"TrainConfig.activation must be 'tanh' or 'relu', got "
                             f"{self.activation!r}")
        if not 0.0 <= self.pid_ema_alpha < 1.0:
            raise ValueError(f"TrainConfig.pid_ema_alpha must be in [0, 1), got "
                             f"{self.pid_ema_alpha}")
        for name in ("pid_kp", "pid_ki", "pid_kd", "lagrange_init", "lagrange_max", "rpo_alpha"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrainConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.lagrange_init > self.lagrange_max:
            raise ValueError("TrainConfig.lagrange_init must not exceed lagrange_max")

    # --- derived quantities ---
    @property
    def batch_size(self) -> int:
        """Transitions per update: ``num_envs * steps_per_env``."""
        return self.num_envs * self.steps_per_env

    @property
    def num_updates(self) -> int:
        """Updates needed to reach at least ``total_steps`` (ceil; 1M steps -> 123 updates)."""
        return max(1, math.ceil(self.total_steps / self.batch_size))

    # --- (de)serialisation ---
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types only (tuples become lists)."""
        out = dataclasses.asdict(self)
        out["actor_hidden"] = list(self.actor_hidden)
        out["critic_hidden"] = list(self.critic_hidden)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Build a config from ``to_dict()`` output (or a subset of it).

        :param data: field name -> value; missing fields take their defaults.
        :raises ValueError: on an unknown field name (a typo must not pass silently).
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(
                f"unknown TrainConfig field(s): {', '.join(unknown)}; "
                f"known fields: {', '.join(sorted(known))}"
            )
        return cls(**dict(data))

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
