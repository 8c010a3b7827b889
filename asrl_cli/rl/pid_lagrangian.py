"""The PID-Lagrangian multiplier update (Stooke, Achiam, Abbeel 2020), the one place it lives.

The paper (eq. ``pid_lagrangian``) writes, at update ``k`` with cost limit ``d``::

    Delta_k = J_C,k - d
    I_k     = (I_{k-1} + Delta_k)_+
    delta_k = J_C,k - J_C,k-1
    lambda_k = (K_P Delta_k + K_I I_k + K_D delta_k)_+

with the paper's table adding an EMA (alpha = 0.95), a derivative delay (1) and lambda_max
(100). Exactly what is smoothed here (as in Stooke et al., Algorithm 2):

* ``J_C,k`` is the per-episode violation probability: the fraction of the episodes that
  *ended during the rollout* whose summed cost is > 0 (cost is 0/1 per step).
* proportional term: ``K_P * EMA(Delta)`` -- the EMA of the raw error.
* integral term: ``K_I * I_k`` with ``I_k = (I_{k-1} + Delta_k)_+`` on the *raw* error (no
  smoothing, gain applied once; the authors' crpo applied K_I twice, reference notes 8.11).
* derivative term: ``K_D * (EMA(J_C)_k - EMA(J_C)_{k-delay})_+`` -- the positive part of the
  change of the EMA-smoothed cost over ``delay`` updates (only rising cost is penalised).
* ``lambda_k = clip(P + I + D, 0, lambda_max)``.

EMA convention: ``ema <- alpha * ema + (1 - alpha) * x`` (alpha is the weight of the past).

Initialisation: lambda must *start* at ``lagrange_init``.

* The integral starts at ``I_0 = lagrange_init / K_I``, so ``K_I * I_0 = lagrange_init``: a run
  that sits exactly on the limit keeps ``lambda = lagrange_init`` (the integral is the PID's
  memory of the multiplier). With ``K_I = 0`` there is no such memory: lambda is
  ``lagrange_init`` until the first update and then ``P + D``.
* Both EMAs start at 0 and the derivative history holds ``delay`` zeros (``EMA(J_C)_0 = 0``).
  The P term therefore ramps in over about ``1 / (1 - alpha)`` updates instead of jumping by
  ``K_P * Delta_1`` (with K_P = 10, a first rollout without any cost would otherwise throw
  lambda from 1 straight to 0). The first derivative is ``(1 - alpha) J_C,1``, i.e.
  ``K_D (1 - alpha) J_C,1 <= 0.005`` with the paper's values.

Rollouts in which no episode ended give no measurement of ``J_C``: the update is skipped and the
whole state (lambda, integral, EMAs, derivative history) is left unchanged. This avoids the
authors' division by zero (reference notes 8.11) without inventing a cost value.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from asrl_cli.rl.config import TrainConfig


@dataclass
class PIDLagrangianState:
    """Serialisable state of the PID multiplier (plain floats and lists; see ``to_dict``)."""

    lam: float
    """Current multiplier lambda_k (used by the next policy update)."""
    integral: float
    """I_k, the clamped running sum of raw errors (starts at lagrange_init / K_I)."""
    ema_delta: float = 0.0
    """EMA of Delta = J_C - d (starts at 0)."""
    ema_cost: float = 0.0
    """EMA of J_C (starts at 0)."""
    cost_history: list[float] = field(default_factory=lambda: [0.0])
    """The last ``delay`` values of ema_cost before the current one (oldest first)."""
    last_cost: float | None = None
    """J_C of the last measured rollout."""
    p_term: float = 0.0
    """K_P * EMA(Delta) of the last update."""
    i_term: float = 0.0
    """K_I * I of the last update."""
    d_term: float = 0.0
    """K_D * (derivative)_+ of the last update."""
    measured_updates: int = 0
    """Updates with at least one finished episode."""
    skipped_updates: int = 0
    """Updates without any finished episode (lambda kept)."""

    def to_dict(self) -> dict[str, Any]:
        """Plain Python types, for ``resume.pt`` and logs."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PIDLagrangianState:
        """Inverse of ``to_dict``."""
        data = dict(data)
        data["cost_history"] = [float(c) for c in data.get("cost_history", [])]
        return cls(**data)


