"""Smoothing fit of a closed centerline (and its widths) to measured points.

Real centerlines are sampled every 0.1-5 m with point-level noise or kinks: a spline *through*
the points turns those into curvature (radii of 0.5 m on a track whose corners have 1.3 m), and
the inner boundary then folds over itself. Here the points are approximated instead, by a
periodic cubic P-spline: uniform knots in the curve parameter, weighted least squares to the
points plus a penalty on the third derivative, the integral of ``|p'''(u)|^2`` (the change of
curvature, so straights and circular arcs are kept while noise and kinks are smoothed). How
much is set by one smoothing length ``ell`` (metres, the width of the equivalent kernel):

1. the noise level ``sigma`` of the points is estimated from their third differences (or
   given), and ``ell`` is the length at which the RMS distance of the points from the curve
   reaches ``1.1 sigma`` (noise-free points: ``ell`` = half the point spacing, which leaves
   smooth curves as they are);
2. ``ell`` is capped so that no point is farther than ``tolerance_m`` from the curve;
3. where a width still reaches past the point at which the boundary would fold back (the
   centre of curvature of a tight corner, the vertex of a wall that a hairpin turns around,
   the middle between two close legs), it is narrowed to ``FOLD_LIMIT`` of that distance, or
   with ``narrow=False`` the fit is refused with a message that says what to do.

The parameter of every point is re-found by projecting it on the fit after each pass, so noise
along the track does not distort the fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from asrl_cli.worlds.track import FloatArray

# Inner width <= FOLD_LIMIT * radius: at 1 the inner boundary has a cusp; 0.9 keeps its radius
# >= 10 % of the centerline's and the Frenet frame regular (1 - kappa ey >= 0.1).
FOLD_LIMIT = 0.9
# Default tolerance: 10 % of the narrowest total width (0.22 m on a 2.2 m F1TENTH track).
TOLERANCE_WIDTH_FRACTION = 0.1
# The residual of a smoothing fit hardly changes over a wide range of smoothing lengths around
# the noise level, so matching sigma exactly would let a 2 % error of its estimate pick any of
# them; the fit is smoothed up to where the residual starts to grow (a systematic deviation of
# 0.46 sigma at most, added in quadrature), which also steadies the curvature.
DISCREPANCY_FACTOR = 1.1
_REPARAM_PASSES = 3
_BISECTION_STEPS = 30


@dataclass
class CenterlineFit:
    """The fitted closed curve, sampled densely, and how far it is from the points."""

    xy: FloatArray  # (k, 2) samples of the fitted curve, uniform in its parameter
    w_left: FloatArray  # (k,) smoothed (and where needed narrowed) widths at the samples
    w_right: FloatArray
    noise_m: float  # estimated (or given) noise level of the points
    smoothing_length_m: float  # ell of the fit
    max_deviation_m: float  # largest distance of an input point from the curve
    rms_deviation_m: float
    tolerance_m: float
    capped: bool  # the tolerance, not the noise level, set ell
    narrowed_length_m: float  # length of track whose inner width was narrowed
    narrowed_max_m: float  # the largest narrowing

    def report(self) -> dict[str, float | bool]:
        """The figures a user is shown after an import."""
        return {
            "noise_m": self.noise_m,
            "smoothing_length_m": self.smoothing_length_m,
            "max_deviation_m": self.max_deviation_m,
            "rms_deviation_m": self.rms_deviation_m,
            "tolerance_m": self.tolerance_m,
            "tolerance_capped": self.capped,
            "narrowed_length_m": self.narrowed_length_m,
            "narrowed_max_m": self.narrowed_max_m,
        }


class FitFailure(ValueError):
    """The fit folds a boundary and may not narrow it (the importer names the file)."""


def _robust_sigma_of_third_differences(d3: FloatArray) -> float:
    # The third difference of white noise has variance 20 sigma^2; MAD is blind to rare corners.
    return float(1.4826 * np.median(np.abs(d3 - np.median(d3))) / math.sqrt(20.0))


def estimate_noise(xy: FloatArray) -> float:
    """Noise level (m) of closed-loop points from their third differences across the track.

    The third difference of a smooth curve sampled at spacing h is O(h^3 kappa'), that of white
    noise has variance 20 sigma^2, so a robust spread (MAD) of its normal component estimates
    sigma; corners and other rare features do not move the median.

    :param xy: (n, 2) closed polyline without a repeated closing point.
    """
    tangent = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1), 1e-300)[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    d3 = np.roll(xy, -2, axis=0) - 3.0 * np.roll(xy, -1, axis=0) + 3.0 * xy - np.roll(xy, 1, axis=0)
    return _robust_sigma_of_third_differences(np.sum(d3 * normal, axis=1))


def estimate_noise_1d(values: FloatArray) -> float:
    """Noise level of a periodic series (the widths), as :func:`estimate_noise`."""
    d3 = np.roll(values, -2) - 3.0 * np.roll(values, -1) + 3.0 * values - np.roll(values, 1)
    return _robust_sigma_of_third_differences(d3)


def _cubic_weights(t: FloatArray, order: int, h: float) -> FloatArray:
    """(len(t), 4) values (or derivatives) of the 4 uniform cubic B-splines active at t."""
    if order == 0:
        cols = [(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3]
        return np.column_stack(cols) / 6.0
    if order == 1:
        cols = [-3 * (1 - t) ** 2, 9 * t**2 - 12 * t, -9 * t**2 + 6 * t + 3, 3 * t**2]
        return np.column_stack(cols) / (6.0 * h)
    cols = [6 * (1 - t), 18 * t - 12, -18 * t + 6, 6 * t]
    return np.column_stack(cols) / (6.0 * h * h)


class _PeriodicBasis:
    """Uniform periodic cubic B-splines on ``[0, period)`` with ``m`` coefficients."""

    def __init__(self, period: float, m: int):
        self.period, self.m = period, m
        self.h = period / m
        # Third differences of the coefficients: p''' = D c / h^3 on each knot interval.
        rows = np.repeat(np.arange(m), 4)
        cols = (rows + np.tile(np.arange(4), m)) % m
        d3 = sp.csr_matrix((np.tile([-1.0, 3.0, -3.0, 1.0], m), (rows, cols)), shape=(m, m))
        self.penalty = (d3.T @ d3).tocsc()

    def _local(self, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        x = np.mod(u, self.period) / self.h
        k = np.minimum(np.floor(x).astype(np.intp), self.m - 1)
        return k, x - k

    def design(self, u: FloatArray) -> sp.csr_matrix:
        """(len(u), m) matrix of basis values."""
        k, t = self._local(u)
        rows = np.repeat(np.arange(len(u)), 4)
        cols = ((k[:, None] + np.arange(4)) % self.m).ravel()
        values = _cubic_weights(t, 0, self.h).ravel()
        return sp.csr_matrix((values, (rows, cols)), shape=(len(u), self.m))

    def evaluate(self, c: FloatArray, u: FloatArray, order: int = 0) -> FloatArray:
        """Values (order 0) or derivatives (1, 2) of the spline with coefficients ``c``."""
        k, t = self._local(u)
        idx = (k[:, None] + np.arange(4)) % self.m
        return np.einsum("nj,nj...->n...", _cubic_weights(t, order, self.h), c[idx])


def _closed_arclength(xy: FloatArray) -> tuple[FloatArray, float]:
    step = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step[:-1])]), float(step.sum())


class _LeastSquares:
    """Penalised least squares of periodic data ``(u_i, y_i)``, solvable for any ell.

    Each point is weighted by its share of the parameter, so dense clusters of points do not
    outweigh sparse runs; the penalty weight ``(ell / h)^6`` (per point) makes ``ell`` the width
    of the equivalent smoothing kernel whatever the knot spacing ``h``.
    """

    def __init__(self, u: FloatArray, y: FloatArray, period: float, m: int):
        self.u, self.y, self.period = u, y, period
        self.basis = _PeriodicBasis(period, m)
        self.design = self.basis.design(u)
        # Shares from the sorted parameters: projected points may swap places locally.
        order = np.argsort(u)
        gap = np.diff(np.append(u[order], u[order[0]] + period))
        share = np.empty_like(u)
        share[order] = 0.5 * (gap + np.roll(gap, 1))
        self.weights = share / np.mean(share)
        weighted = sp.diags(self.weights) @ self.design
        self.normal = (self.design.T @ weighted).tocsc()
        self.rhs = weighted.T @ y
        self.spacing = period / len(u)

    def coefficients(self, ell: float) -> FloatArray:
        # Below half the point spacing there is nothing to smooth; the floor also keeps the
        # system well conditioned where re-parametrised points leave a knot interval empty.
        h = self.basis.h
        lam = (max(ell, 0.5 * self.spacing) / h) ** 6 * (h / self.spacing)
        return splu((self.normal + lam * self.basis.penalty).tocsc()).solve(self.rhs)

    def rms(self, residual: FloatArray) -> float:
        return float(np.sqrt(np.sum(self.weights * residual**2) / np.sum(self.weights)))

    def residual(self, c: FloatArray) -> FloatArray:
        """Pointwise residual: |y - fit| (1-D data) or the distance to the curve (2-D)."""
        if self.y.ndim == 1:
            return np.abs(self.y - self.design @ c)
        return np.linalg.norm(self.y - self.basis.evaluate(c, self.project(c)), axis=1)

    def project(self, c: FloatArray) -> FloatArray:
        """Parameters of the points' foot points on the curve (Newton from their own u)."""
        u = self.u.copy()
        for _ in range(3):
            e = self.y - self.basis.evaluate(c, u)
            d1, d2 = self.basis.evaluate(c, u, 1), self.basis.evaluate(c, u, 2)
            speed2 = np.sum(d1 * d1, axis=1)
            hess = np.maximum(speed2 - np.sum(e * d2, axis=1), 0.1 * speed2)
            u = u + np.clip(np.sum(e * d1, axis=1) / hess, -self.basis.h, self.basis.h)
        return u

    def ell_for_rms(self, target: float) -> float:
        """The ell at which the RMS residual reaches ``target`` (bisection in log ell), at
        least half the point spacing."""
        lo, hi = 0.5 * self.spacing, 0.5 * self.period
        if target <= 0 or self.rms(self.residual(self.coefficients(lo))) >= target:
            return lo
        if self.rms(self.residual(self.coefficients(hi))) <= target:
            return hi
        for _ in range(_BISECTION_STEPS):
            mid = math.sqrt(lo * hi)
            if self.rms(self.residual(self.coefficients(mid))) < target:
                lo = mid
            else:
                hi = mid
        return math.sqrt(lo * hi)


def _arc_length_at(basis: _PeriodicBasis, c: FloatArray, u: float) -> float:
    """Arc length along the fit from parameter 0 to u (trapezoid on a fine grid)."""
    grid = np.linspace(0.0, u, max(int(8 * u / basis.h), 2))
    speed = np.linalg.norm(basis.evaluate(c, grid, 1), axis=1)
    return float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(grid)))


