"""Barrier functions: DSL expressions -> casadi functions of (ego, other, params).

For the safety QP each barrier is needed in one form: its value now, its value one step ahead
under a candidate input, and the gradient of the latter in u. The prediction uses the filter's
model of the ego and a declared model of the neighbour (zero input, or static), so the
constraint  h(x+) - h(x) >= -gamma h(x)  is the paper's discrete CBF condition (eq. 3/4).

A barrier the input reaches only after m steps (`order: m`, its relative degree) compiles to
the discrete high-order CBF: psi_0 = h, psi_k(x) = psi_(k-1)(x+) - psi_(k-1)(x) +
alpha_k(psi_(k-1)(x)) with the barrier's inner class-K terms, and its rows are those of
psi_(m-1), which the input reaches in one step. A row the input cannot reach is refused with
the fix named: it would constrain nothing. Every x+ in that chain is the saturated prediction
below, the one the order-1 rows use.

The simulator clips every state to its model's bounds after each step, so the prediction
must reach the state the simulator reaches. A bounded state component that the input moves
within one step (a double integrator's velocity) becomes two rows of the QP,
lo <= x+_i <= hi (`compile_state_bounds`): where the QP is met without slack, the predicted
state is inside the bounds and the clip changes nothing. A bounded component the input
cannot move within one step (its position, under Euler), and every bounded component of a
neighbour, is clipped inside the prediction itself. Rows rather than a clipped prediction
for the actuated components: the clip's derivative in u is zero where it binds, so a QP
linearised there could not see that a smaller input helps, and the rows keep h(f(x, u))
affine in u where it was (the authors' QP has the same velocity rows, notes 2.6).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from asrl_cli.model.classk_forms import FORM_KEY, CompiledForm, class_k_problem, form_expression
from asrl_cli.model.context import CompileContext
from asrl_cli.model.dynamics import CompiledModel
from asrl_cli.model.native import NativeFunction
from asrl_cli.scenario.expressions import Namespace
from asrl_cli.scenario.schema import Barrier, InnerClassK

OBSTACLE_SIZE = 3  # an obstacle as barriers see it: centre x, y and radius


@dataclass(eq=False)  # identity hash: compiled once, cached maps keyed on it
class CompiledBarrier:
    """One barrier, compiled for an ego model and a neighbour model."""

    name: str
    group: str
    pairwise: bool
    param_names: list[str]
    param_defaults: np.ndarray
    h_text: str
    where_text: dict[str, str]
    h_symbolic: ca.SX  # in terms of the symbols of value_fn, for `asrl compile`
    value_fn: ca.Function  # (x_ego, x_other, theta_b) -> h
    row_fn: (
        ca.Function
    )  # (x_ego, u, x_other, theta_b, theta_ego, theta_other) -> (h, h_next, dh_next/du)
    affine_in_u: bool  # h(f(x, u)) affine in u: the linearised row is exact
    order: int = 1  # above 1: the rows (and FilterResult.h) are those of psi_(order-1)
    robust_margin: float = 0.0  # row_fn's h_next has this subtracted (the condition's left side)
    per_obstacle: bool = False  # one row per static obstacle: x_other is its [x, y, r]

    def params(self, overrides: dict[str, float] | None = None) -> np.ndarray:
        theta = self.param_defaults.copy()
        for key, value in (overrides or {}).items():
            if key not in self.param_names:
                raise ValueError(
                    f"barrier '{self.name}' has no parameter '{key}' "
                    f"(known: {', '.join(self.param_names)})"
                )
            theta[self.param_names.index(key)] = value
        return theta

    @cached_property
    def native_rows(self) -> NativeFunction:
        return NativeFunction(self.row_fn)

    @cached_property
    def native_values(self) -> NativeFunction:
        return NativeFunction(self.value_fn)

    def rows_batch(self, x_ego, u_nom, x_other, theta_b, theta_ego, theta_other, out=None):
        """Evaluate n (ego, other) pairs at once; arrays are (n, dim) (or 1-D: shared by all).
        Returns h (n,), h_next at u_nom (n,), gradient of h_next in u (n, nu). `out` may give
        three preallocated buffers of shapes (n, 1), (n, 1), (n, nu) to fill instead."""
        h, h_next, grad = self.native_rows.batch(
            x_ego, u_nom, x_other, theta_b, theta_ego, theta_other, out=out
        )
        return h[:, 0], h_next[:, 0], grad

    def values_batch(self, x_ego, x_other, theta_b) -> np.ndarray:
        return self.native_values.batch(x_ego, x_other, theta_b)[0][:, 0]


BOUND_CLAMP = 1e9  # an infinite bound enters its row (switched off) as this finite value


@dataclass(eq=False)
class StateBoundRows:
    """The ego's bounded, actuated state components as constraints of its safety QP.

    Two per component, x+_i - lo_i >= 0 and hi_i - x+_i >= 0, with the bounds of the
    filter's model params. Where each is affine in a single input (a double integrator's
    velocity, a car's speed: `folds_into_box`), they are that input's bounds for the step,
    `box_fn`, and the QP keeps its size. Otherwise they are QP rows, `row_fn`: in the filter's
    row form h = 0, so they read h_next >= (1 - gamma) * 0 = 0 whatever gamma (and carry no
    OD-CBF gamma term)."""

    labels: list[str]  # e.g. "v[1] <= upper bound", one per row
    row_fn: ca.Function  # (x, u, theta) -> (h = 0 (k), margin at x+ (k), d margin / du' (nu, k))
    finite_fn: ca.Function  # theta -> 1/0 per row: rows of an infinite bound are switched off
    affine_in_u: bool  # the margins are affine in u: the linearised rows are exact
    box_fn: ca.Function | None  # (x, theta) -> (u_lo, u_hi, met), where folds_into_box

    @property
    def n_rows(self) -> int:
        return len(self.labels)

    @property
    def folds_into_box(self) -> bool:
        return self.box_fn is not None

    @cached_property
    def native_rows(self) -> NativeFunction:
        return NativeFunction(self.row_fn)

    @cached_property
    def native_box(self) -> NativeFunction:
        return NativeFunction(self.box_fn)

    def finite(self, theta: np.ndarray) -> np.ndarray:
        """Which rows have a finite bound under these model params."""
        return np.asarray(self.finite_fn(theta)).ravel() > 0.5


def _bounded_components(model: CompiledModel, x_next: ca.SX, u: ca.SX | None, theta: ca.SX):
    """(actuated, unactuated): lists of (index, label, lo, hi) of the state components with a
    bound that is not a constant infinity, split by whether x_next[i] depends on u."""
    x_lo, x_hi, _, _ = model.bounds_fn(theta)
    labels = [
        f"{name}[{k}]" if size > 1 else name
        for name, size in model.state.sizes.items()
        for k in range(size)
    ]
    actuated, unactuated = [], []
    for i in range(model.nx):
        lo, hi = x_lo[i], x_hi[i]
        unbounded = [b.is_constant() and not np.isfinite(float(b)) for b in (lo, hi)]
        if all(unbounded):
            continue
        moved = u is not None and ca.depends_on(x_next[i], u)
        (actuated if moved else unactuated).append((i, labels[i], lo, hi))
    return actuated, unactuated


def saturated_prediction(model: CompiledModel, x: ca.SX, u: ca.SX | None, theta: ca.SX) -> ca.SX:
    """x+ of `model` with its bounded components that u does not move clipped as the simulator
    clips them (u None: a neighbour under zero input, every bounded component clipped)."""
    x_next = model.step_fn(x, ca.DM.zeros(model.nu) if u is None else u, theta)
    _, unactuated = _bounded_components(model, x_next, u, theta)
    parts = [x_next[i] for i in range(model.nx)]
    for i, _, lo, hi in unactuated:
        parts[i] = ca.fmin(ca.fmax(parts[i], lo), hi)
    return ca.vertcat(*parts)


def compile_state_bounds(model: CompiledModel) -> StateBoundRows | None:
    """The rows of `model`'s bounded, actuated state components, or None if it has none."""
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    theta = ca.SX.sym("theta", len(model.param_names))
    x_next = model.step_fn(x, u, theta)
    actuated, _ = _bounded_components(model, x_next, u, theta)
    if not actuated:
        return None
    margins, finite, labels = [], [], []
    for i, label, lo, hi in actuated:
        # Infinite bounds are clamped so the row's data stay finite; finite_fn switches it off.
        margins += [x_next[i] - ca.fmax(lo, -BOUND_CLAMP), ca.fmin(hi, BOUND_CLAMP) - x_next[i]]
        finite += [ca.fabs(lo) < BOUND_CLAMP, ca.fabs(hi) < BOUND_CLAMP]
        labels += [f"{label} >= lower bound", f"{label} <= upper bound"]
    margin = ca.vertcat(*margins)
    grad = ca.jacobian(margin, u)
    row_fn = ca.Function(
        "state_bounds", [x, u, theta], [ca.SX.zeros(margin.shape[0]), margin, grad.T]
    )
    affine = not ca.depends_on(grad, u)
    return StateBoundRows(
        labels=labels,
        row_fn=row_fn,
        finite_fn=ca.Function("state_bounds_finite", [theta], [ca.vertcat(*finite)]),
        affine_in_u=affine,
        box_fn=_input_box(margin, grad, x, u, theta) if affine else None,
    )


