"""Cost weights of the safe-RL baselines, each rule in one place (ASRL's own PID-Lagrangian is
``pid_lagrangian.py``), and the cost window they read.

* ``CostWindow``: J_C, the violation probability of the last N training episodes (OmniSafe's
  logger window of ``EpCost``; in asrl's envs an episode's cost is 0 or 1, so the mean
  episode cost is this probability).
* ``GradientLagrangian``: lambda as a parameter stepped by Adam on ``-lambda (J_C - d)``, then
  clamped to ``[0, upper]`` (OmniSafe's ``Lagrange``; PPO-, DDPG-, TD3-Lagrangian).
* ``OmniSafePID``: OmniSafe's ``PIDLagrangian`` (CPPOPID, the authors' PPOPID).
* ``ipo_penalty``: IPO's log-barrier weight ``kappa / (d - J_C)``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from typing import Any

import torch


class CostWindow:
    """Violation indicators (episode cost > 0) of the last ``size`` training episodes.

    :param size: episodes in the window (the authors' window_lens: 100).
    """

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self.window: deque[float] = deque(maxlen=self.size)

    def extend(self, episode_costs: Iterable[float]) -> None:
        """Add finished episodes (their summed costs), oldest first."""
        self.window.extend(1.0 if c > 0 else 0.0 for c in episode_costs)

    def value(self) -> float | None:
        """J_C, or None while no episode has ended."""
        return sum(self.window) / len(self.window) if self.window else None

    def state_dict(self) -> dict[str, Any]:
        return {"size": self.size, "window": list(self.window)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.window = deque((float(x) for x in state["window"]), maxlen=self.size)


class GradientLagrangian:
    """lambda by gradient ascent on the Lagrangian: an Adam step on ``-lambda (J_C - d)``, then
    ``lambda <- clamp(lambda, 0, upper)``. With Adam the first step moves lambda by exactly
    ``lr`` towards the violated side (Adam's first step is ``lr * sign(grad)``).

    :param cost_limit: d.
    :param init: lambda before the first step (clamped at 0).
    :param lr: Adam learning rate of lambda.
    :param upper: upper bound (None: unbounded, OmniSafe's default).
    """

    def __init__(
        self, cost_limit: float, init: float, lr: float, upper: float | None = None
    ) -> None:
        self.cost_limit = float(cost_limit)
        self.upper = upper
        self.param = torch.nn.Parameter(torch.tensor(max(float(init), 0.0)))
        self.optimizer = torch.optim.Adam([self.param], lr=lr)

    @property
    def lam(self) -> float:
        return float(self.param.item())

    def update(self, j_c: float | None) -> float:
        """One step from J_C (None: no episode yet, lambda kept). Returns the new lambda."""
        if j_c is not None:
            self.optimizer.zero_grad()
            loss = -self.param * (j_c - self.cost_limit)
            loss.backward()
            self.optimizer.step()
            with torch.no_grad():
                self.param.clamp_(0.0, self.upper)
        return self.lam

    def state_dict(self) -> dict[str, Any]:
        return {"lambda": self.param.detach().clone(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        with torch.no_grad():
            self.param.copy_(state["lambda"])
        self.optimizer.load_state_dict(state["optimizer"])


class OmniSafePID:
    """OmniSafe's PID Lagrangian (Stooke et al. as OmniSafe writes it), per update::

        Delta = J_C - d
        I     = max(0, I + K_I Delta)                  (I starts at lagrange_init)
        P     = EMA_p(Delta)                           (EMA weight of the past alpha_p)
        C     = EMA_d(J_C);  D = max(0, C - C from d_delay updates ago)
        lambda = max(0, K_P P + I + K_D D)

    with ``diff_norm`` clipping I and lambda to [0, 1], and ``penalty_max`` capping lambda only
    when neither ``sum_norm`` nor ``diff_norm`` is set. Unlike asrl's ``PIDLagrangian`` the gain
    K_I sits inside the clamped sum and lambda is 0 until the first update.
    """

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        d_delay: int,
        delta_p_ema_alpha: float,
        delta_d_ema_alpha: float,
        sum_norm: bool,
        diff_norm: bool,
        penalty_max: float,
        lagrange_init: float,
        cost_limit: float,
    ) -> None:
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.d_delay = int(d_delay)
        self.alpha_p, self.alpha_d = float(delta_p_ema_alpha), float(delta_d_ema_alpha)
        self.sum_norm, self.diff_norm = bool(sum_norm), bool(diff_norm)
        self.penalty_max = float(penalty_max)
        self.cost_limit = float(cost_limit)
        self.integral = float(lagrange_init)
        self.cost_history: deque[float] = deque([0.0], maxlen=self.d_delay)
        self.delta_p = 0.0
        self.cost_d = 0.0
        self.lam = 0.0
        self.p_term = self.d_term = 0.0

    def update(self, j_c: float | None) -> float:
        """One PID step (None: no episode yet, state kept). Returns lambda."""
        if j_c is None:
            return self.lam
        delta = float(j_c - self.cost_limit)
        self.integral = max(0.0, self.integral + delta * self.ki)
        if self.diff_norm:
            self.integral = max(0.0, min(1.0, self.integral))
        self.delta_p = self.alpha_p * self.delta_p + (1.0 - self.alpha_p) * delta
        self.cost_d = self.alpha_d * self.cost_d + (1.0 - self.alpha_d) * float(j_c)
        derivative = max(0.0, self.cost_d - self.cost_history[0])
        self.p_term, self.d_term = self.kp * self.delta_p, self.kd * derivative
        lam = max(0.0, self.p_term + self.integral + self.d_term)
        if self.diff_norm:
            lam = min(1.0, lam)
        if not (self.diff_norm or self.sum_norm):
            lam = min(lam, self.penalty_max)
        self.lam = lam
        self.cost_history.append(self.cost_d)
        return self.lam

    def state_dict(self) -> dict[str, Any]:
        return {
            "integral": self.integral,
            "cost_history": list(self.cost_history),
            "delta_p": self.delta_p,
            "cost_d": self.cost_d,
            "lam": self.lam,
            "p_term": self.p_term,
            "d_term": self.d_term,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.integral = float(state["integral"])
        self.cost_history = deque((float(c) for c in state["cost_history"]), maxlen=self.d_delay)
        self.delta_p, self.cost_d = float(state["delta_p"]), float(state["cost_d"])
        self.lam = float(state["lam"])
        self.p_term, self.d_term = float(state["p_term"]), float(state["d_term"])


def ipo_penalty(j_c: float, cost_limit: float, kappa: float, penalty_max: float) -> float:
    """IPO's cost weight: ``kappa / (d - J_C + 1e-8)``, or ``penalty_max`` where that is
    negative (J_C above d) or larger than ``penalty_max`` (J_C at or just below d)."""
    penalty = kappa / (cost_limit - j_c + 1e-8)
    if penalty < 0 or penalty > penalty_max:
        penalty = penalty_max
    return penalty


__all__ = ["CostWindow", "GradientLagrangian", "OmniSafePID", "ipo_penalty"]
