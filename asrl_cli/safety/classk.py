"""The class-K coefficient mapping: the one place where policy outputs become gammas."""

from __future__ import annotations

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