def _input_box(margin, grad, x, u, theta) -> ca.Function | None:
    """The margins as per-step input bounds, if each is affine in one input only:
    c + g u_k >= 0 is u_k >= -c / g for g > 0 and u_k <= -c / g for g < 0. `met` is 0 where a
    margin no input moves (g = 0 at this state) is already negative."""
    nu = u.shape[0]
    which = []
    for r in range(margin.shape[0]):
        moved = [k for k in range(nu) if ca.depends_on(margin[r], u[k])]
        if len(moved) != 1:
            return None
        which.append(moved[0])
    zero = ca.DM.zeros(nu)
    c = ca.substitute(margin, u, zero)
    lo, hi = [-ca.inf] * nu, [ca.inf] * nu
    met = ca.SX(1)
    for r, k in enumerate(which):
        g = ca.substitute(grad[r, k], u, zero)
        moves = ca.fabs(g) > 1e-12
        edge = -c[r] / ca.if_else(moves, g, 1.0)
        lo[k] = ca.if_else(moves * (g > 0), ca.fmax(lo[k], edge), lo[k])
        hi[k] = ca.if_else(moves * (g < 0), ca.fmin(hi[k], edge), hi[k])
        met = met * ca.if_else(moves, 1, c[r] >= 0)
    return ca.Function(
        "state_bound_box",
        [x, theta],
        [ca.vertcat(*lo), ca.vertcat(*hi), met],
        ["x", "theta"],
        ["u_lo", "u_hi", "met"],
    )


