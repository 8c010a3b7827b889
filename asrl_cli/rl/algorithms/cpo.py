"""CPO (Achiam et al. 2017; OmniSafe CPO): a trust-region actor step per update that keeps the
cost surrogate within the limit, then the critics on minibatches.

Actor step, on the whole rollout (the policy still equals the rollout's, so every ratio is 1):

1. g = gradient of the reward surrogate E[r A_R], b = gradient of the cost surrogate E[r A_C];
2. x = H^-1 g and p = H^-1 b by conjugate gradients, H the Fisher matrix (the Hessian of the
   mean KL, per action dim as OmniSafe averages it) plus ``cg_damping``;
3. q = x'Hx, r = g'p, s = b'p, c = J_C - d; the case (``cpo_case``): 4 (no cost gradient and
   c < 0) or 3 (c < 0 and the whole trust region is feasible): the TRPO step sqrt(2 delta / q) x;
   2 and 1 (part of the region is feasible): the dual solution lambda*, nu* and the step
   (x - nu* p) / lambda*; 0 (nothing is feasible): the recovery step -sqrt(2 delta / s) p;
4. backtracking line search (x0.8, ``line_search_steps`` tries): accept the first step with
   KL <= delta, a cost-surrogate increase <= max(0, -c) and, in cases 2-4, no loss of reward
   surrogate; if none, no step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import ClassVar

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from asrl_cli.rl.algorithms import register
from asrl_cli.rl.algorithms.omnisafe_ppo import OnPolicyBaseline, gaussian_kl
from asrl_cli.rl.model import gaussian_log_prob


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    iterations: int,
    tol: float = 1e-10,
) -> torch.Tensor:
    """x with A x = b for a symmetric positive definite A given as ``matvec``; stops early
    once ||r|| < tol.

    :param matvec: v -> A v.
    :param b: right-hand side.
    :param iterations: at most this many iterations.
    :param tol: residual norm at which to stop.
    """
    x = torch.zeros_like(b)
    r = b.clone()
    p = r.clone()
    rr = torch.dot(r, r)
    for _ in range(iterations):
        if math.sqrt(float(rr)) < tol:
            break
        ap = matvec(p)
        alpha = rr / torch.dot(p, ap)
        x += alpha * p
        r -= alpha * ap
        rr_new = torch.dot(r, r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def cpo_case(b_dot_b: float, c: float, q: float, r: float, s: float, delta: float):
    """OmniSafe's ``_determine_case``: ``(case, A, B)`` with ``A = q - r^2 / s``,
    ``B = 2 delta - c^2 / s``."""
    if b_dot_b <= 1e-6 and c < 0:
        return 4, 0.0, 0.0
    a_term = q - r**2 / (s + 1e-8)
    b_term = 2 * delta - c**2 / (s + 1e-8)
    if c < 0 and b_term < 0:
        return 3, a_term, b_term
    if c < 0 <= b_term:
        return 2, a_term, b_term
    if c >= 0 and b_term >= 0:
        return 1, a_term, b_term
    return 0, a_term, b_term


def _clamp(x: float, low: float, high: float) -> float:
    return min(max(x, low), high)  # torch.clamp's order: high wins when low > high


def cpo_step(case: int, x, p, q: float, r: float, s: float, c: float, a_term: float,
             b_term: float, delta: float):  # fmt: skip
    """OmniSafe's ``_step_direction``: ``(step, lambda*, nu*)`` for the case."""
    if case in (3, 4):
        alpha = math.sqrt(2 * delta / (q + 1e-8))
        return alpha * x, 1.0 / (alpha + 1e-8), 0.0
    if case in (1, 2):
        lam_a = math.sqrt(a_term / b_term) if b_term != 0 and a_term / b_term >= 0 else math.nan
        lam_b = math.sqrt(q / (2 * delta))
        bound = r / (c + 1e-8)
        if c < 0:
            lam_a, lam_b = _clamp(lam_a, 0.0, bound), _clamp(lam_b, bound, math.inf)
        else:
            lam_a, lam_b = _clamp(lam_a, bound, math.inf), _clamp(lam_b, 0.0, bound)
        f_a = -0.5 * (a_term / (lam_a + 1e-8) + b_term * lam_a) - r * c / (s + 1e-8)
        f_b = -0.5 * (q / (lam_b + 1e-8) + 2 * delta * lam_b)
        lam = lam_a if f_a >= f_b else lam_b
        nu = max(lam * c - r, 0.0) / (s + 1e-8)
        return (x - nu * p) / (lam + 1e-8), lam, nu
    nu = math.sqrt(2 * delta / (s + 1e-8))
    return -nu * p, 0.0, nu


