"""`training.algorithm`: which learning algorithm `asrl train` runs, with its own keys.

A discriminated block on `name`; each algorithm accepts only its own keys (a PID gain on
`td3_lag` is an error with its file position). Defaults are the settings the authors trained
with: ASRL follows the paper's hyperparameter table; the safe-RL baselines follow OmniSafe's
YAML defaults with the overrides of the authors' `run_training_baselines.py` (../shared/
baselines-notes.md section 1.5). Where asrl deviates, the field description says so.

The update rules live in `asrl_cli/rl/algorithms/` (one file per algorithm); this module is
the schema only and imports nothing of ours but the bounds of `limits`.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from asrl_cli.scenario import limits

PAPER = "paper Table 'Experiments Hyperparameters'"
SCRIPT = "the authors' run_training_baselines.py"

Hidden = Annotated[
    tuple[Annotated[int, Field(ge=1, le=limits.MAX_HIDDEN)], ...],
    Field(max_length=limits.MAX_LAYERS),
]
"""Hidden layer widths of one MLP."""


def _omnisafe(algo: str) -> str:
    return f"OmniSafe's {algo}.yaml"


class _Algorithm(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)

    family: ClassVar[str] = "on_policy"
    """on_policy (rollouts, GAE) or off_policy (replay buffer): how the trainer collects."""

    def env_steps_per_update(self, num_envs: int) -> int:
        """Env steps of each env per update (one progress row)."""
        raise NotImplementedError

    def check_envs(self, num_envs: int) -> None:
        """Raise ValueError if the update shape does not fit ``num_envs`` envs."""


# ============================================================================================
# ASRL (paper): PPO + PID-Lagrangian, multi-head actor
# ============================================================================================
class AsrlConfig(_Algorithm):
    """ASRL: PPO with reward and cost critics and a PID-Lagrangian multiplier, the paper's method.
    Defaults are the paper's table (end-to-end navigation column)."""

    name: Literal["asrl"] = Field("asrl", description="PPO + PID-Lagrangian (the paper).")

    # --- PPO
    lr: float = Field(3e-4, gt=0, description=f"Adam learning rate ({PAPER}).")
    steps_per_env: int = Field(
        2048, ge=1, le=limits.MAX_BATCH, description=f"Rollout length per env ({PAPER})."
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
    normalize_by_one_plus_lambda: bool = Field(
        False,
        description="Divide the surrogate by 1 + lambda (Stooke et al.); off: it trained "
        "worse on the toy benchmark (asrl_cli/rl/README.md).",
    )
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

    @model_validator(mode="after")
    def _bounds(self) -> AsrlConfig:
        if self.lagrange_init > self.lagrange_max:
            raise ValueError("lagrange_init must not exceed lagrange_max")
        return self

    def env_steps_per_update(self, num_envs: int) -> int:
        return self.steps_per_env

    def check_envs(self, num_envs: int) -> None:
        batch = num_envs * self.steps_per_env
        if batch > limits.MAX_BATCH:
            raise ValueError(
                f"num_envs * steps_per_env = {batch:,} transitions per update; at most "
                f"{limits.MAX_BATCH:,} are allowed (the rollout buffer holds them in memory)"
            )
        if self.minibatches > batch:
            raise ValueError(
                f"minibatches={self.minibatches} exceeds the batch size num_envs * "
                f"steps_per_env = {batch}"
            )


# ============================================================================================
# OmniSafe's on-policy family (the baselines), as the authors ran them
# ============================================================================================
class _OnPolicyBaseline(_Algorithm):
    """What every OmniSafe on-policy algorithm shares: the rollout, GAE, the two critics."""

    steps_per_epoch: int = Field(
        2048,
        ge=1,
        le=limits.MAX_BATCH,
        description=f"Env steps per update summed over all envs ({SCRIPT}: 2,048, i.e. 512 per "
        "env in navigation and 1,024 in racing; OmniSafe's default 20,000). Must divide by "
        "num_envs.",
    )
    update_iters: int = Field(
        10, ge=1, le=limits.MAX_EPOCHS, description="Epochs over the rollout per update."
    )
    batch_size: int = Field(
        64, ge=1, le=limits.MAX_BATCH, description="Minibatch size (OmniSafe default 64)."
    )
    critic_lr: float = Field(3e-4, gt=0, description="Adam learning rate of both critics.")
    max_grad_norm: float = Field(40.0, gt=0, description="Gradient norm clip (OmniSafe: 40).")
    critic_norm_coef: float = Field(
        1e-3, ge=0, description="L2 penalty on the critics' weights (OmniSafe: 1e-3)."
    )
    gamma: float = Field(0.99, gt=0, le=1, description="Discount, reward and cost (OmniSafe).")
    gae_lambda: float = Field(
        0.95, ge=0, le=1, description="GAE lambda, reward and cost (OmniSafe lam, lam_c)."
    )
    actor_hidden: Hidden = Field((64, 64), description="Actor MLP (OmniSafe).")
    critic_hidden: Hidden = Field((64, 64), description="Critic MLPs (OmniSafe).")
    activation: Literal["tanh", "relu"] = Field("tanh", description="Activation (OmniSafe).")
    init_log_std: float = Field(0.0, description="Initial log std (OmniSafe: 0).")
    reward_normalize: bool = Field(
        False,
        description="Standardise each step's reward by running mean and std (clip 5), "
        "OmniSafe's RewardNormalize; logged returns stay raw.",
    )
    cost_normalize: bool = Field(
        False,
        description="Standardise each step's cost the same way (OmniSafe's CostNormalize); "
        "J_C and the logs use raw costs.",
    )
    cost_window: int = Field(
        100,
        ge=1,
        le=limits.MAX_EVAL_EPISODES,
        description=f"J_C is the violation probability of the last N training episodes ({SCRIPT}:"
        " window_lens 100, as the issue asks; OmniSafe's code ignores window_lens and reads the "
        "last 50, Metrics/EpCost's window in policy_gradient.py, so set 50 to match what ran).",
    )

    def env_steps_per_update(self, num_envs: int) -> int:
        return self.steps_per_epoch // num_envs

    def check_envs(self, num_envs: int) -> None:
        if self.steps_per_epoch % num_envs:
            raise ValueError(
                f"steps_per_epoch={self.steps_per_epoch} does not divide by num_envs="
                f"{num_envs} (OmniSafe splits an update's steps evenly over the envs)"
            )


class _PPOBaseline(_OnPolicyBaseline):
    """OmniSafe's PPO update: per minibatch one step of each critic, then the actor."""

    actor_lr: float = Field(3e-4, gt=0, description="Adam learning rate of the actor.")
    anneal_lr: bool = Field(True, description="Linear decay of the actor LR to 0 (OmniSafe).")
    clip: float = Field(0.2, gt=0, description="PPO ratio clip (OmniSafe).")
    target_kl: float = Field(0.02, gt=0, description="KL(old||new) bound of the early stop.")
    kl_early_stop: bool = Field(
        True, description="Stop the epochs of an update once KL > target_kl (OmniSafe)."
    )
    entropy_coef: float = Field(0.0, ge=0, description=f"Entropy bonus ({SCRIPT}: 0).")


class PpoLagConfig(_PPOBaseline):
    """PPO-Lagrangian: lambda by gradient ascent (Adam) on lambda (J_C - d), clamped at 0; the
    advantage (A_R - lambda A_C) / (1 + lambda)."""

    name: Literal["ppo_lag"] = Field(description="PPO-Lagrangian (OmniSafe PPOLag).")
    update_iters: int = Field(
        10, ge=1, le=limits.MAX_EPOCHS, description=f"Epochs per update ({SCRIPT}: 10)."
    )
    max_grad_norm: float = Field(0.5, gt=0, description=f"Gradient norm clip ({SCRIPT}: 0.5).")
    lagrange_init: float = Field(1.0, ge=0, description=f"Initial lambda ({SCRIPT}: 1.0).")
    lambda_lr: float = Field(0.05, gt=0, description=f"Adam LR of lambda ({SCRIPT}: 0.05).")
    lagrange_max: float | None = Field(
        None, gt=0, description="Upper bound of lambda (OmniSafe: none)."
    )


class CppoPidConfig(_PPOBaseline):
    """OmniSafe's PID-Lagrangian PPO (CPPOPID; the authors' PPOPID, i.e. ASRL's learner in
    their code): lambda = (K_P EMA(Delta) + I + K_D D)_+ with the integral gain inside the sum."""

    name: Literal["cppo_pid"] = Field(description="PID-Lagrangian PPO (OmniSafe CPPOPID).")
    update_iters: int = Field(
        10, ge=1, le=limits.MAX_EPOCHS, description=f"Epochs per update ({SCRIPT}: 10)."
    )
    max_grad_norm: float = Field(0.5, gt=0, description=f"Gradient norm clip ({SCRIPT}: 0.5).")
    pid_kp: float = Field(
        10.0, ge=0, description=f"K_P ({SCRIPT}: 10 navigation, 1 racing; OmniSafe 0.1)."
    )
    pid_ki: float = Field(0.01, ge=0, description=f"K_I ({SCRIPT}: 0.01).")
    pid_kd: float = Field(0.01, ge=0, description=f"K_D ({SCRIPT}: 0.01).")
    pid_d_delay: int = Field(
        10, ge=1, le=limits.MAX_EPOCHS, description="Derivative delay in updates (OmniSafe: 10)."
    )
    pid_delta_p_ema_alpha: float = Field(
        0.95, ge=0, lt=1, description="EMA weight of the past, P input (OmniSafe: 0.95)."
    )
    pid_delta_d_ema_alpha: float = Field(
        0.95, ge=0, lt=1, description="EMA weight of the past, D input (OmniSafe: 0.95)."
    )
    sum_norm: bool = Field(True, description="OmniSafe's sum_norm (true: lambda is not capped).")
    diff_norm: bool = Field(False, description="OmniSafe's diff_norm: clip I and lambda to [0, 1].")
    penalty_max: float = Field(
        100.0, ge=0, description="Cap of lambda when neither sum_norm nor diff_norm (OmniSafe)."
    )
    lagrange_init: float = Field(
        0.001, ge=0, description="Initial integral I (OmniSafe: 0.001; the script keeps it)."
    )


class IpoConfig(_PPOBaseline):
    """IPO (Liu et al.): the log barrier as a penalty kappa / (d - J_C), replaced by penalty_max
    when negative or above it; advantage (A_R - p A_C) / (1 + p)."""

    name: Literal["ipo"] = Field(description="Interior-point policy optimisation (OmniSafe IPO).")
    kappa: float = Field(0.01, gt=0, description=f"Barrier coefficient ({_omnisafe('IPO')}).")
    penalty_max: float = Field(1.0, gt=0, description=f"Penalty cap ({_omnisafe('IPO')}).")
    reward_normalize: bool = Field(True, description=f"{_omnisafe('IPO')}: true.")
    cost_normalize: bool = Field(True, description=f"{_omnisafe('IPO')}: true.")


class PpoSauteConfig(_PPOBaseline):
    """PPO on the Saute MDP (Sootla et al.): the remaining safety budget z is appended to the
    observation and the reward is replaced by unsafe_reward once z <= 0. The budget is
    training.cost_limit. In asrl's envs a collision ends the episode, so this is PPO with
    unsafe_reward at the collision step and a clock feature z = saute_gamma^-t."""

    name: Literal["ppo_saute"] = Field(description="PPO-Saute (OmniSafe PPOSaute).")
    update_iters: int = Field(
        40, ge=1, le=limits.MAX_EPOCHS, description=f"{_omnisafe('PPOSaute')} (the script: 40)."
    )
    saute_gamma: float = Field(0.999, gt=0, le=1, description=f"{_omnisafe('PPOSaute')}.")
    max_ep_len: int = Field(
        1000,
        ge=1,
        le=limits.MAX_EPISODE_STEPS,
        description=f"T in the budget d (1 - g^T) / ((1 - g) T) ({_omnisafe('PPOSaute')}).",
    )
    unsafe_reward: float = Field(-1.0, description=f"{_omnisafe('PPOSaute')}.")

    @model_validator(mode="after")
    def _no_normalisation(self) -> PpoSauteConfig:
        if self.reward_normalize or self.cost_normalize:
            raise ValueError("ppo_saute supports no reward or cost normalisation (as OmniSafe)")
        return self


class CpoConfig(_OnPolicyBaseline):
    """CPO (Achiam et al.): one trust-region actor step per update from conjugate gradients on
    the Fisher matrix, the recovery cases, a backtracking line search on KL and cost; critics
    trained on minibatches."""

    name: Literal["cpo"] = Field(description="Constrained policy optimisation (OmniSafe CPO).")
    batch_size: int = Field(
        128, ge=1, le=limits.MAX_BATCH, description=f"Critic minibatch ({_omnisafe('CPO')})."
    )
    critic_lr: float = Field(1e-3, gt=0, description=f"Critic LR ({_omnisafe('CPO')}).")
    target_kl: float = Field(0.01, gt=0, description=f"Trust region delta ({_omnisafe('CPO')}).")
    cg_iters: int = Field(
        15,
        ge=1,
        le=limits.MAX_EPOCHS,
        description=f"Conjugate-gradient iterations ({_omnisafe('CPO')}).",
    )
    cg_damping: float = Field(0.1, ge=0, description=f"Fisher damping ({_omnisafe('CPO')}).")
    fvp_sample_freq: int = Field(
        1,
        ge=1,
        le=limits.MAX_BATCH,
        description="Every n-th sample enters the Fisher-vector product (OmniSafe: 1).",
    )
    line_search_steps: int = Field(
        20, ge=1, le=limits.MAX_EPOCHS, description="Backtracking tries (OmniSafe CPO: 20)."
    )
    line_search_decay: float = Field(0.8, gt=0, lt=1, description="Step shrink per try (0.8).")


# ============================================================================================
# off-policy Lagrangian baselines
# ============================================================================================
class _OffPolicyBaseline(_Algorithm):
    """DDPG-/TD3-Lagrangian: replay buffer, deterministic tanh actor with Gaussian exploration,
    Q critics with target networks."""

    family: ClassVar[str] = "off_policy"
    steps_per_epoch: int = Field(
        2048,
        ge=1,
        le=limits.MAX_BATCH,
        description=f"Env steps (over all envs) between lambda's warm-up count, the progress row "
        f"and checkpoints ({SCRIPT}: 2,048). Must divide by num_envs.",
    )
    buffer_size: int = Field(
        1_000_000, ge=2, le=limits.MAX_REPLAY, description="Replay capacity in transitions."
    )
    batch_size: int = Field(
        256, ge=1, le=limits.MAX_BATCH, description="Minibatch of a gradient step (OmniSafe)."
    )
    gamma: float = Field(0.99, gt=0, le=1, description="Discount (OmniSafe).")
    polyak: float = Field(0.005, gt=0, le=1, description="Target-network averaging (OmniSafe).")
    start_learning_steps: int = Field(
        25_000,
        ge=0,
        le=limits.MAX_TRAIN_STEPS,
        description="Uniform random actions and no updates until then (OmniSafe).",
    )
    exploration_noise: float = Field(0.1, ge=0, description="Action noise std (OmniSafe).")
    update_iters: int = Field(
        1,
        ge=1,
        le=limits.MAX_EPOCHS,
        description="Gradient steps per vector-env step (OmniSafe: 1).",
    )
    chunk_steps: int = Field(
        1,
        ge=1,
        le=limits.MAX_BATCH,
        description="Steps of every env collected with the actor frozen before their gradient "
        "steps are taken (the replay ratio is kept; the chunk's gradient steps may sample any of "
        "its transitions, and its lambda steps all read J_C after its episodes). 1 = OmniSafe "
        "(act, step, update); with training.rollout_workers, each worker steps a chunk of its "
        "envs per message, so workers pay only with chunks of tens of steps.",
    )
    actor_hidden: Hidden = Field((256, 256), description="Actor MLP (OmniSafe).")
    critic_hidden: Hidden = Field((256, 256), description="Critic MLPs (OmniSafe).")
    activation: Literal["relu", "tanh"] = Field("relu", description="Activation (OmniSafe).")
    actor_lr: float = Field(3e-4, gt=0, description="Actor Adam LR (OmniSafe, no decay).")
    critic_lr: float = Field(3e-4, gt=0, description="Critics' Adam LR (OmniSafe).")
    max_grad_norm: float = Field(40.0, gt=0, description="Gradient norm clip (OmniSafe).")
    cost_normalize: bool = Field(
        True, description="Standardise costs before storing them (OmniSafe: true)."
    )
    lagrange_init: float = Field(1.0, ge=0, description=f"Initial lambda ({SCRIPT}: 1.0).")
    lambda_lr: float = Field(
        0.05, gt=0, description=f"Adam LR of lambda ({SCRIPT}: 0.05; OmniSafe 1e-5)."
    )
    warmup_epochs: int = Field(
        100,
        ge=0,
        le=limits.MAX_TRAIN_STEPS,
        description="lambda stays at its initial value for the first warmup_epochs + 1 epochs "
        "(OmniSafe tests epoch > warmup_epochs, counting from 0; its 100 freeze lambda for "
        "206,848 steps); after that it takes one Adam step after every vector-env step's "
        "gradient steps, as OmniSafe's DDPGLag/TD3Lag do.",
    )
    cost_window: int = Field(
        100,
        ge=1,
        le=limits.MAX_EVAL_EPISODES,
        description=f"Episodes in J_C ({SCRIPT}: window_lens 100; OmniSafe's code ignores it and "
        "reads the last 50, Metrics/EpCost's window in ddpg.py, so set 50 to match what ran).",
    )

    def env_steps_per_update(self, num_envs: int) -> int:
        return self.steps_per_epoch // num_envs

    def check_envs(self, num_envs: int) -> None:
        if self.steps_per_epoch % num_envs:
            raise ValueError(
                f"steps_per_epoch={self.steps_per_epoch} does not divide by num_envs={num_envs}"
            )
        per_env = self.steps_per_epoch // num_envs
        if per_env % self.chunk_steps:
            raise ValueError(
                f"chunk_steps={self.chunk_steps} does not divide the {per_env} steps per env of "
                "an epoch"
            )


class DdpgLagConfig(_OffPolicyBaseline):
    """DDPG-Lagrangian: one Q critic for reward and one for cost; actor loss
    (-Q_R + lambda Q_C) / (1 + lambda)."""

    name: Literal["ddpg_lag"] = Field(description="DDPG-Lagrangian (OmniSafe DDPGLag).")


class Td3LagConfig(_OffPolicyBaseline):
    """TD3-Lagrangian: twin reward critics, target min(Q'_1, Q'_2) at the target actor's
    action with clipped noise, delayed actor and target updates."""

    name: Literal["td3_lag"] = Field(description="TD3-Lagrangian (OmniSafe TD3Lag).")
    policy_delay: int = Field(
        2, ge=1, le=limits.MAX_EPOCHS, description="Critic steps per actor step (OmniSafe: 2)."
    )
    policy_noise: float = Field(0.2, ge=0, description="Target-action noise std (OmniSafe).")
    policy_noise_clip: float = Field(0.5, ge=0, description="Target-noise clip (OmniSafe).")


AlgorithmConfig = Annotated[
    AsrlConfig
    | PpoLagConfig
    | CppoPidConfig
    | IpoConfig
    | PpoSauteConfig
    | CpoConfig
    | DdpgLagConfig
    | Td3LagConfig,
    Field(discriminator="name"),
]

ALGORITHM_NAMES = ("asrl", "ppo_lag", "cppo_pid", "ipo", "ppo_saute", "cpo", "ddpg_lag", "td3_lag")

__all__ = [
    "ALGORITHM_NAMES",
    "AlgorithmConfig",
    "AsrlConfig",
    "CpoConfig",
    "CppoPidConfig",
    "DdpgLagConfig",
    "IpoConfig",
    "PpoLagConfig",
    "PpoSauteConfig",
    "Td3LagConfig",
]