def agent_namespace(model: CompiledModel, x: ca.SX) -> dict[str, ca.SX]:
    """State vectors of an agent by name, for `ego.p` style access."""
    return model.state.split(x)


def with_overrides(model: CompiledModel, theta: ca.SX, overrides: dict[str, float]) -> ca.SX:
    """theta with the named params replaced by constants (names not in the model are kept)."""
    if not overrides:
        return theta
    return ca.vertcat(
        *[
            ca.SX(overrides[name]) if name in overrides else theta[i]
            for i, name in enumerate(model.param_names)
        ]
    )


def compile_barrier(
    spec: Barrier,
    ego_model: CompiledModel,
    other_model: CompiledModel,
    other_prediction: str,
    ctx: CompileContext,
    path: tuple,
    prediction_params: dict[str, float] | None = None,
) -> CompiledBarrier | None:
    """Compile h and its one-step-ahead row for the safety QP. `prediction_params` override
    model params in the prediction of the ego and of the neighbour (a `barrier_model`)."""
    per_obstacle = spec.for_each == "obstacle"
    x_e = ca.SX.sym("ego", ego_model.nx)
    # An obstacle is [x, y, r] and does not move; it has no params.
    x_o = (
        ca.SX.sym("obstacle", OBSTACLE_SIZE) if per_obstacle else ca.SX.sym("other", other_model.nx)
    )
    u = ca.SX.sym("u", ego_model.nu)
    names = list(spec.params)
    theta_b = ca.SX.sym("params", len(names))
    theta_e = ca.SX.sym("ego_params", len(ego_model.param_names))
    theta_o = ca.SX.sym("other_params", 0 if per_obstacle else len(other_model.param_names))

    def h_of(xe: ca.SX, xo: ca.SX) -> ca.SX | None:
        objects = {"ego": agent_namespace(ego_model, xe)}
        if spec.for_each == "other":
            objects["other"] = agent_namespace(other_model, xo)
        elif per_obstacle:
            objects["obstacle"] = {"p": xo[0:2], "r": xo[2]}
        ns = Namespace(values={n: theta_b[i] for i, n in enumerate(names)}, objects=objects)
        ns = ctx.where((*path, "where"), dict(spec.where), ns)
        if ns is None:
            return None
        h = ctx.expr((*path, "h"), spec.h, ns)
        if h is not None and h.shape != (1, 1):
            ctx.error((*path, "h"), f"a barrier must be a scalar, got a vector of {h.shape[0]}")
            return None
        return h

    n_before = len(ctx.problems)
    h = h_of(x_e, x_o)
    if h is None or len(ctx.problems) > n_before:
        return None
    # The state the simulator reaches: see the module docstring for the actuated components.
    over = prediction_params or {}
    x_e_next = saturated_prediction(ego_model, x_e, u, with_overrides(ego_model, theta_e, over))
    if other_prediction == "static" or per_obstacle:
        x_o_next = x_o
    else:
        theta_o_pred = with_overrides(other_model, theta_o, over)
        x_o_next = saturated_prediction(other_model, x_o, None, theta_o_pred)
    now, ahead = ca.vertcat(x_e, x_o), ca.vertcat(x_e_next, x_o_next)
    psi = high_order_barrier(spec, h, now, ahead, u, ctx, path)
    if psi is None:
        return None
    h_next = ca.substitute(psi, now, ahead)
    # The one check of an input-blind row (the hostile-input check and part 7's refusal).
    if not ca.depends_on(h_next, u):
        ctx.error(
            (*path, "order" if spec.order > 1 else "h"),
            input_blind_reason(spec, h, x_e, ego_model),
        )
        return None
    grad = ca.jacobian(h_next, u)
    value_fn = ca.Function("h", [x_e, x_o, theta_b], [h])
    # The margin folds into the row's h_next, so every user of the rows (QP, SQP stage, the
    # nominal check, OD-CBF) enforces the tightened condition without a term of its own.
    required = h_next - spec.robust_margin
    row_fn = ca.Function("row", [x_e, u, x_o, theta_b, theta_e, theta_o], [psi, required, grad.T])
    return CompiledBarrier(
        name=spec.name,
        group=spec.gamma,
        pairwise=spec.for_each == "other",
        param_names=names,
        param_defaults=np.array([spec.params[n] for n in names], dtype=float),
        h_text=str(spec.h),
        where_text={k: str(v) for k, v in spec.where.items()},
        h_symbolic=h,
        value_fn=value_fn,
        row_fn=row_fn,
        affine_in_u=not ca.depends_on(grad, u),
        order=spec.order,
        per_obstacle=per_obstacle,
        robust_margin=spec.robust_margin,
    )