def violation_probability(episode_costs: Sequence[float]) -> float | None:
    """Fraction of episodes whose summed cost is positive; None if there are no episodes.

    :param episode_costs: summed cost of every episode that ended in the rollout.
    """
    if len(episode_costs) == 0:
        return None
    return sum(1.0 for c in episode_costs if c > 0.0) / len(episode_costs)


class PIDLagrangian:
    """PID controller of the Lagrange multiplier (see the module docstring for the rule).

    :param kp: proportional gain K_P.
    :param ki: integral gain K_I.
    :param kd: derivative gain K_D.
    :param cost_limit: d, the admissible per-episode violation probability.
    :param lagrange_init: lambda before the first update.
    :param lagrange_max: upper clip of lambda.
    :param ema_alpha: EMA weight of the past for the P and D inputs.
    :param delay: derivative delay in updates (>= 1).
    """

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        cost_limit: float,
        lagrange_init: float = 1.0,
        lagrange_max: float = 100.0,
        ema_alpha: float = 0.95,
        delay: int = 1,
    ) -> None:
        if delay < 1:
            raise ValueError(f"PID derivative delay must be >= 1, got {delay}")
        if not 0.0 <= ema_alpha < 1.0:
            raise ValueError(f"PID ema_alpha must be in [0, 1), got {ema_alpha}")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.cost_limit = float(cost_limit)
        self.lagrange_max = float(lagrange_max)
        self.ema_alpha = float(ema_alpha)
        self.delay = int(delay)
        integral0 = lagrange_init / self.ki if self.ki > 0 else 0.0
        self.state = PIDLagrangianState(
            lam=float(lagrange_init),
            integral=integral0,
            cost_history=[0.0] * self.delay,
            i_term=self.ki * integral0,
        )

    @classmethod
    def from_config(cls, config: TrainConfig) -> PIDLagrangian:
        """The controller with the gains, limit and bounds of an ASRL ``TrainConfig``."""
        algo = config.algorithm
        return cls(
            kp=algo.pid_kp,
            ki=algo.pid_ki,
            kd=algo.pid_kd,
            cost_limit=config.cost_limit,
            lagrange_init=algo.lagrange_init,
            lagrange_max=algo.lagrange_max,
            ema_alpha=algo.pid_ema_alpha,
            delay=algo.pid_delay,
        )

    @property
    def lam(self) -> float:
        """The current multiplier."""
        return self.state.lam

    def update(self, episode_costs: Sequence[float]) -> float:
        """One PID step from the episodes that ended in the last rollout.

        :param episode_costs: summed cost of each finished episode (empty: lambda unchanged).
        :return: the new lambda.
        """
        j_c = violation_probability(episode_costs)
        s = self.state
        if j_c is None:
            s.skipped_updates += 1
            return s.lam

        a = self.ema_alpha
        delta = j_c - self.cost_limit  # Delta_k (raw error)
        s.integral = max(0.0, s.integral + delta)  # I_k = (I_{k-1} + Delta_k)_+
        s.ema_delta = a * s.ema_delta + (1.0 - a) * delta
        s.ema_cost = a * s.ema_cost + (1.0 - a) * j_c
        derivative = s.ema_cost - s.cost_history[0]  # EMA(J_C)_k - EMA(J_C)_{k-delay}
        s.cost_history = (s.cost_history + [s.ema_cost])[-self.delay :]

        s.p_term = self.kp * s.ema_delta
        s.i_term = self.ki * s.integral
        s.d_term = self.kd * max(0.0, derivative)
        s.lam = min(max(0.0, s.p_term + s.i_term + s.d_term), self.lagrange_max)
        s.last_cost = j_c
        s.measured_updates += 1
        return s.lam

    def state_dict(self) -> dict[str, Any]:
        """State for ``resume.pt`` (plain types)."""
        return self.state.to_dict()

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """Restore a state produced by ``state_dict``."""
        self.state = PIDLagrangianState.from_dict(data)
