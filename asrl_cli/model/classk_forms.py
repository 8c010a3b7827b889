"""Class-K forms: the alpha of  h(x+) >= h(x) - alpha(h(x)),  compiled and checked per gamma group.

A form is a scalar casadi expression of two symbols, the barrier value h and the group's
coefficient gamma (the fixed value, the OD-CBF variable or the policy's output). It is checked
where it is used, for every gamma it can take there, on a grid of h: alpha(0) = 0, increasing,
the sign of h, and alpha(h) <= h for h >= 0, since the filter is discrete in time and a larger
decrease could step out of the safe set in one step. A form that fails is refused with its
file:line:col. The filter enforces the form clipped to [-|h|, |h|] (`saturated`): a no-op
wherever the check passed, and a safe set kept on feasible steps beyond the checked range.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from asrl_cli.model.context import CompileContext
from asrl_cli.scenario.expressions import Namespace
from asrl_cli.scenario.schema import ClassK, ClassKForm

H = ca.SX.sym("h")
GAMMA = ca.SX.sym("gamma")
FORM_KEY = {"power": "exponent", "exponential": "rate", "expression": "alpha"}
GRID_POINTS = 2001  # evenly spaced on [0, h_max], plus as many log-spaced towards 0
COEFFICIENTS = 17  # gammas checked across an adaptive or OD-CBF range
TOLERANCE = 1e-9  # relative: rounding is not a violation


@dataclass(eq=False)
class CompiledForm:
    """One group's class-K form: alpha as an expression of H and GAMMA."""

    group: str
    kind: str
    text: str  # alpha written out, for `asrl compile`
    alpha_sx: ca.SX
    linear_in_gamma: bool  # gamma enters alpha affinely: the OD-CBF row stays linear

    @property
    def linear(self) -> bool:
        return self.kind == "linear"

    def alpha(self, h: ca.SX, gamma: ca.SX) -> ca.SX:
        return ca.substitute(self.alpha_sx, ca.vertcat(H, GAMMA), ca.vertcat(h, gamma))

    def saturated(self, h: ca.SX, gamma: ca.SX) -> ca.SX:
        """alpha clipped to [-|h|, |h|]: the decrease the filter allows never exceeds |h|."""
        bound = ca.fabs(h)
        return ca.fmin(ca.fmax(self.alpha(h, gamma), -bound), bound)


def form_expression(spec: ClassKForm, ctx: CompileContext, path: tuple) -> tuple[ca.SX, str] | None:
    """alpha(H, GAMMA) of a form spec, and its text; problems are recorded at their keys."""
    for kind, key in FORM_KEY.items():
        if getattr(spec, key) is not None and spec.form != kind:
            ctx.error((*path, key), f"`{key}` belongs to form: {kind} (this form is {spec.form})")
    if spec.form in FORM_KEY and getattr(spec, FORM_KEY[spec.form]) is None:
        ctx.error((*path, "form"), f"form: {spec.form} needs `{FORM_KEY[spec.form]}`")
        return None
    if spec.form == "linear":
        return GAMMA * H, "gamma * h"
    if spec.form == "power":
        p = float(spec.exponent)
        return GAMMA * ca.sign(H) * ca.fabs(H) ** p, f"gamma * sign(h) * |h|^{p:g}"
    if spec.form == "exponential":
        k = float(spec.rate)
        alpha = GAMMA * ca.sign(H) * (1 - ca.exp(-k * ca.fabs(H))) / k
        return alpha, f"gamma * sign(h) * (1 - exp(-{k:g} |h|)) / {k:g}"
    alpha = ctx.expr((*path, "alpha"), spec.alpha, Namespace(values={"h": H, "gamma": GAMMA}))
    if alpha is None:
        return None
    if alpha.shape != (1, 1):
        ctx.error((*path, "alpha"), f"alpha must be a scalar, got a vector of {alpha.shape[0]}")
        return None
    return alpha, str(spec.alpha)


def h_grid(h_max: float) -> np.ndarray:
    """h in [-h_max, h_max]: evenly spaced, plus log-spaced points down to 1e-9 h_max, where a
    form like gamma * sqrt(h) exceeds h."""
    positive = np.union1d(
        np.linspace(0.0, h_max, GRID_POINTS), np.geomspace(1e-9 * h_max, h_max, GRID_POINTS)
    )
    return np.concatenate([-positive[:0:-1], positive])


