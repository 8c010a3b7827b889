"""IPO (Liu et al., OmniSafe IPO): the log barrier of the constraint as an adaptive penalty.

The cost weight of an update is ``kappa / (d - J_C)`` (``multipliers.ipo_penalty``), replaced
by ``penalty_max`` when J_C is at or above the limit; the PPO update uses
``(A_R - p A_C) / (1 + p)``. With d = 0.25, kappa = 0.01 and penalty_max = 1 the weight is
0.04 at J_C = 0, 0.2 at J_C = 0.2 and 1 from J_C = 0.24 on: the cost never weighs more than the
reward. OmniSafe's IPO trains on standardised rewards and costs (on by default here too).
"""

from __future__ import annotations

import math
from typing import ClassVar

from asrl_cli.rl.algorithms import register
from asrl_cli.rl.algorithms.omnisafe_ppo import PPOBaseline
from asrl_cli.rl.multipliers import ipo_penalty


@register
class Ipo(PPOBaseline):
    name: ClassVar[str] = "ipo"

    def cost_weight(self, j_c: float | None) -> float:
        algo = self.config.algorithm
        if j_c is None:  # no episode has ended yet: OmniSafe's logger would give NaN
            return 0.0 if math.isnan(self.weight) else self.weight
        return ipo_penalty(j_c, self.config.cost_limit, algo.kappa, algo.penalty_max)
