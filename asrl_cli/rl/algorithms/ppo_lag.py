"""PPO-Lagrangian (OmniSafe PPOLag): the Lagrange multiplier by gradient ascent.

Before each policy update lambda takes one Adam step on ``-lambda (J_C - d)`` and is clamped
at 0 (``GradientLagrangian``); the PPO update (``omnisafe_ppo.PPOBaseline``) then uses the
advantage ``(A_R - lambda A_C) / (1 + lambda)``. Defaults: the authors' script (lambda starts
at 1.0, learning rate 0.05, 10 epochs, gradient clip 0.5).
"""

from __future__ import annotations

from typing import Any, ClassVar

from asrl_cli.rl.algorithms import register
from asrl_cli.rl.algorithms.base import TrainContext
from asrl_cli.rl.algorithms.omnisafe_ppo import PPOBaseline
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.multipliers import GradientLagrangian


@register
class PpoLag(PPOBaseline):
    name: ClassVar[str] = "ppo_lag"

    def __init__(self, config: TrainConfig, context: TrainContext) -> None:
        super().__init__(config, context)
        algo = config.algorithm
        self.lagrange = GradientLagrangian(
            config.cost_limit, algo.lagrange_init, algo.lambda_lr, algo.lagrange_max
        )

    def cost_weight(self, j_c: float | None) -> float:
        return self.lagrange.update(j_c)

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "lagrange": self.lagrange.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.lagrange.load_state_dict(state["lagrange"])