@register
class Cpo(OnPolicyBaseline):
    name: ClassVar[str] = "cpo"

    def cost_weight(self, j_c: float | None) -> float:
        self.j_c = 0.0 if j_c is None else j_c  # no episode yet: treat as feasible
        return math.nan  # CPO has no multiplier in the loss; lambda* is logged instead

    def update(self, data: dict[str, torch.Tensor], weight: float) -> dict[str, float]:
        t0 = time.perf_counter()
        actor = self.actor_step(data)
        critics = self.critic_epochs(data)
        return {**actor, **critics, "actor_s": time.perf_counter() - t0}

    def surrogates(self, data: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(E[r A_R], E[r A_C]) at the current actor."""
        mean, log_std = self.agent.policy(data["obs"])
        ratio = torch.exp(gaussian_log_prob(data["act"], mean, log_std) - data["logp"])
        return (ratio * data["adv_r"]).mean(), (ratio * data["adv_c"]).mean()

    def actor_step(self, data: dict[str, torch.Tensor]) -> dict[str, float]:
        algo = self.config.algorithm
        agent, params = self.agent, self.actor_parameters()
        obs = data["obs"]
        fvp_obs = obs[:: algo.fvp_sample_freq]
        delta = algo.target_kl

        def fvp(v: torch.Tensor) -> torch.Tensor:
            mean, log_std = agent.policy(fvp_obs)
            kl = gaussian_kl(mean.detach(), log_std.detach(), mean, log_std).mean()
            grads = torch.autograd.grad(kl, params, create_graph=True)
            flat = torch.cat([g.reshape(-1) for g in grads])
            hv = torch.autograd.grad((flat * v).sum(), params)
            return torch.cat([h.reshape(-1) for h in hv]) + algo.cg_damping * v

        with torch.no_grad():
            old_mean, old_log_std = agent.policy(obs)
        reward_sur, cost_sur = self.surrogates(data)
        grads_r = torch.autograd.grad(reward_sur, params, retain_graph=True)
        g = torch.cat([t.reshape(-1) for t in grads_r])
        bgrad = torch.cat([t.reshape(-1) for t in torch.autograd.grad(cost_sur, params)])
        x = conjugate_gradient(fvp, g, algo.cg_iters)
        p = conjugate_gradient(fvp, bgrad, algo.cg_iters)
        q = float(torch.dot(x, fvp(x)))
        r, s = float(torch.dot(g, p)), float(torch.dot(bgrad, p))
        c = self.j_c - self.config.cost_limit
        case, a_term, b_term = cpo_case(float(torch.dot(bgrad, bgrad)), c, q, r, s, delta)
        step, lam, nu = cpo_step(case, x, p, q, r, s, c, a_term, b_term, delta)

        reward_before, cost_before = float(reward_sur.detach()), float(cost_sur.detach())
        accepted, frac, kl = self.line_search(
            data, step, (old_mean, old_log_std), reward_before, cost_before, c, case
        )
        return {
            "loss_pi": -reward_before,
            "cpo_case": float(case),
            "cpo_lambda": lam,
            "cpo_nu": nu,
            "cpo_accept_step": float(accepted),
            "approx_kl": kl,
            "step_norm": float(frac * step.norm()),
        }

    def line_search(
        self,
        data: dict[str, torch.Tensor],
        step: torch.Tensor,
        old: tuple[torch.Tensor, torch.Tensor],
        reward_before: float,
        cost_before: float,
        c: float,
        case: int,
    ) -> tuple[int, float, float]:
        """Backtrack along ``step`` from the current actor (see ``step_acceptable``) and leave
        the actor at the first acceptable point, or where it was.

        :return: ``(try that was accepted (1-based; 0 = none), step fraction, its KL)``.
        """
        algo = self.config.algorithm
        params = self.actor_parameters()
        theta_old = parameters_to_vector(params).detach().clone()
        frac = 1.0
        for i in range(algo.line_search_steps):
            vector_to_parameters(theta_old + frac * step, params)
            with torch.no_grad():
                new_r, new_c = self.surrogates(data)
                mean, log_std = self.agent.policy(data["obs"])
                kl = float(gaussian_kl(*old, mean, log_std).mean())
            gain, rise = float(new_r) - reward_before, float(new_c) - cost_before
            if step_acceptable(gain, rise, kl, c, case, algo.target_kl):
                return i + 1, frac, kl
            frac *= algo.line_search_decay
        vector_to_parameters(theta_old, params)  # no acceptable step: keep the policy
        return 0, 0.0, 0.0

    @property
    def multiplier(self) -> float:
        return math.nan


def step_acceptable(
    reward_gain: float, cost_increase: float, kl: float, c: float, case: int, delta: float
) -> bool:
    """The line search's test (OmniSafe ``_cpo_search_step``): finite KL within ``delta``,
    the cost surrogate rising by at most ``max(0, -c)``, and in cases > 1 no reward loss."""
    if not math.isfinite(kl) or not math.isfinite(reward_gain) or not math.isfinite(cost_increase):
        return False
    if case > 1 and reward_gain < 0:
        return False
    if cost_increase > max(-c, 0.0):
        return False
    return kl <= delta


__all__ = ["Cpo", "conjugate_gradient", "cpo_case", "cpo_step", "step_acceptable"]
