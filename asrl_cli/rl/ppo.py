"""Where the ASRL trainer used to live; kept so that ``asrl_cli.rl.ppo`` imports still work.

The training loop is ``asrl_cli/rl/trainer.py`` and the ASRL update is
``asrl_cli/rl/algorithms/asrl.py``.
"""

from asrl_cli.rl.algorithms.asrl import asrl_update
from asrl_cli.rl.rollout import RolloutBuffer, RolloutStats
from asrl_cli.rl.trainer import (
    EVAL_ENV_INDEX,
    EVAL_SEED_OFFSET,
    PROGRESS_COLUMNS,
    TrainResult,
    action_heads_of,
    evaluate,
    is_better_eval,
    train,
)

__all__ = [
    "EVAL_ENV_INDEX",
    "EVAL_SEED_OFFSET",
    "PROGRESS_COLUMNS",
    "RolloutBuffer",
    "RolloutStats",
    "TrainResult",
    "action_heads_of",
    "asrl_update",
    "evaluate",
    "is_better_eval",
    "train",
]
