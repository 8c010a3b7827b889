"""CPPO-PID (OmniSafe CPPOPID; the authors' PPOPID, their ASRL learner): PPO with OmniSafe's
PID-Lagrangian multiplier (``multipliers.OmniSafePID``), stepped before each policy update,
and the advantage ``(A_R - lambda A_C) / (1 + lambda)``.

This is OmniSafe's form of the rule, not asrl's ``PIDLagrangian`` (ASRL's): the integral gain
sits inside the clamped sum, lambda starts at 0 with I = 0.001, the derivative compares EMAs
10 updates apart, and with ``sum_norm`` lambda is not capped.
"""

from __future__ import annotations

from typing import Any, ClassVar

from asrl_cli.rl.algorithms import register
from asrl_cli.rl.algorithms.base import TrainContext
from asrl_cli.rl.algorithms.omnisafe_ppo import PPOBaseline
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.multipliers import OmniSafePID


@register
class CppoPid(PPOBaseline):
    name: ClassVar[str] = "cppo_pid"

    def __init__(self, config: TrainConfig, context: TrainContext) -> None:
        super().__init__(config, context)
        a = config.algorithm
        self.pid = OmniSafePID(
            a.pid_kp, a.pid_ki, a.pid_kd, a.pid_d_delay, a.pid_delta_p_ema_alpha,
            a.pid_delta_d_ema_alpha, a.sum_norm, a.diff_norm, a.penalty_max, a.lagrange_init,
            config.cost_limit,
        )  # fmt: skip

    def cost_weight(self, j_c: float | None) -> float:
        return self.pid.update(j_c)

    def extra_row(self) -> dict[str, float]:
        return {"pid_p": self.pid.p_term, "pid_i": self.pid.integral, "pid_d": self.pid.d_term}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "pid": self.pid.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.pid.load_state_dict(state["pid"])