def inner_forms(
    spec: Barrier, ctx: CompileContext, path: tuple
) -> list[tuple[CompiledForm, float]]:
    """(form, gamma) of each inner order 1 .. order - 1, checked as class-K at its gamma."""
    if len(spec.inner) > spec.order - 1:
        ctx.error(
            (*path, "inner"),
            f"{len(spec.inner)} inner class-K terms for order: {spec.order} "
            f"(one per order below the last: {spec.order - 1})",
        )
        return []
    terms = []
    for k in range(spec.order - 1):
        term = spec.inner[k] if k < len(spec.inner) else InnerClassK()
        where = (*path, "inner", k)
        built = form_expression(term, ctx, where)
        if built is None:
            continue
        form = CompiledForm(f"{spec.name} order {k + 1}", term.form, built[1], built[0], True)
        problem = class_k_problem(form, np.array([term.gamma]), term.h_max)
        if problem is not None:
            key = FORM_KEY.get(term.form, "form")
            ctx.error((*where, key), f"not a class-K form: {problem}")
            continue
        terms.append((form, term.gamma))
    return terms


def high_order_barrier(spec: Barrier, h, now, ahead, u, ctx: CompileContext, path):
    """psi_(order-1) of the discrete high-order CBF (h itself for order 1), or None with the
    problem recorded: each psi_k with k < order - 1 must be out of the input's reach."""
    terms = inner_forms(spec, ctx, path)
    if len(terms) != spec.order - 1:
        return None
    psi = h
    for k, (form, gamma) in enumerate(terms, start=1):
        psi_next = ca.substitute(psi, now, ahead)
        if ca.depends_on(psi_next, u):
            ctx.error(
                (*path, "order"),
                f"the input reaches h within {k} step{'s' if k > 1 else ''}: the relative degree "
                f"is {k}, so declare order: {k} (got order: {spec.order})",
            )
            return None
        psi = psi_next - (psi - form.saturated(psi, gamma))
    return psi


