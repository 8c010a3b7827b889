"""The trainer: ASRL (PPO + PID-Lagrangian, multi-head actor) and safe-RL baselines.

Public API::

    from asrl_cli.rl import TrainConfig, train, LoadedPolicy

    result = train(make_env, TrainConfig(total_steps=200_000), "runs/nav", scenario_text=src)
    policy = LoadedPolicy.load(result.best_checkpoint)

See ``asrl_cli/rl/README.md`` for the run-directory layout, the checkpoint format and the
design decisions.
"""

from asrl_cli.rl.checkpoint import PolicyFileError
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.frame_stack import FrameStack
from asrl_cli.rl.gae import compute_gae
from asrl_cli.rl.model import ActorCritic
from asrl_cli.rl.normalize import ObsNormalizer, RewardScaler, RunningMeanStd
from asrl_cli.rl.pid_lagrangian import PIDLagrangian, PIDLagrangianState, violation_probability
from asrl_cli.rl.policy import LoadedPolicy, SpaceMismatchError
from asrl_cli.rl.trainer import EVAL_ENV_INDEX, PROGRESS_COLUMNS, TrainResult, train

__all__ = [
    "EVAL_ENV_INDEX",
    "PROGRESS_COLUMNS",
    "ActorCritic",
    "FrameStack",
    "LoadedPolicy",
    "ObsNormalizer",
    "PIDLagrangian",
    "PIDLagrangianState",
    "PolicyFileError",
    "RewardScaler",
    "RunningMeanStd",
    "SpaceMismatchError",
    "TrainConfig",
    "TrainResult",
    "compute_gae",
    "train",
    "violation_probability",
]