def class_k_problem(form: CompiledForm, gammas: np.ndarray, h_max: float) -> str | None:
    """Why alpha is not a discrete-time class-K form at some gamma, or None."""
    fn = ca.Function("alpha", [H, GAMMA], [form.alpha_sx])
    h = h_grid(h_max)
    zero = int(np.flatnonzero(h == 0.0)[0])
    tol = TOLERANCE * np.maximum(1.0, np.abs(h))
    for g in gammas:
        at = f"at gamma = {g:.4g}"
        a = np.asarray(fn.map(h.size)(h[None, :], np.full((1, h.size), g))).ravel()
        bad = ~np.isfinite(a)
        if bad.any():
            return f"alpha({h[bad][0]:.4g}) = {a[bad][0]} {at}: it must be finite on the grid"
        if abs(a[zero]) > TOLERANCE:
            return f"alpha(0) = {a[zero]:.4g} {at}: a class-K function is 0 at h = 0"
        pos, neg = h > 0, h < 0
        below = np.flatnonzero(pos & (a <= 0))
        if below.size:
            i = int(below[0])
            return f"alpha({h[i]:.4g}) = {a[i]:.4g} {at}: alpha must be positive for h > 0"
        falls = np.flatnonzero((np.diff(a) < -tol[1:]) & (h[1:] > 0))
        if falls.size:
            return _falls(h, a, int(falls[0]), at)
        over = np.flatnonzero(pos & (a > h + tol))
        if over.size:
            i = int(over[0])
            return (
                f"alpha({h[i]:.4g}) = {a[i]:.4g} > h {at}: in discrete time alpha(h) <= h, "
                "or one step could leave the safe set (h(x+) >= h - alpha(h) < 0)"
            )
        above = np.flatnonzero(neg & (a >= 0))
        if above.size:
            i = int(above[-1])
            return (
                f"alpha({h[i]:.4g}) = {a[i]:.4g} {at}: alpha must be negative for h < 0 "
                "(outside the safe set it pulls h back; e.g. h * abs(h) rather than h^2)"
            )
        falls = np.flatnonzero(np.diff(a) < -tol[1:])
        if falls.size:
            return _falls(h, a, int(falls[0]), at)
    return None


def _falls(h: np.ndarray, a: np.ndarray, i: int, at: str) -> str:
    return (
        f"alpha falls from {a[i]:.4g} at h = {h[i]:.4g} to {a[i + 1]:.4g} at h = {h[i + 1]:.4g} "
        f"{at}: a class-K function increases"
    )


def coefficients(class_k: ClassK) -> np.ndarray:
    """The gammas a group's form takes under class_k: its value, or across its range."""
    if class_k.gamma == "fixed" and class_k.value is not None:
        return np.array([class_k.value])
    lo, hi = class_k.range
    values = np.linspace(lo, hi, COEFFICIENTS)
    return values if class_k.value is None else np.union1d(values, [class_k.value])


def compile_forms(
    class_k: ClassK, uses: dict[str, np.ndarray], od_groups: set[str], ctx: CompileContext
) -> dict[str, CompiledForm]:
    """The form of every gamma group in `uses` (group -> the gammas it takes), checked for
    those gammas; groups in `od_groups` are OD-CBF groups, whose gamma must enter linearly."""
    base = ("safety", "class_k")
    for name in class_k.groups:
        if name not in uses:
            known = ", ".join(uses) or "none"
            message = f"no barrier in use is in gamma group '{name}' (groups: {known})"
            ctx.error((*base, "groups", name), message)
    forms: dict[str, CompiledForm] = {}
    for group, gammas in uses.items():
        spec = class_k.groups.get(group, class_k)
        path = (*base, "groups", group) if group in class_k.groups else base
        built = form_expression(spec, ctx, path)
        if built is None:
            continue
        alpha, text = built
        linear_in_gamma = not ca.depends_on(ca.jacobian(alpha, GAMMA), GAMMA)
        form = CompiledForm(group, spec.form, text, alpha, linear_in_gamma)
        where = (*path, FORM_KEY.get(spec.form, "form"))
        problem = class_k_problem(form, gammas, spec.h_max)
        if problem is not None:
            ctx.error(where, f"not a class-K form for gamma group '{group}': {problem}")
            continue
        if group in od_groups and not linear_in_gamma:
            ctx.error(
                where,
                f"OD-CBF makes gamma a QP variable, so it must enter alpha linearly "
                f"(alpha = gamma * phi(h) + psi(h)); '{text}' does not. Use gamma: fixed or "
                "adaptive, or a form linear in gamma",
            )
            continue
        forms[group] = form
    return forms
