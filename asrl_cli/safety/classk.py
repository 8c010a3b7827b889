"""The class-K coefficient mapping (the one place where policy outputs become gammas) and the
per-row decrease h - alpha(h) of filters whose groups have non-linear class-K forms."""

from __future__ import annotations

import casadi as ca
import numpy as np


def gamma_from_action(action: np.ndarray, gamma_range: tuple[float, float]) -> np.ndarray:
    """Map policy outputs in [-1, 1] linearly onto [gamma_min, gamma_max] (clipping first)."""
    lo, hi = gamma_range
    a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
    return lo + (a + 1.0) * 0.5 * (hi - lo)


def action_from_gamma(gamma: np.ndarray, gamma_range: tuple[float, float]) -> np.ndarray:
    """Inverse of gamma_from_action, for driving an adaptive env with a fixed gamma."""
    lo, hi = gamma_range
    g = np.clip(np.asarray(gamma, dtype=float), lo, hi)
    return np.zeros_like(g) if hi == lo else 2.0 * (g - lo) / (hi - lo) - 1.0


def gammas(class_k, n_groups: int, head: np.ndarray) -> np.ndarray:
    """The gamma per group for a step: from the policy's head (adaptive), else the scenario's
    value (fixed, or the nominal gamma of OD-CBF)."""
    if class_k.gamma == "adaptive":
        return gamma_from_action(head, tuple(class_k.range))
    return np.full(n_groups, class_k.value)


class RowDecay:
    """h - alpha(h) and d alpha / d gamma for every row of a filter, each row with its group's
    class-K form (`model/classk_forms.py`) and coefficient.

    Only filters with some non-linear form use it: with linear forms alone the filter keeps its
    own (1 - gamma) h arithmetic, so the paper's results stay bit for bit what they were.

    With gamma fixed per step (S-CBF, adaptive) the form is clipped to [-|h|, |h|], so h(x+) >= 0
    holds on feasible steps even where h exceeds the range the form was checked on. OD-CBF makes
    gamma a QP variable, and a clipped form is not linear in it; there the rows use the form as
    written (linear in gamma by its check), and `od_rows` narrows each group's gamma box to
    where alpha(h) <= h on the rows with h >= 0: the same safety, with a row that stays linear.

    The last `bound_rows` rows are state-bound rows (h = 0 by construction, h_next >= 0 whatever
    gamma): their alpha is 0, not their group's form, so they never take a gamma term."""

    def __init__(self, forms: list, row_group: np.ndarray, bound_rows: int = 0):
        """`forms[g]` is the CompiledForm of group g; row r is in group row_group[r]."""
        self.row_group = np.asarray(row_group, dtype=int)
        self.n_groups = len(forms)
        h = ca.SX.sym("h", self.row_group.size)
        gamma = ca.SX.sym("gamma", self.n_groups)
        n_barrier = self.row_group.size - bound_rows
        clipped, written = [], []
        for r, g in enumerate(self.row_group):
            if r >= n_barrier:
                clipped.append(ca.SX(0))
                written.append(ca.SX(0))
                continue
            clipped.append(forms[g].saturated(h[r], gamma[g]))
            written.append(forms[g].alpha(h[r], gamma[g]))
        out = []
        for alpha in (clipped, written):
            slope = [ca.jacobian(a, gamma[g]) for a, g in zip(alpha, self.row_group, strict=True)]
            out += [h - ca.vertcat(*alpha), ca.vertcat(*slope)]
        self._fn = ca.Function("decay", [h, gamma], out)

    def _eval(self, h: np.ndarray, gamma: np.ndarray) -> list[np.ndarray]:
        return [np.asarray(v).ravel() for v in self._fn(h, gamma)]

    def __call__(self, h: np.ndarray, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h - alpha(h), d alpha / d gamma) per row with the clipped forms, for h per row and
        gamma per group (fixed within the step)."""
        kept, slope, _, _ = self._eval(h, gamma)
        return kept, slope

    def od_rows(self, h, gamma, active, gamma_range):
        """OD-CBF rows at the nominal gamma: (h - alpha(h), d alpha / d gamma) per row and the
        gamma box (low, high) per group. A group whose box would be empty (no gamma in range
        keeps alpha(h) <= h) is pinned to the nominal gamma with the clipped rows, exact there."""
        kept_clip, slope_clip, kept, slope = self._eval(h, gamma)
        lo, hi = gamma_range
        g_lo, g_hi = np.full(self.n_groups, float(lo)), np.full(self.n_groups, float(hi))
        alpha = h - kept  # the form as written, at the nominal gamma
        psi = alpha - gamma[self.row_group] * slope  # alpha = psi + gamma * slope (linear)
        watch = np.asarray(active, dtype=bool) & (h >= 0) & (slope != 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.where(watch, (h - psi) / slope, 0.0)  # alpha(h, limit) = h
        up, down = watch & (slope > 0), watch & (slope < 0)
        np.minimum.at(g_hi, self.row_group[up], limit[up])
        np.maximum.at(g_lo, self.row_group[down], limit[down])
        # Rows whose alpha does not move with gamma take the clipped form: it is exact there.
        still = slope == 0
        kept = np.where(still, kept_clip, kept)
        pinned = g_lo > g_hi
        if pinned.any():
            nominal = np.clip(gamma, lo, hi)
            g_lo[pinned] = g_hi[pinned] = nominal[pinned]
            rows = pinned[self.row_group]
            slope = slope.copy()
            kept[rows], slope[rows] = kept_clip[rows], 0.0
        return kept, slope, g_lo, g_hi


def row_decay(
    forms: dict, groups: list[str], row_group: np.ndarray, bound_rows: int = 0
) -> RowDecay | None:
    """The RowDecay of a filter over `groups` (its last `bound_rows` rows state-bound rows), or
    None when every group's form is linear."""
    chosen = [forms.get(g) for g in groups]
    if all(f is None or f.linear for f in chosen):
        return None
    missing = [g for g, f in zip(groups, chosen, strict=True) if f is None]
    if missing:
        raise ValueError(f"no class-K form compiled for gamma group(s) {', '.join(missing)}")
    return RowDecay(chosen, row_group, bound_rows)