def fit_centerline(
    xy: FloatArray,
    w_left: FloatArray,
    w_right: FloatArray,
    *,
    noise_m: float | None = None,
    tolerance_m: float | None = None,
    narrow: bool = True,
    sample_spacing_m: float | None = None,
) -> CenterlineFit:
    """Smoothing fit of a closed centerline and its widths (see the module docstring).

    :param xy: (n, 2) points in driving order, no repeated closing point, no duplicates.
    :param w_left: (n,) left widths at the points, m.
    :param w_right: (n,) right widths, m.
    :param noise_m: noise level of the points; None estimates it, 0 smooths only at the scale
        of the point spacing.
    :param tolerance_m: largest allowed distance of a point from the fit (default 10 % of the
        narrowest total width).
    :param narrow: narrow a width that would fold its boundary back (else refuse).
    :param sample_spacing_m: spacing of the returned samples (default: half the point spacing,
        at most 0.1 m).
    :raises FitFailure: a boundary folds and ``narrow`` is False.
    """
    n = len(xy)
    u, period = _closed_arclength(xy)
    widths = np.column_stack([w_left, w_right])
    narrowest = float(np.min(w_left + w_right))
    tol = TOLERANCE_WIDTH_FRACTION * narrowest if tolerance_m is None else float(tolerance_m)
    sigma = estimate_noise(xy) if noise_m is None else float(noise_m)
    # Knots no finer than the points, nor than the noise can resolve (5 sigma).
    m = max(8, min(n, int(period / max(period / n, 5.0 * sigma))))
    fit = _LeastSquares(u, xy, period, m)
    # 1. Noise: the discrepancy principle, the points re-parametrised on the fit each pass.
    for _ in range(_REPARAM_PASSES):
        ell = fit.ell_for_rms(DISCREPANCY_FACTOR * sigma)
        fit = _LeastSquares(fit.project(fit.coefficients(ell)), xy, period, m)
    ell = fit.ell_for_rms(DISCREPANCY_FACTOR * sigma)
    # 2. The tolerance caps it (bisection on the largest deviation).
    c = fit.coefficients(ell)
    residual = fit.residual(c)
    capped = bool(residual.max() > tol)
    if capped:
        lo, hi = 0.5 * fit.spacing, ell
        for _ in range(_BISECTION_STEPS):
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if fit.residual(fit.coefficients(mid)).max() <= tol else (lo, mid)
        ell = lo
        c = fit.coefficients(ell)
        residual = fit.residual(c)
        if residual.max() > tol:
            raise FitFailure(
                f"the points scatter by {sigma:.3g} m (noise level): no curve through their"
                f" scatter stays within the tolerance {tol:.3g} m of every point (the closest"
                f" is {residual.max():.3g} m off); allow a larger --tolerance (about 4 x the"
                " noise)"
            )
    # Widths on the same parameter, smoothed to their own noise level (at least as the line).
    wfits = [_LeastSquares(fit.u, widths[:, k], period, m) for k in (0, 1)]
    sigma_w = max(estimate_noise_1d(w_left), estimate_noise_1d(w_right))
    ell_w = max([ell] + [f.ell_for_rms(DISCREPANCY_FACTOR * sigma_w) for f in wfits])
    cw = np.column_stack([f.coefficients(ell_w) for f in wfits])
    # 3. Widths that would fold their boundary back: narrowed to FOLD_LIMIT of the room.
    spacing_out = sample_spacing_m or min(0.5 * fit.spacing, 0.1 * narrowest)
    samples = int(math.ceil(period / spacing_out))
    u_out = np.arange(samples) * (period / samples)
    xy_out = fit.basis.evaluate(c, u_out)
    d1 = fit.basis.evaluate(c, u_out, 1)
    normal = np.column_stack([-d1[:, 1], d1[:, 0]]) / np.linalg.norm(d1, axis=1)[:, None]
    w = np.maximum(fit.basis.evaluate(cw, u_out), 1e-3 * narrowest)
    step = np.linalg.norm(np.roll(xy_out, -1, axis=0) - xy_out, axis=1)
    narrowed = np.zeros(samples, dtype=bool)
    worst = 0.0
    for side, sign in ((0, 1.0), (1, -1.0)):
        reach = _reach(xy_out, sign * normal, w[:, side] / FOLD_LIMIT)
        limit = FOLD_LIMIT * reach
        folded = w[:, side] > limit * (1 + 1e-9)
        if folded.any() and not narrow:
            i = int(np.argmax(w[:, side] - limit))
            name = ("left", "right")[side]
            raise FitFailure(
                f"at s={_arc_length_at(fit.basis, c, u_out[i]):.2f} m the {name} boundary folds"
                f" over itself: the {name} width {w[i, side]:.3g} m is more than"
                f" {FOLD_LIMIT:g} x the room ({reach[i]:.3g} m) the fitted centerline leaves"
                " there (a corner tighter than the width). Smooth more (--smooth <noise m>, now"
                f" {sigma:.3g} m; --tolerance, now {tol:.3g} m) or let the import narrow the"
                " track there (without --no-narrow)"
            )
        worst = max(worst, float(np.max(w[:, side] - limit, where=folded, initial=0.0)))
        w[:, side] = np.minimum(w[:, side], limit)
        narrowed |= folded
    return CenterlineFit(
        xy=xy_out,
        w_left=w[:, 0],
        w_right=w[:, 1],
        noise_m=sigma,
        smoothing_length_m=ell,
        max_deviation_m=float(residual.max()),
        rms_deviation_m=fit.rms(residual),
        tolerance_m=tol,
        capped=capped,
        narrowed_length_m=float(step[narrowed].sum()),
        narrowed_max_m=worst,
    )


