"""One SQP stage of the exact safety filter as one compiled call.

A stage takes a linearisation point u_lin and returns, from one C call:

- the barrier rows there and whether they already meet the CBF condition
  (`nominal_ok` with no tolerance, for the nominal input; `sqp_ok` within SQP_TOL, for an
  SQP iterate);
- the exact projection of u_nom onto the rows linearised at u_lin (`small_qp.projection`),
  with the same row scaling and weight change of variable as `SafetyFilter.solve`.

Why: done step by step in numpy (rows call, checks, scaling, projection call, clipping) one
filter call cost ~140 us of interpreter time on the racing ego, for ~10 us of arithmetic. The
stage does the same arithmetic in C; `SafetyFilter.solve_sqp` runs one stage per SQP
iteration and falls back to its numpy/osqp path whenever a stage reports non-finite data or
rows that no input meets, so results agree with that path up to rounding.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from asrl_cli.model.native import NativeFunction
from asrl_cli.safety.small_qp import projection

SQP_TOL = 1e-6  # an iterate meets a row when h_next >= (1 - gamma) h - SQP_TOL
FINITE_LIMIT = 1e300  # |value| <= this is false for inf and NaN (casadi has no isfinite)
FLAGS = ("finite", "nominal_ok", "sqp_ok", "feasible")


def _all(conditions: ca.SX) -> ca.SX:
    """1 where every entry of a 0/1 vector is 1."""
    return ca.sum1(conditions) >= conditions.shape[0] - 0.5


def _finite(values: ca.SX) -> ca.SX:
    """1 where every entry is finite."""
    return _all(ca.fabs(values) <= FINITE_LIMIT)


def build_stage(rows: ca.Function, n_inputs: int, n_rows: int) -> ca.Function:
    """(x, u_lin, X_others, theta, Theta_others, params, active, u_nom, keep, lo, hi, sqrt_w)
    -> (h, u, flags).

    `rows` is `build_rows_function`'s (x, u, X_others, theta, Theta_others, params) ->
    (h, h_next, grad'); active is 1/0 per row, keep is 1 - gamma per row, sqrt_w the square
    roots of the input weights. h is h * active, u the projection clipped to [lo, hi], flags
    the 0/1 values named in FLAGS."""
    nu, nr = n_inputs, n_rows
    x, u_lin, xo, theta, to, params = (rows.sx_in(i) for i in range(6))
    active, keep = ca.SX.sym("active", nr), ca.SX.sym("keep", nr)
    u_nom, lo, hi = ca.SX.sym("u_nom", nu), ca.SX.sym("lo", nu), ca.SX.sym("hi", nu)
    sqrt_w = ca.SX.sym("sqrt_w", nu)
    h, h_next, grad_t = rows(x, u_lin, xo, theta, to, params)
    grad = grad_t.T  # (rows, nu)

    margin = h_next - keep * h
    finite = _finite(ca.vertcat(h, h_next, ca.vec(grad), u_lin))
    off = 1 - active
    nominal_ok = _all(ca.fmax(margin >= 0, off)) * _finite(margin)
    sqp_ok = _all(ca.fmax(margin >= -SQP_TOL, off))

    # SafetyFilter.solve's rows: unit gradient norm, linearised at u_lin.
    h_on, g_on = h * active, grad * ca.repmat(active, 1, nu)
    offset = h_next * active - ca.mtimes(g_on, u_lin)
    norm = ca.fmax(ca.sqrt(ca.sum2(g_on * g_on)), 1e-9)
    rhs = keep * h_on / norm - offset / norm
    g_v = (g_on / ca.repmat(norm, 1, nu)) / ca.repmat(sqrt_w.T, nr, 1)  # rows in v = sqrt(w) u
    v, feasible = projection(u_nom * sqrt_w, g_v, rhs, active, lo * sqrt_w, hi * sqrt_w)
    u = ca.fmin(ca.fmax(v / sqrt_w, lo), hi)
    flags = ca.vertcat(finite, nominal_ok, sqp_ok, feasible)
    return ca.Function(
        "sqp_stage",
        [x, u_lin, xo, theta, to, params, active, u_nom, keep, lo, hi, sqrt_w],
        [h_on, u, flags],
        [
            "x",
            "u_lin",
            "X_others",
            "theta",
            "Theta_others",
            "params",
            "active",
            "u_nom",
            "keep",
            "lo",
            "hi",
            "sqrt_w",
        ],
        ["h", "u", "flags"],
    )


class SqpStage:
    """The compiled stage with persistent buffers (the C call then skips re-binding them).

    The owner of the rows' inputs (the env) hands them over once per episode with `bind`, as
    the arrays it refreshes in place; the filter fills u_nom, keep and the bounds."""

    def __init__(self, rows: ca.Function, n_inputs: int, n_rows: int, input_weights: np.ndarray):
        self.fn = NativeFunction(build_stage(rows, n_inputs, n_rows))
        self.u_lin, self.u_nom = np.zeros(n_inputs), np.zeros(n_inputs)
        self.keep = np.zeros(n_rows)
        self.lo, self.hi = np.zeros(n_inputs), np.zeros(n_inputs)
        self.sqrt_w = np.sqrt(np.asarray(input_weights, dtype=float))
        self.h, self.u = np.zeros((1, n_rows)), np.zeros((1, n_inputs))
        self.flags = np.zeros((1, len(FLAGS)))
        self._out = [self.h, self.u, self.flags]
        self.row_inputs: tuple[np.ndarray, ...] | None = None

    def bind(self, x, x_others, theta, theta_others, params, active) -> None:
        """The rows' inputs (x, X_others flat, theta, Theta_others flat, params, active as
        floats): arrays the caller keeps current between filter calls."""
        self.row_inputs = (x, x_others, theta, theta_others, params, active)

    def run(self, u_lin: np.ndarray) -> np.ndarray:
        """Evaluate at u_lin; results land in self.h, self.u, and the returned flags row."""
        x, xo, theta, to, params, active = self.row_inputs
        self.u_lin[:] = u_lin
        self.fn.batch(
            x, self.u_lin, xo, theta, to, params, active,
            self.u_nom, self.keep, self.lo, self.hi, self.sqrt_w,
            out=self._out,
        )  # fmt: skip
        return self.flags[0]
