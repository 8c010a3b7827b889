"""The CBF-QP safety filter: one osqp problem per compiled scenario, updated in place.

    minimise    (u - u_nom)' W (u - u_nom) + rho * sum(s) [+ p * sum((g - g_nom)^2)  OD-CBF]
    subject to  grad_r u + s_r >= (1 - gamma_r) h_r - (h_next_r(u_nom) - grad_r u_nom)   per row r
                u_lo <= u <= u_hi,  s >= 0  [, gamma_lo <= g <= gamma_hi]

Rows are the barrier constraints linearised in u at u_nom (exact when h(f(x, u)) is affine in
u). The sparsity pattern is fixed at set-up for the largest neighbour count; unused rows are
switched off by opening their bounds, so every step is an `update` + warm-started `solve`.
With OD-CBF (Zeng et al. 2021) each gamma group gets a decision variable g in the gamma range,
and the row becomes grad_r u + h_r g + s_r >= h_r - (h_next_r - grad_r u_nom): linear in (u, g)
because h_r is known. The QP variable is d = sigma (g - g_nom) with sigma = sqrt(max(p, 1)),
so p (g - g_nom)^2 has unit curvature in d whatever the penalty: a large p otherwise leaves
ADMM badly conditioned and stopping at visibly suboptimal points.

With a non-linear class-K form (`safety.class_k.form`) a row reads h_next_r >= h_r - alpha(h_r)
instead: the rows' right-hand sides come from `RowDecay`, and for OD-CBF the gamma column holds
d alpha / d gamma (linear in gamma by the form's check), so the row stays linear in (u, g).
Linear forms alone keep the (1 - gamma) h arithmetic above unchanged.

State bounds (the model's bounded, actuated states, see model/barriers.py) enter in one of
two forms. Where each is affine in a single input they are that step's input bounds
(`solve_sqp(box=...)`): the QP keeps its size. Otherwise they are rows after the barrier
rows, with h = 0, so they read h_next >= 0 at any gamma and under any class-K form (RowDecay
gives them alpha = 0). Results report the barrier rows in h / slack / active and the state
bounds' violation apart (bound_slack).

Slacks only buy what no input can do: a problem is first solved with every slack held at 0
(enumeration for 1-2 inputs and fixed gamma, else osqp), and only if that fails with the
slacks priced at rho. Measured on the racing QP (OD-CBF at gamma 0.5, 20 seeded races, the
built-in controller): one soft solve, collisions 0.75 and 18 % of steps infeasible; hard
first alone, 0.40 and 7 %; hard first with osqp's inputs scaled to their ranges
(set_input_bounds) and a cold restart after a failed hard run, 0.15 and 1.5 % (S-CBF on the
same seeds: 0.25 and 0.6 %).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import osqp
import scipy.sparse as sp

from asrl_cli.model.native import NativeFunction
from asrl_cli.safety.classk import RowDecay, row_decay
from asrl_cli.safety.small_qp import build_projection
from asrl_cli.safety.sqp_stage import SQP_TOL, SqpStage

SOLVED = {osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE}
OSQP_INFTY = 1e30  # osqp's infinity: bounds beyond it are treated as absent
NOMINAL_SAFE = "nominal safe"  # status when the nominal input met every row: no QP was solved
FILTER_OFF = "filter off"  # agents.ego.safety.filter: false, the nominal input applied as it is
EXACT = "solved exact"  # status of a feasible QP solved by exact enumeration (1-2 inputs)
# The enumeration costs O(rows^3): measured 5.8 us at 4 rows, 12 us at 6, 26 us at 10, 64 us at
# 12 (`benchmarks/bench_small_qp.py`). It is used up to 12 rows (10 opponents and 2 walls) even
# where osqp would be as fast: osqp's infeasibility test fires on some feasible racing QPs, which
# then get slacks. Built-in racing controller at gamma 0.5, 30 seeded races: with osqp alone
# (hard first, see the module docstring) 9 collisions and 158 infeasible steps, with the exact
# path 9 and 127. (With osqp's single soft solve it was 26 collisions.)
EXACT_MAX_ROWS = 12


class InfeasibleSafetyError(RuntimeError):
    """Raised under `infeasible.policy: raise` when the barrier constraints cannot all hold."""


@dataclass
class FilterResult:
    u: np.ndarray  # the input applied
    u_qp: np.ndarray  # the QP solution (equal to u unless a fallback was used)
    slack: np.ndarray  # per barrier row, 0 where off
    gamma: np.ndarray  # gamma used per group (the OD-CBF optimum for optimal_decay)
    status: str
    iterations: int
    solve_us: float
    infeasible: bool  # some slack was needed, or the solver failed
    fallback: bool  # the fallback input was applied
    h: np.ndarray  # barrier value per barrier row (0 where off)
    active: np.ndarray  # barrier rows in use
    # the state bounds' violation: per state-bound row, or per input where they are folded
    # into the input box (solve_sqp box=...); None where the filter has none
    bound_slack: np.ndarray | None = None


@lru_cache(maxsize=32)
def _exact_projection(n_inputs: int, n_rows: int) -> NativeFunction:
    """One compiled projection per problem size in a process (filters share it)."""
    return NativeFunction(build_projection(n_inputs, n_rows))


class _LazyProjection:
    """The projection, compiled at its first call. With an SQP stage attached (which has
    its own copy) it is only called where an SQP iteration follows an osqp solve, so a racing
    env mostly never builds it: at 12 rows gcc takes ~17 s over it."""

    def __init__(self, n_inputs: int, n_rows: int):
        self.size = (n_inputs, n_rows)

    def batch(self, *inputs, out=None):
        return _exact_projection(*self.size).batch(*inputs, out=out)


@dataclass
class SolveLog:
    """The ego filter's QP solve times, for benchmarks; calls that needed no QP (the nominal
    input was already safe) are only counted, so the times describe real solves."""

    solve_us: list[float] = field(default_factory=list)
    skipped: int = 0

    def record(self, res: FilterResult) -> None:
        if res.status in (NOMINAL_SAFE, FILTER_OFF):
            self.skipped += 1
        else:
            self.solve_us.append(res.solve_us)

    def clear(self) -> None:
        self.solve_us.clear()
        self.skipped = 0


class SafetyFilter:
    """A CBF-QP over `n_inputs` inputs with up to `n_rows` rows in `row_group` groups, the last
    `bound_rows` of them state-bound rows (h = 0: gamma does not enter them)."""

    def __init__(
        self,
        n_inputs: int,
        row_group: np.ndarray,
        n_groups: int,
        *,
        mode: str,
        gamma_range: tuple[float, float],
        decay_penalty: float,
        slack_penalty: float,
        policy: str,
        input_weights: np.ndarray | None = None,
        eps_abs: float = 1e-5,
        eps_rel: float = 1e-5,
        max_iter: int = 4000,
        rho: float = 1.0,
        polish: bool = True,
        decay: RowDecay | None = None,
        bound_rows: int = 0,
    ):
        self.nu, self.nr, self.ng = n_inputs, len(row_group), n_groups
        self.decay = decay  # non-linear class-K forms (None: every row's is gamma * h)
        self.n_barrier = self.nr - bound_rows  # rows [n_barrier, nr) are state-bound rows
        self.row_group = np.asarray(row_group, dtype=int)
        self.mode, self.policy = mode, policy
        self.gamma_range = gamma_range
        self.decay_penalty, self.slack_penalty = decay_penalty, slack_penalty
        self.w = np.ones(n_inputs) if input_weights is None else np.asarray(input_weights, float)
        self.n_gvars = n_groups if mode == "optimal_decay" else 0
        # A violation below the solver's own accuracy is not an infeasibility.
        self.slack_tol = 10 * max(eps_abs, eps_rel)
        self.rho = rho
        self._setup(eps_abs, eps_rel, max_iter, rho, polish)
        # With one or two inputs and gamma fixed per row, a feasible QP's optimum is found
        # exactly by enumerating active sets (small_qp, compiled C, ~2 us): osqp (with the L1
        # slacks and its diagnostics) then only runs when no input meets every row, or for
        # OD-CBF, whose gamma variables make the problem larger.
        self._exact = None
        if self.n_gvars == 0 and n_inputs in (1, 2) and self.nr <= EXACT_MAX_ROWS:
            self._exact = _LazyProjection(n_inputs, self.nr)
            self._sqrt_w = np.sqrt(self.w)
            # Its inputs live in buffers filled in place: the compiled call then skips
            # re-binding them (u0, G, b, used, lo, hi).
            nu, nr = n_inputs, self.nr
            self._ex_in = [np.zeros(nu), np.zeros(nr * nu), np.zeros(nr), np.zeros(nr)]
            self._ex_in += [np.zeros(nu), np.zeros(nu)]
            self._ex_out = [np.zeros((1, nu)), np.zeros((1, 1))]
        self.stage: SqpStage | None = None  # see attach_stage

    # -- layout: z = [u (nu), g (n_gvars), s (nr)]; rows = [barrier (nr), u box (nu), g box, s >= 0]
    def _setup(self, eps_abs: float, eps_rel: float, max_iter: int, rho: float, polish: bool):
        nu, ng, nr = self.nu, self.n_gvars, self.nr
        nz = nu + ng + nr
        self.sigma = float(np.sqrt(max(self.decay_penalty, 1.0)))
        d_curv = 2 * self.decay_penalty / self.sigma**2
        p_diag = np.concatenate([2 * self.w, np.full(ng, d_curv), np.zeros(nr)])
        # P's structure is its nonzero diagonal; the inputs' entries follow the input scaling.
        diag = np.flatnonzero(p_diag)
        p_matrix = sp.csc_matrix((p_diag[diag], (diag, diag)), shape=(nz, nz))
        self._p_values = p_matrix.data.copy()  # the first nu belong to the inputs (w > 0)
        self._scale = np.ones(nu)  # osqp's input variables are u / scale (set_input_bounds)
        # Barrier rows: dense in u, one entry for the row's gamma variable, one for its slack.
        rows, cols = [], []
        for r in range(nr):
            rows += [r] * nu + ([r] if ng else []) + [r]
            cols += list(range(nu)) + ([nu + self.row_group[r]] if ng else []) + [nu + ng + r]
        base = nr
        for i in range(nz):  # box rows on every variable
            rows.append(base + i)
            cols.append(i)
        self.n_con = nr + nz
        self._zero_x, self._zero_y = np.zeros(nz), np.zeros(self.n_con)  # a cold start
        # Build with markers 1..T so the CSC data array tells which triplet each entry is:
        # values listed in triplet order are then scattered with one fancy index per update.
        marker = np.arange(1, len(rows) + 1, dtype=float)
        a = sp.csc_matrix((marker, (rows, cols)), shape=(self.n_con, nz))
        self._csc_to_triplet = a.data.astype(int) - 1
        self._triplet_values = np.ones(len(rows))
        a.data = np.ones_like(a.data)
        # Bounds are kept within osqp's infinity, so they go to osqp without clamping.
        self._lower = np.full(nr + nz, -OSQP_INFTY)
        self._upper = np.full(self.n_con, OSQP_INFTY)
        self._lower[nr + nu + ng :] = 0.0  # slacks (the OD-CBF d bounds are set per solve)
        q = np.concatenate([np.zeros(nu + ng), np.full(nr, self.slack_penalty)])
        self._q = q
        per_row = nu + (1 if ng else 0) + 1
        self._barrier_block = self._triplet_values[: nr * per_row].reshape(nr, per_row)
        self._u_lo, self._u_hi = np.full(nu, -np.inf), np.full(nu, np.inf)
        self._episode_box = (self._u_lo.copy(), self._u_hi.copy())  # set_input_bounds
        # What a fresh workspace is set up from (solves overwrite q, l and u in place, and q
        # enters osqp's cost scaling, so the set-up uses these pristine copies).
        self._p_structure, self._a_structure = p_matrix, a
        self._setup_vectors = (q.copy(), self._lower.copy(), self._upper.copy())
        self._settings = dict(
            verbose=False,
            warm_starting=True,
            polishing=polish,
            rho=rho,
            eps_abs=eps_abs,
            eps_rel=eps_rel,
            max_iter=max_iter,
        )
        self._new_solver()

    def _new_solver(self) -> None:
        """A fresh osqp workspace from the current matrices, bounds and input scaling.

        An osqp workspace is not a pure function of its data: every `update_data_*` unscales
        with the previous factors and scales again, so P and the scaling carry the last bits of
        every QP solved before. Re-setting it up at each reset makes an episode a function of
        (scenario, controller, seed) alone, however many episodes ran in this env before it
        (set-up of this small QP: ~0.1 ms, once per episode)."""
        p_matrix = self._p_structure.copy()
        p_matrix.data = self._p_values.copy()
        self.solver = osqp.OSQP()
        q, lower, upper = (v.copy() for v in self._setup_vectors)
        self.solver.setup(p_matrix, q, self._a_structure, lower, upper, **self._settings)
        # osqp's compiled solver object (a private attribute: osqp is pinned in
        # requirements.lock, and the public wrapper is used where it is absent).
        self._core = getattr(self.solver, "_solver", None)

    @classmethod
    def for_barriers(
        cls,
        safety,
        n_inputs: int,
        barriers,
        rows_per_barrier,
        groups,
        *,
        bound_rows: int = 0,
        forms=None,
    ):
        """The filter of a scenario's `safety:` block: one row block per barrier (its rows,
        e.g. one per possible neighbour), each row in its barrier's gamma group, whose class-K
        form is `forms[group]` (a compiled scenario's `forms`; omitted: linear), then
        `bound_rows` state-bound rows (in group 0: gamma does not enter them)."""
        row_group = np.concatenate(
            [
                np.full(r, groups.index(b.group))
                for r, b in zip(rows_per_barrier, barriers, strict=True)
            ]
            + [np.zeros(bound_rows, dtype=int)]
        )
        ck, inf, solver = safety.class_k, safety.infeasible, safety.solver
        weights = None if safety.input_weights is None else np.array(safety.input_weights)
        return cls(
            n_inputs,
            row_group,
            len(groups),
            mode=ck.gamma,
            gamma_range=tuple(ck.range),
            decay_penalty=ck.decay_penalty,
            slack_penalty=inf.slack_penalty,
            policy=inf.policy,
            input_weights=weights,
            eps_abs=solver.eps_abs,
            eps_rel=solver.eps_rel,
            max_iter=solver.max_iter,
            rho=solver.rho,
            polish=solver.polish,
            decay=row_decay(forms or {}, groups, row_group, bound_rows),
            bound_rows=bound_rows,
        )

    def reset(self) -> None:
        """Start the episode on a fresh osqp workspace (see _new_solver): no warm start, rho or
        scaling carried over from earlier episodes."""
        self._new_solver()

    def set_input_bounds(self, u_lo: np.ndarray, u_hi: np.ndarray) -> None:
        """Input bounds may differ per episode (sampled params); set them at reset.

        osqp solves for u / scale, scale the half-range of each bounded input, so that inputs
        as unlike as a racing car's (a in +-9.51 m/s^2, beta in +-0.22 rad) are alike to ADMM:
        its own scaling is computed once at set-up, from placeholder values."""
        s = slice(self.nr, self.nr + self.nu)
        self._lower[s] = np.maximum(u_lo, -OSQP_INFTY)
        self._upper[s] = np.minimum(u_hi, OSQP_INFTY)
        self._u_lo, self._u_hi = self._lower[s].copy(), self._upper[s].copy()
        self._episode_box = (self._u_lo.copy(), self._u_hi.copy())
        half = 0.5 * (self._u_hi - self._u_lo)
        self._scale = np.where((half > 1e-9) & (half < 1e9), half, 1.0)
        self._lower[s] = self._u_lo / self._scale
        self._upper[s] = self._u_hi / self._scale
        self._p_values[: self.nu] = 2 * self.w * self._scale**2
        self.solver.update(l=self._lower, u=self._upper, Px=self._p_values)
        if self.stage is not None:
            self.stage.lo[:], self.stage.hi[:] = self._u_lo, self._u_hi

    def attach_stage(self, rows) -> None:
        """Run solve_sqp's exact iterations as compiled stages of these rows (a
        `build_rows_function` casadi Function); the caller then binds the rows' inputs with
        `stage.bind`. Only where the exact path applies (1-2 inputs, fixed or adaptive gamma)
        and every class-K form is linear (the stage's rows are (1 - gamma) h)."""
        if self._exact is None or self.decay is not None:
            return
        self.stage = SqpStage(rows, self.nu, self.nr, self.w)
        self.stage.lo[:], self.stage.hi[:] = self._u_lo, self._u_hi

    def solve(
        self,
        u_nom: np.ndarray,
        h: np.ndarray,
        h_next: np.ndarray,
        grad: np.ndarray,
        active: np.ndarray,
        gamma: np.ndarray,
        fallback: Callable[[], np.ndarray] | None = None,
        u_lin: np.ndarray | None = None,
        exact_infeasible: bool = False,
    ) -> FilterResult:
        """Project u_nom. Rows r with active[r] False are ignored (their data must be finite,
        e.g. zero). `gamma` is per group: the fixed or adaptive value, or the nominal value for
        OD-CBF. `fallback` gives the brake input, evaluated only when it is needed. The rows
        (h_next, grad) are a linearisation at `u_lin` (default: u_nom clipped to the bounds).
        `exact_infeasible`: the exact path already found that no input meets the rows."""
        nu, nr, ng = self.nu, self.nr, self.n_gvars
        u_lo, u_hi = self._u_lo, self._u_hi
        u_nom = np.asarray(u_nom, dtype=float)
        u_ref = np.minimum(np.maximum(u_nom if u_lin is None else u_lin, u_lo), u_hi)
        gamma = np.asarray(gamma, dtype=float)
        on = active.astype(float)
        if not np.isfinite(h @ h + h_next @ h_next + grad.ravel() @ grad.ravel() + u_ref @ u_ref):
            # A NaN must never reach osqp (it would corrupt the workspace): treat as a failure.
            return self._failed(u_ref, h, active, gamma, fallback, "non-finite barrier data")
        h = h * on
        grad = grad * on[:, None]
        offset = h_next * on - grad @ u_ref  # h_next(u) ~ offset + grad u around u_ref
        # Rows are scaled to unit gradient norm every step (osqp's own scaling is fixed at
        # set-up): every slack is then a violation in input units, priced by slack_penalty.
        norm = np.sqrt(np.einsum("ri,ri->r", grad, grad))
        np.maximum(norm, 1e-9, out=norm)
        inv = 1.0 / norm
        h_s, offset = h * inv, offset * inv
        # Barrier triplets come first, row by row: [grad (nu), h (OD-CBF only), 1 (slack)].
        g_unit = grad * inv[:, None]
        block = self._barrier_block
        block[:, :nu] = g_unit * self._scale  # columns of osqp's variables u / scale
        lower = self._lower
        lo, hi = self.gamma_range
        if self.decay is None:  # h - alpha(h) = (1 - gamma) h; d alpha / d gamma = h
            kept, slope = (1.0 - gamma[self.row_group]) * h_s, h_s
        else:
            if ng:  # the form as written, with the gamma box where it stays below h
                kept, slope, lo, hi = self.decay.od_rows(h, gamma, active, self.gamma_range)
            else:
                kept, slope = self.decay(h, gamma)
            kept, slope = kept * inv, slope * inv
        rhs = kept - offset
        lower[:nr] = np.where(active, rhs, -OSQP_INFTY)
        upper = self._upper
        if ng:  # d = sigma (g - g_nom) within sigma ([g_lo, g_hi] - g_nom)
            block[:, nu] = slope / self.sigma
            box = slice(nr + nu, nr + nu + ng)
            lower[box] = self.sigma * (lo - gamma)
            upper[box] = self.sigma * (hi - gamma)
        q = self._q
        q[:nu] = -2 * self.w * u_nom * self._scale
        if self._exact is not None:
            exact = None
            if not exact_infeasible:
                exact = self._solve_exact(u_nom, g_unit, rhs, on, gamma, h)
            if exact is not None:
                return exact
            z, solve_us = None, 0.0  # no input meets every row: straight to the slacks
        else:
            z, status_val, status, iterations, solve_us = self._solve_hard(q, lower, upper)
        if z is None:
            z, status_val, status, iterations, spent = self._solve(q, lower, upper)
            solve_us += spent
        ok = status_val in SOLVED and z is not None and np.isfinite(z.sum())
        if ok:
            u_qp = np.minimum(np.maximum(z[:nu] * self._scale, u_lo), u_hi)
            slack = np.maximum(z[nu + ng :], 0.0) * norm * on
            g_used = np.clip(gamma + z[nu : nu + ng] / self.sigma, lo, hi) if ng else gamma
            infeasible = bool((slack > self.slack_tol * norm).any())
        else:
            u_qp, slack, g_used, infeasible = u_ref, np.zeros(nr), gamma, True
        if infeasible and self.policy == "raise":
            raise InfeasibleSafetyError(
                f"safety QP infeasible (status {status}, max slack {slack.max():.3g})"
            )
        use_fallback = infeasible and (self.policy == "brake" or not ok)
        u = self._fallback_input(fallback) if use_fallback else u_qp
        return self._result(
            u=u,
            u_qp=u_qp,
            slack=slack,
            gamma=np.array(g_used, dtype=float),
            status=status,
            iterations=iterations,
            solve_us=solve_us,
            infeasible=infeasible,
            fallback=use_fallback,
            h=h,
            active=active,
        )

    def _result(self, *, slack, h, active, **fields) -> FilterResult:
        """A FilterResult with the barrier rows in h / slack / active and the state-bound
        rows' slack apart: h is 0 on those rows by construction and says nothing."""
        nb = self.n_barrier
        return FilterResult(
            slack=slack[:nb],
            h=h[:nb],
            active=np.asarray(active[:nb], dtype=bool),
            bound_slack=slack[nb:] if nb < self.nr else None,
            **fields,
        )

    def solve_sqp(
        self,
        u_nom: np.ndarray,
        rows_at: Callable[[np.ndarray], tuple],
        gamma: np.ndarray,
        iterations: int,
        fallback: Callable[[], np.ndarray] | None = None,
        tol: float = SQP_TOL,
        box: tuple | None = None,
    ) -> FilterResult:
        """solve() with SQP refinement for barriers that are not affine in u.

        `rows_at(u)` gives (h, h_next, grad, active) linearised at u. After each solve the rows
        are evaluated at the solution; where the exact h_next already meets the CBF condition
        (within tol) the loop stops, else it re-linearises there, up to `iterations` times. So
        the extra cost is one row evaluation per step away from the constraints.
        With a bound stage (attach_stage) the same iterations run compiled; this numpy/osqp
        path then only decides the calls a stage cannot (non-finite or infeasible rows).
        `box` = (lo, hi, met): this step's input bounds within the episode's (the state bounds
        folded into the input box, `StateBoundRows.box_fn`). Where they leave no input (an
        empty box, or met false) the input nearest to them is used and the result is
        infeasible, under the `infeasible` policy."""
        if box is None:
            return self._solve_sqp(u_nom, rows_at, gamma, iterations, fallback, tol)
        ep_lo, ep_hi = self._episode_box
        lo, hi = np.maximum(box[0], ep_lo), np.minimum(box[1], ep_hi)
        gap = np.maximum(lo - hi, 0.0)
        met = bool(box[2]) and not gap.any()
        if not met:  # the nearest input to the bounds within the episode's box
            mid = np.where(lo > ep_hi, ep_hi, np.where(hi < ep_lo, ep_lo, 0.5 * (lo + hi)))
            at = np.clip(mid, ep_lo, ep_hi)
            lo, hi = np.where(gap > 0, at, lo), np.where(gap > 0, at, hi)
        self._use_box(lo, hi)
        try:
            res = self._solve_sqp(u_nom, rows_at, gamma, iterations, fallback, tol)
        finally:
            self._use_box(ep_lo, ep_hi)
        res.bound_slack = gap
        if not met:
            if self.policy == "raise":
                raise InfeasibleSafetyError("no input keeps the state within its bounds")
            res.infeasible = True
            if self.policy == "brake":
                res.u, res.fallback = self._fallback_input(fallback), True
        return res

    def _use_box(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Input bounds of the paths that follow (exact, stage, osqp's box rows)."""
        s = slice(self.nr, self.nr + self.nu)
        self._u_lo, self._u_hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
        self._lower[s] = self._u_lo / self._scale
        self._upper[s] = self._u_hi / self._scale
        if self.stage is not None:
            self.stage.lo[:], self.stage.hi[:] = self._u_lo, self._u_hi

    def _solve_sqp(self, u_nom, rows_at, gamma, iterations, fallback, tol) -> FilterResult:
        stage = self.stage
        if stage is not None and stage.row_inputs is not None and tol == SQP_TOL:
            return self._solve_staged(u_nom, rows_at, gamma, iterations, fallback)
        u_ref = np.minimum(np.maximum(u_nom, self._u_lo), self._u_hi)
        rows = rows_at(u_ref)
        if self._nominal_is_safe(u_ref, rows, gamma):
            return self._nominal_result(u_ref, rows, gamma)
        res = self.solve(u_nom, *rows, gamma, fallback=fallback)
        return self._refine(res, u_nom, rows_at, gamma, iterations, fallback, tol)

    def _refine(self, res, u_nom, rows_at, gamma, iterations: int, fallback, tol: float):
        """solve_sqp's loop from a first solution: re-linearise where it misses the rows."""
        for _ in range(iterations):
            if res.fallback or res.infeasible:
                break
            u_lin = res.u_qp.copy()
            h, h_next, grad, active = rows_at(u_lin)
            if np.all(h_next[active] >= self._condition(h, res.gamma, active)[0][active] - tol):
                break
            res = self.solve(u_nom, h, h_next, grad, active, gamma, fallback=fallback, u_lin=u_lin)
        return res

    def _solve_staged(self, u_nom, rows_at, gamma, iterations, fallback) -> FilterResult:
        """solve_sqp's iterations on the compiled stage. Where a stage finds non-finite rows,
        or rows that no input meets, that iteration and the rest run on the numpy/osqp path
        (the earlier ones were exact, as that path would have found them)."""
        stage = self.stage
        stage.u_nom[:] = u_nom
        np.subtract(1.0, gamma[self.row_group], out=stage.keep)
        u_ref = np.minimum(np.maximum(u_nom, self._u_lo), self._u_hi)
        active = stage.row_inputs[-1] > 0.5
        t0 = time.perf_counter()
        finite, nominal_ok, _, feasible = stage.run(u_ref) > 0.5
        solve_us = (time.perf_counter() - t0) * 1e6
        if nominal_ok:
            return self._nominal_result(u_ref, (stage.h[0], None, None, active), gamma)
        if not (finite and feasible):
            rows = rows_at(u_ref)
            res = self.solve(u_nom, *rows, gamma, fallback=fallback, exact_infeasible=True)
            return self._refine(res, u_nom, rows_at, gamma, iterations, fallback, SQP_TOL)
        u, h = stage.u[0].copy(), stage.h[0].copy()
        for k in range(iterations):
            t0 = time.perf_counter()
            finite, _, sqp_ok, feasible = stage.run(u) > 0.5
            if sqp_ok:
                break
            if not (finite and feasible):
                rows = rows_at(u)
                res = self.solve(
                    u_nom, *rows, gamma, fallback=fallback, u_lin=u, exact_infeasible=True
                )
                left = iterations - k - 1
                return self._refine(res, u_nom, rows_at, gamma, left, fallback, SQP_TOL)
            u = stage.u[0].copy()
            solve_us = (time.perf_counter() - t0) * 1e6
        return self._exact_result(u, gamma, solve_us, h, active)

    def _solve_exact(self, u_nom, g_unit, rhs, on, gamma, h) -> FilterResult | None:
        """The hard-constrained projection by enumeration; None when no input meets every row.
        The weights enter by the change of variable v = sqrt(w) u (a plain projection in v)."""
        sw = self._sqrt_w
        u0, g, b, used, lo, hi = self._ex_in
        np.multiply(u_nom, sw, out=u0)
        np.divide(g_unit, sw, out=g.reshape(g_unit.shape))
        b[:], used[:] = rhs, on
        np.multiply(self._u_lo, sw, out=lo)
        np.multiply(self._u_hi, sw, out=hi)
        t0 = time.perf_counter()
        v, feasible = self._exact.batch(u0, g, b, used, lo, hi, out=self._ex_out)
        solve_us = (time.perf_counter() - t0) * 1e6
        if feasible[0, 0] < 0.5:
            return None
        u = np.minimum(np.maximum(v[0] / sw, self._u_lo), self._u_hi)
        return self._exact_result(u, gamma, solve_us, h, on > 0.5)

    def _exact_result(self, u, gamma, solve_us: float, h, active) -> FilterResult:
        """A feasible QP's hard-constrained optimum: no slack, no fallback."""
        return self._result(
            u=u,
            u_qp=u.copy(),
            slack=np.zeros(self.nr),
            gamma=np.array(gamma, dtype=float),
            status=EXACT,
            iterations=0,
            solve_us=solve_us,
            infeasible=False,
            fallback=False,
            h=h,
            active=active,
        )

    def _nominal_is_safe(self, u_ref: np.ndarray, rows: tuple, gamma: np.ndarray) -> bool:
        """Whether the box-clipped nominal input is the QP's exact optimum without solving.

        W is diagonal, so clip(u_nom) minimises the cost over the input box; rows linearised at
        it are exact there, so if it meets every active row with zero slack (and, for OD-CBF,
        the nominal gamma is inside its range, d = 0) nothing can do better. Far from the
        constraints, which is most steps, this skips osqp and its Python wrapper entirely."""
        h, h_next, grad, active = rows
        kept, lo, hi = self._condition(h, gamma, active)
        if self.n_gvars:
            if np.any(gamma < lo) or np.any(gamma > hi):
                return False
        margin = h_next - kept
        ok = margin >= 0.0
        ok |= ~active
        return bool(ok.all()) and bool(np.isfinite(margin).all())

    def _condition(self, h: np.ndarray, gamma: np.ndarray, active: np.ndarray):
        """(h - alpha(h) per row: the least h_next the CBF condition allows at these gammas;
        the OD-CBF gamma box, low and high per group or for all)."""
        lo, hi = self.gamma_range
        if self.decay is None:
            return (1.0 - gamma[self.row_group]) * h, lo, hi
        if self.n_gvars:
            kept, _, lo, hi = self.decay.od_rows(h, gamma, active, self.gamma_range)
            return kept, lo, hi
        return self.decay(h, gamma)[0], lo, hi

    def unfiltered(self, u_nom: np.ndarray, rows_at: Callable[[np.ndarray], tuple]) -> FilterResult:
        """The safety layer switched off: the box-clipped nominal input, no QP; the barrier
        rows are evaluated there only for the diagnostics (h, min h)."""
        u_ref = np.minimum(np.maximum(u_nom, self._u_lo), self._u_hi)
        h, _, _, active = rows_at(u_ref)
        return self._result(
            u=u_ref.copy(),
            u_qp=u_ref.copy(),
            slack=np.zeros(self.nr),
            gamma=np.zeros(0),  # no gamma was used (empty, not NaN: infos compare equal)
            status=FILTER_OFF,
            iterations=0,
            solve_us=0.0,
            infeasible=False,
            fallback=False,
            h=h * active,
            active=np.array(active, dtype=bool),  # a copy: rows_at may reuse its buffers
        )

    def _nominal_result(self, u_ref: np.ndarray, rows: tuple, gamma: np.ndarray) -> FilterResult:
        h, _, _, active = rows
        return self._result(
            u=u_ref.copy(),
            u_qp=u_ref.copy(),
            slack=np.zeros(self.nr),
            gamma=np.array(gamma, dtype=float),
            status=NOMINAL_SAFE,
            iterations=0,
            solve_us=0.0,
            infeasible=False,
            fallback=False,
            h=h * active,
            active=active,
        )

    def _solve_hard(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        """The QP with every slack held at 0, as the exact path solves it: slacks are for rows
        that no input meets, not a price at which rows that can be met are traded for input
        cost. Returns _solve's tuple, with z None unless osqp solved it or stopped at an
        iterate that meets every row."""
        slacks = slice(self.nr + self.nu + self.n_gvars, self.n_con)
        upper[slacks] = 0.0
        try:
            z, status_val, status, iterations, solve_us = self._solve(q, lower, upper)
        finally:
            upper[slacks] = OSQP_INFTY
        if z is None or not np.isfinite(z.sum()):
            z = None
        elif status_val != osqp.SolverStatus.OSQP_SOLVED:
            # Stopped early (max_iter, inaccurate) or declared infeasible: its iterate still
            # counts where it meets every row. Racing, osqp alone, 10 races: 132 of 13,459
            # hard solves did not converge, 92 of them at iterates that meet the rows.
            if self._meets_rows(z, lower):
                status = f"{status} (iterate meets the rows)"
                status_val = osqp.SolverStatus.OSQP_SOLVED_INACCURATE
            else:
                z = None
        if z is not None:
            z = z.copy()
            z[self.nu + self.n_gvars :] = 0.0  # held at 0 (ADMM leaves them at ~eps)
        if status_val != osqp.SolverStatus.OSQP_SOLVED:
            # a run that did not converge leaves diverged iterates and rho: start afresh
            self.solver.warm_start(x=self._zero_x, y=self._zero_y)
            self.solver.update_settings(rho=self.rho)
        return z, status_val, status, iterations, solve_us

    def _meets_rows(self, z: np.ndarray, lower: np.ndarray) -> bool:
        """Whether an osqp iterate meets every active barrier row (within slack_tol, in input
        units: the rows have unit gradient norm) with its inputs clipped into their box."""
        nu, nr = self.nu, self.nr
        block = self._barrier_block
        v = np.clip(z[:nu], self._lower[nr : nr + nu], self._upper[nr : nr + nu])
        value = block[:, :nu] @ v
        if self.n_gvars:
            lo, hi = (
                lower[nr + nu : nr + nu + self.n_gvars],
                self._upper[nr + nu : nr + nu + self.n_gvars],
            )
            value = (
                value + block[:, nu] * np.clip(z[nu : nu + self.n_gvars], lo, hi)[self.row_group]
            )
        return bool(np.all(value >= lower[:nr] - self.slack_tol))

    def _solve(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        """Update and solve. osqp's compiled solver object is called directly when present:
        the Python wrapper's per-call bookkeeping (derivative caches, an info namespace) costs
        more than the solve itself for a QP this small."""
        ax = self._triplet_values[self._csc_to_triplet]
        core = self._core
        if core is None:
            self.solver.update(q=q, l=lower, u=upper, Ax=ax)
            t0 = time.perf_counter()
            res = self.solver.solve(raise_error=False)
            solve_us = (time.perf_counter() - t0) * 1e6
            return res.x, res.info.status_val, res.info.status, int(res.info.iter), solve_us
        core.update_data_vec(q=q, l=lower, u=upper)
        core.update_data_mat(P_x=None, P_i=None, A_x=ax, A_i=None)
        t0 = time.perf_counter()
        core.solve()
        solve_us = (time.perf_counter() - t0) * 1e6
        info = core.info
        return core.solution.x, info.status_val, info.status, int(info.iter), solve_us

    def _fallback_input(self, fallback: Callable[[], np.ndarray] | None) -> np.ndarray:
        if fallback is None:
            return np.zeros(self.nu)
        return np.minimum(np.maximum(np.asarray(fallback(), dtype=float), self._u_lo), self._u_hi)

    def _failed(self, u_ref, h, active, gamma, fallback, status: str) -> FilterResult:
        if self.policy == "raise":
            raise InfeasibleSafetyError(f"safety QP could not be solved: {status}")
        u = self._fallback_input(fallback)
        return self._result(
            u=u,
            u_qp=u_ref.copy(),
            slack=np.zeros(self.nr),
            gamma=gamma,
            status=status,
            iterations=0,
            solve_us=0.0,
            infeasible=True,
            fallback=True,
            h=np.where(active, np.nan_to_num(h), 0.0),
            active=np.asarray(active, bool),
        )