def input_blind_reason(spec: Barrier, h: ca.SX, x_e: ca.SX, model: CompiledModel) -> str:
    """Why a barrier whose row the input cannot reach is refused, and what helps."""
    if not ca.depends_on(h, x_e):
        return "h does not depend on the ego's state: the filter has nothing to enforce"
    m, method = spec.order, model.integrator
    ahead = f"h(x+) does not depend on the input after one {method} step"
    if m > 1:
        ahead = f"h does not depend on the input after {m} {method} steps"
    return (
        f"{ahead} of {model.dt_s:g} s of the ego's model (its relative degree is above {m}), "
        f"so its row would constrain nothing. Declare order: {m + 1} (the discrete high-order "
        "CBF), or use integrator: rk4 or sub-steps (dynamics dt_s) so the input reaches h sooner"
    )


def param_size(b: CompiledBarrier, n_obstacles: int) -> int:
    """Length of a barrier's block of a rows function's `params`: its own params, then, for an
    obstacle barrier, every obstacle's [x, y, r] (obstacles are fixed within an episode)."""
    return len(b.param_names) + (OBSTACLE_SIZE * n_obstacles if b.per_obstacle else 0)


def row_slots(b: CompiledBarrier, block, x, theta, others, n_obstacles: int):
    """(own params, [(x_other, theta_other, slot)]) of barrier b's rows: a pairwise barrier
    per neighbour slot of `others` = (X_others, Theta_others, nx, n_params, count), slot its
    index; an obstacle barrier per obstacle in `block`; a single barrier once, with the agent
    itself as "other" (slot None for both)."""
    if b.per_obstacle:
        own, geometry = block[: len(b.param_names)], block[len(b.param_names) :]
        empty = ca.SX.sym("none", 0)
        rows = [
            (geometry[j * OBSTACLE_SIZE : (j + 1) * OBSTACLE_SIZE], empty, None)
            for j in range(n_obstacles)
        ]
        return own, rows
    if not b.pairwise:
        return block, [(x, theta, None)]
    xo, to, nxo, npo, count = others
    rows = [(xo[j * nxo : (j + 1) * nxo], to[j * npo : (j + 1) * npo], j) for j in range(count)]
    return block, rows


def build_rows_function(
    barriers: list[CompiledBarrier],
    model: CompiledModel,
    other_model: CompiledModel,
    n_others: int,
    n_obstacles: int = 0,
    bounds: StateBoundRows | None = None,
) -> ca.Function:
    """All of an agent's barrier rows in one function: every pairwise barrier against
    `n_others` neighbour slots, every obstacle barrier against the `n_obstacles` obstacles,
    every single barrier once, in that barrier order, then the state-bound rows (if given).

    (x, u, X_others, theta, Theta_others, params) -> (h, h_next, grad) with X_others /
    Theta_others row by row and params the barriers' blocks concatenated (`param_size`); grad is
    rows x nu (row-major when flattened by NativeFunction: column-major of its transpose)."""
    nx, nu, npo = model.nx, model.nu, len(other_model.param_names)
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    xo, to = ca.SX.sym("X_others", n_others * other_model.nx), ca.SX.sym("Theta", n_others * npo)
    theta = ca.SX.sym("theta", len(model.param_names))
    sizes = [param_size(b, n_obstacles) for b in barriers]
    params = ca.SX.sym("params", sum(sizes))
    others = (xo, to, other_model.nx, npo, n_others)
    hs, hns, grads = [], [], []
    start = 0
    for b, size in zip(barriers, sizes, strict=True):
        pb = params[start : start + size]
        start += size
        own, rows = row_slots(b, pb, x, theta, others, n_obstacles)
        for xo_j, to_j, _ in rows:
            h, hn, g = b.row_fn(x, u, xo_j, own, theta, to_j)
            hs.append(h)
            hns.append(hn)
            grads.append(g.T)
    if bounds is not None:
        h, hn, g = bounds.row_fn(x, u, theta)
        hs.append(h)
        hns.append(hn)
        grads.append(g.T)
    grad = ca.vertcat(*grads)  # (rows, nu)
    return ca.Function(
        "rows", [x, u, xo, theta, to, params], [ca.vertcat(*hs), ca.vertcat(*hns), grad.T]
    )