def _reach(xy: FloatArray, normal: FloatArray, width: FloatArray) -> FloatArray:
    """How far along its (one-sided) normal each point's boundary may lie before it folds back:
    the radius of the largest circle touching the centerline at the point from that side and
    passing through no other centerline point (the distance to the medial axis), capped at
    ``width``.

    From neighbours it is the radius of curvature; around a wall's vertex it is the distance to
    the vertex; between two close legs of the track, half their distance. The circle of radius
    ``r`` tangent at ``c_k`` through ``c_j`` has ``r = |d|^2 / (2 d . n_k)`` with ``d = c_j - c_k``;
    only points within ``2 * width`` can bring it below ``width``.
    """
    tree = cKDTree(xy)
    pairs = tree.query_pairs(2.0 * float(width.max()), output_type="ndarray")
    reach = width.copy()
    for k, j in (pairs.T, pairs[:, ::-1].T):
        d = xy[j] - xy[k]
        along = np.sum(d * normal[k], axis=1)
        ok = along > 1e-12
        radius = np.sum(d * d, axis=1)[ok] / (2.0 * along[ok])
        np.minimum.at(reach, k[ok], radius)
    return reach


__all__ = [
    "FOLD_LIMIT",
    "CenterlineFit",
    "FitFailure",
    "estimate_noise",
    "fit_centerline",
]
