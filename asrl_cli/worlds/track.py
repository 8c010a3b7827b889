"""Closed racing track: periodic arc-length spline centerline, widths, Frenet frame, boundaries.

The centerline is a periodic cubic spline ``p(s)`` whose parameter is (to < 1e-4 relative)
the true arc length ``s`` in ``[0, length)``, so ``s`` can be used directly as the Frenet
longitudinal coordinate and there is no kink or jump at the start/finish seam. Lateral
offsets ``ey`` are positive to the left of the driving direction.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree
from shapely.geometry import LinearRing, Polygon
from shapely.validation import explain_validity

from asrl_cli.scenario.limits import MAX_TRACK_LENGTH_M

FloatArray = NDArray[np.float64]

# Gauss-Legendre nodes on [-1, 1]: the speed |p'(u)| of a cubic is smooth, so 8 nodes per spline
# interval integrate arc length to ~1e-12 relative.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


# Tracks up to this total width (F1TENTH: 2.2 m) use the default sampling; wider ones scale it.
REFERENCE_WIDTH_M = 2.5


class TrackError(ValueError):
    """A track file or polyline that cannot describe a drivable closed track."""


@dataclass(frozen=True)
class GivenRaceline:
    """A raceline that comes with a track file: its points in driving order and, if the file
    has them, its speeds (None: the racing layer times it with its velocity profile)."""

    xy: FloatArray
    v: FloatArray | None
    source: str

    def reversed(self) -> GivenRaceline:
        """The same path driven the other way (speeds dropped: braking becomes accelerating)."""
        idx = (-np.arange(len(self.xy))) % len(self.xy)
        return GivenRaceline(self.xy[idx], None, self.source)


def _interval_lengths(cs: CubicSpline, knots: FloatArray) -> FloatArray:
    """Arc length of each spline interval ``[knots[k], knots[k+1]]`` by Gauss-Legendre."""
    mid = 0.5 * (knots[:-1] + knots[1:])
    half = 0.5 * (knots[1:] - knots[:-1])
    u = mid[:, None] + half[:, None] * _GL_X
    speed = np.linalg.norm(cs(u, 1), axis=-1)
    return half * (speed @ _GL_W)


def _invert_arclength(
    cs: CubicSpline, knots: FloatArray, cum: FloatArray, targets: FloatArray
) -> FloatArray:
    """Spline parameters ``u`` at which the cumulative arc length equals ``targets``."""
    k = np.clip(np.searchsorted(cum, targets, side="right") - 1, 0, len(knots) - 2)
    a, b = knots[k], knots[k + 1]
    u = a + (targets - cum[k]) / (cum[k + 1] - cum[k]) * (b - a)
    for _ in range(4):  # Newton on arc(a -> u) = target - cum[k]; converges in 2-3 steps
        mid, half = 0.5 * (a + u), 0.5 * (u - a)
        speed = np.linalg.norm(cs(mid[:, None] + half[:, None] * _GL_X, 1), axis=-1)
        residual = cum[k] + half * (speed @ _GL_W) - targets
        u = np.clip(u - residual / np.linalg.norm(cs(u, 1), axis=-1), a, b)
    return u


def _periodic_spline(u: FloatArray, xy: FloatArray, period: float) -> CubicSpline:
    """Periodic cubic spline through closed-loop nodes ``xy`` at parameters ``u`` (u[0] = 0)."""
    return CubicSpline(np.append(u, period), np.vstack([xy, xy[:1]]), bc_type="periodic", axis=0)


def drop_duplicate_points(xy: FloatArray, rel_tol: float = 1e-3) -> NDArray[np.bool_]:
    """Mask of points to keep so no two cyclically consecutive points coincide.

    Removes a repeated closing point and consecutive duplicates; "coincide" means closer than
    ``rel_tol`` times the median spacing.

    :param xy: (n, 2) closed polyline.
    :param rel_tol: tolerance relative to the median point spacing.
    :return: boolean mask of length n.
    """
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    tol = rel_tol * float(np.median(step)) if step.size else 0.0
    keep = np.ones(len(xy), dtype=bool)
    keep[1:] = step > tol
    last = np.flatnonzero(keep)[-1]
    if last > 0 and np.linalg.norm(xy[last] - xy[0]) <= tol:
        keep[last] = False
    return keep


def periodic_table(
    s: FloatArray, values: FloatArray, period: float
) -> tuple[FloatArray, FloatArray]:
    """Knots and values of a periodic linear interpolant, extended by one knot on each side, so
    that ``np.interp(np.mod(x, period), knots, values[k])`` equals ``np.interp(x, s, values[k],
    period=period)`` without its per-call sort.

    :param s: (m,) increasing knots within ``[0, period)``.
    :param values: (m,) or (k, m) values at the knots.
    :param period: the period.
    """
    v = np.atleast_2d(values)
    knots = np.concatenate([[s[-1] - period], s, [s[0] + period]])
    ext = np.concatenate([v[:, -1:], v, v[:, :1]], axis=1)
    return knots, ext.reshape(*np.shape(values)[:-1], len(knots))


class ClosedSpline:
    """Periodic cubic spline ``p(s)`` of a closed curve over its arc length ``s``.

    The knots are uniform in ``s`` (spacing ``spacing``), so evaluation is a direct index
    computation and fully vectorised.
    """

    def __init__(self, xy: ArrayLike, *, spacing_m: float = 0.2, max_iterations: int = 4):
        """Fit a closed curve through points.

        :param xy: (n, 2) points of a closed curve in order, without a repeated closing point.
        :param spacing_m: target knot spacing of the arc-length spline.
        :param max_iterations: re-parametrisation passes (stops early once s is arc length to
            1e-7 relative).
        """
        pts = np.asarray(xy, dtype=float)
        chord = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
        knots = np.concatenate([[0.0], np.cumsum(chord)])
        cs = _periodic_spline(knots[:-1], pts, float(knots[-1]))
        n_nodes = 0
        input_s = knots[:-1]
        for _ in range(max(1, max_iterations)):
            seg = _interval_lengths(cs, knots)
            cum = np.concatenate([[0.0], np.cumsum(seg)])
            length = float(cum[-1])
            if n_nodes == 0:
                # Arc-length positions of the input points on the first (interpolating) spline.
                input_s = cum[:-1].copy()
                n_nodes = max(int(np.ceil(length / spacing_m)), 8)
            else:
                input_s = input_s * (length / self.length)
            s_nodes = np.arange(n_nodes) * (length / n_nodes)
            nodes = cs(_invert_arclength(cs, knots, cum, s_nodes))
            cs = _periodic_spline(s_nodes, nodes, length)
            knots = np.append(s_nodes, length)
            self.length = length
            true_cum = np.concatenate([[0.0], np.cumsum(_interval_lengths(cs, knots))])
            self.arclength_error = float(np.max(np.abs(true_cum - knots)) / length)
            if self.arclength_error < 1e-7:
                break
        self.n_nodes = n_nodes
        self.spacing = self.length / n_nodes
        self.nodes: FloatArray = nodes
        self.input_s: FloatArray = input_s
        # Row k holds the x then y coefficients of interval k, highest power first: one gather
        # per evaluation.
        self._c: FloatArray = np.ascontiguousarray(
            np.concatenate([cs.c[:, :, 0].T, cs.c[:, :, 1].T], axis=1)
        )

    def wrap(self, s: ArrayLike) -> FloatArray:
        """Map ``s`` into ``[0, length)``.

        :param s: arc length(s), any real value.
        :return: wrapped arc length(s), same shape.
        """
        r = np.mod(np.asarray(s, dtype=float), self.length)
        return np.where(r >= self.length, r - self.length, r)[()]  # mod can round up to length

    def _local(self, s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Coefficient rows (..., 8) and local parameter t of each s."""
        sw = self.wrap(s)
        i = np.minimum((sw * (1.0 / self.spacing)).astype(np.intp), self.n_nodes - 1)
        return self._c[i], sw - i * self.spacing

    def eval_xy(self, s: ArrayLike, order: int = 2) -> list[FloatArray]:
        """Components ``[x, y, x', y', x'', y'']`` (up to ``order``) at s, each of shape s.shape.

        :param s: arc length(s).
        :param order: highest derivative (0, 1 or 2).
        """
        c, t = self._local(s)
        out: list[FloatArray] = []
        for k in range(order + 1):
            for off in (0, 4):  # x, then y
                a3, a2, a1 = c[..., off], c[..., off + 1], c[..., off + 2]
                if k == 0:
                    out.append(((a3 * t + a2) * t + a1) * t + c[..., off + 3])
                elif k == 1:
                    out.append((3.0 * a3 * t + 2.0 * a2) * t + a1)
                else:
                    out.append(6.0 * a3 * t + 2.0 * a2)
        return out

    def position(self, s: ArrayLike) -> FloatArray:
        """Points ``p(s)``, shape ``s.shape + (2,)``.

        :param s: arc length(s).
        """
        return np.stack(self.eval_xy(s, 0), axis=-1)

    def derivatives(self, s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``p(s)``, ``p'(s)`` and ``p''(s)`` in one pass, each of shape ``s.shape + (2,)``.

        :param s: arc length(s).
        """
        x, y, dx, dy, ddx, ddy = self.eval_xy(s, 2)
        return np.stack([x, y], -1), np.stack([dx, dy], -1), np.stack([ddx, ddy], -1)

    def heading(self, s: ArrayLike) -> FloatArray:
        """Tangent heading in (-pi, pi] from the derivative (no angle averaging).

        :param s: arc length(s).
        """
        _, _, dx, dy = self.eval_xy(s, 1)
        return np.arctan2(dy, dx)

    def curvature(self, s: ArrayLike) -> FloatArray:
        """Signed curvature (positive turning left), 1/m.

        :param s: arc length(s).
        """
        _, _, dx, dy, ddx, ddy = self.eval_xy(s, 2)
        return (dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3

    def normal(self, s: ArrayLike) -> FloatArray:
        """Unit left normal, shape ``s.shape + (2,)``.

        :param s: arc length(s).
        """
        _, _, dx, dy = self.eval_xy(s, 1)
        speed = np.hypot(dx, dy)
        return np.stack([-dy / speed, dx / speed], axis=-1)


_LOCATION = re.compile(r"\[\s*([-+0-9.eE]+)\s+([-+0-9.eE]+)")


def _ring_defect(ring: LinearRing) -> tuple[float, float]:
    """Approximate location of a ring's self-intersection (NaN if GEOS does not say)."""
    m = _LOCATION.search(explain_validity(Polygon(ring)))
    return (float(m.group(1)), float(m.group(2))) if m else (float("nan"), float("nan"))


class Track:
    """A closed race track with a periodic arc-length centerline and left/right widths.

    ``s`` is the arc length along the centerline from the first input point, in ``[0, length)``;
    ``ey`` is the lateral offset, positive to the left of the driving direction.
    """

    def __init__(
        self,
        xy: ArrayLike,
        w_left: ArrayLike,
        w_right: ArrayLike,
        *,
        name: str = "track",
        source: str | None = None,
        node_spacing_m: float | None = None,
        table_spacing_m: float | None = None,
        search_spacing_m: float | None = None,
        meta: dict[str, Any] | None = None,
        raceline: GivenRaceline | None = None,
    ):
        """Build and validate a track from a closed polyline.

        :param xy: (n, 2) centerline points in driving order; the loop is closed implicitly
            (a repeated closing point is dropped).
        :param w_left: (n,) or scalar distance from the centerline to the left boundary, m.
        :param w_right: (n,) or scalar distance to the right boundary, m.
        :param name: track name.
        :param source: where the track came from (file path); prefixes error messages.
        :param node_spacing_m: knot spacing of the centerline spline (default 0.2 m, times
            :attr:`size_factor` on tracks wider than 2.5 m).
        :param table_spacing_m: spacing of the dense samples that make the boundary geometry
            (default 0.05 m, scaled the same way).
        :param search_spacing_m: spacing of the nearest-point search table (default 0.2 m,
            scaled the same way).
        :param meta: free-form information (e.g. the closure report of authored tracks).
        :param raceline: a raceline given with the track (its file's ``raceline:`` key).
        :raises TrackError: if the polyline cannot be a valid closed track.
        """
        self.name = name
        self.source = source
        self.meta: dict[str, Any] = dict(meta or {})
        self._where = source or f"track {name!r}"
        pts = np.asarray(xy, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise TrackError(f"{self._where}: points must have shape (n, 2), got {pts.shape}")
        wl = np.broadcast_to(np.asarray(w_left, dtype=float), (len(pts),)).copy()
        wr = np.broadcast_to(np.asarray(w_right, dtype=float), (len(pts),)).copy()
        if not (np.isfinite(pts).all() and np.isfinite(wl).all() and np.isfinite(wr).all()):
            raise TrackError(f"{self._where}: points and widths must be finite numbers")
        for side, w in (("left", wl), ("right", wr)):
            bad = np.flatnonzero(w <= 0.0)
            if bad.size:
                raise TrackError(
                    f"{self._where}: {side} width must be > 0 (point {bad[0]} has {w[bad[0]]:g} m)"
                )
        keep = drop_duplicate_points(pts) if len(pts) > 1 else np.ones(len(pts), bool)
        pts, wl, wr = pts[keep], wl[keep], wr[keep]
        if len(pts) < 4:
            raise TrackError(
                f"{self._where}: a closed track needs at least 4 distinct points, got {len(pts)}"
            )
        self.raceline = raceline
        # Sampling scales with the width: a 12 m wide full-scale circuit needs no 5 cm tables.
        self.size_factor = max(1.0, float(np.min(wl + wr)) / REFERENCE_WIDTH_M)
        node_spacing_m = node_spacing_m or 0.2 * self.size_factor
        table_spacing_m = table_spacing_m or 0.05 * self.size_factor
        search_spacing_m = search_spacing_m or 0.2 * self.size_factor
        loop_m = float(np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1).sum())
        if loop_m > MAX_TRACK_LENGTH_M:
            raise TrackError(
                f"{self._where}: the centerline is {loop_m:,.0f} m long; at most "
                f"{MAX_TRACK_LENGTH_M:,.0f} m are allowed (the geometry tables sample it every "
                f"{table_spacing_m:g} m)"
            )
        self._spline = ClosedSpline(pts, spacing_m=node_spacing_m)
        # Widths as periodic linear interpolants, wrapped once here: np.interp(period=...)
        # sorts its table on every call.
        self._width_s, self._width_lr = periodic_table(
            self._spline.input_s, np.stack([wl, wr]), self._spline.length
        )
        n_table = max(int(np.ceil(self.length / table_spacing_m)), 16)
        self._dt = self.length / n_table
        self.table_s: FloatArray = np.arange(n_table) * self._dt
        self.table_xy: FloatArray = self._spline.position(self.table_s)
        # Nearest-point search uses a coarser table (about the knot spacing); Newton steps on the
        # spline then make the foot point exact.
        n_search = max(int(np.ceil(self.length / search_spacing_m)), 16)
        self._search_ds = self.length / n_search
        self._search_s = np.arange(n_search) * self._search_ds
        self._search_xy = self._spline.position(self._search_s)
        self._tree = cKDTree(self._search_xy)
        self._search_wmax = np.maximum(*self.widths(self._search_s))
        self._table_wl, self._table_wr = self.widths(self.table_s)
        normal = self._spline.normal(self.table_s)
        self._left_xy = self.table_xy + self._table_wl[:, None] * normal
        self._right_xy = self.table_xy - self._table_wr[:, None] * normal
        self.left_boundary = LinearRing(self._left_xy)
        self.right_boundary = LinearRing(self._right_xy)
        area2 = np.sum(
            self.table_xy[:, 0] * np.roll(self.table_xy[:, 1], -1)
            - np.roll(self.table_xy[:, 0], -1) * self.table_xy[:, 1]
        )
        self.is_ccw = bool(area2 > 0.0)
        # Driving counter-clockwise, the left boundary is the inner one (the hole).
        outer, inner = (
            (self._right_xy, self._left_xy) if self.is_ccw else (self._left_xy, self._right_xy)
        )
        self.drivable_area = Polygon(outer, [inner])
        self._validate()

    # ------------------------------------------------------------------ construction helpers
    def reverse(self) -> Track:
        """The same track driven in the opposite direction, starting at the same point.

        :return: a new Track with ``s' = length - s`` and left/right widths swapped.
        """
        idx = (-np.arange(len(self.table_s))) % len(self.table_s)
        return Track(
            self.table_xy[idx],
            self._table_wr[idx],
            self._table_wl[idx],
            name=self.name,
            source=self.source,
            node_spacing_m=self._spline.spacing,
            table_spacing_m=self._dt,
            search_spacing_m=self._search_ds,
            meta={**self.meta, "reversed": not self.meta.get("reversed", False)},
            raceline=self.raceline.reversed() if self.raceline is not None else None,
        )

    def _validate(self) -> None:
        w = self._where
        kappa = self.curvature(self.table_s)
        inner = np.where(kappa > 0.0, self._table_wl, self._table_wr)
        fold = np.abs(kappa) * inner
        i = int(np.argmax(fold))
        if fold[i] >= 1.0:
            side = "left" if kappa[i] > 0 else "right"
            raise TrackError(
                f"{w}: radius of curvature {1.0 / abs(kappa[i]):.3g} m at s={self.table_s[i]:.2f} m"
                f" is smaller than the {side} (inner) width {inner[i]:.3g} m: the {side}"
                " boundary folds over itself; give the corner a larger radius or the track a"
                " narrower width there (`asrl track import` smooths a measured centerline and"
                " narrows such corners)"
            )
        center = LinearRing(self.table_xy)
        for label, ring in (
            ("centerline", center),
            ("left boundary", self.left_boundary),
            ("right boundary", self.right_boundary),
        ):
            if not ring.is_simple:
                x, y = _ring_defect(ring)
                raise TrackError(
                    f"{w}: the {label} crosses itself near ({x:.2f}, {y:.2f})"
                    " (figure-eight or overlapping track parts)"
                )
        if self.left_boundary.intersects(self.right_boundary):
            pt = self.left_boundary.intersection(self.right_boundary).representative_point()
            raise TrackError(
                f"{w}: the left and right boundaries intersect near ({pt.x:.2f}, {pt.y:.2f}):"
                " two parts of the track overlap"
            )
        if not self.drivable_area.is_valid:
            raise TrackError(f"{w}: invalid drivable area: {explain_validity(self.drivable_area)}")

    # ------------------------------------------------------------------ geometry along s
    @property
    def length(self) -> float:
        """Centerline length, m."""
        return self._spline.length

    @property
    def spline(self) -> ClosedSpline:
        """The centerline spline."""
        return self._spline

    def wrap_s(self, s: ArrayLike) -> FloatArray:
        """Map arc length(s) into ``[0, length)``.

        :param s: arc length(s), any real value.
        """
        return self._spline.wrap(s)

    def ds(self, s_a: ArrayLike, s_b: ArrayLike) -> FloatArray:
        """Signed along-track distance by which ``s_a`` is ahead of ``s_b``, in (-L/2, L/2].

        Seam-aware: ``ds(1.0, L - 1.0) == 2.0``.

        :param s_a: arc length(s) of the first car(s).
        :param s_b: arc length(s) of the second car(s).
        """
        half = 0.5 * self.length
        d = np.asarray(s_a, dtype=float) - np.asarray(s_b, dtype=float)
        return half - np.mod(half - d, self.length)

    def position(self, s: ArrayLike) -> FloatArray:
        """Centerline points, shape ``s.shape + (2,)``.

        :param s: arc length(s).
        """
        return self._spline.position(s)

    def heading(self, s: ArrayLike) -> FloatArray:
        """Centerline heading in (-pi, pi], from the spline derivative.

        :param s: arc length(s).
        """
        return self._spline.heading(s)

    def curvature(self, s: ArrayLike) -> FloatArray:
        """Signed centerline curvature, positive turning left, 1/m.

        :param s: arc length(s).
        """
        return self._spline.curvature(s)

    def normal(self, s: ArrayLike) -> FloatArray:
        """Unit left normal of the centerline, shape ``s.shape + (2,)``.

        :param s: arc length(s).
        """
        return self._spline.normal(s)

    def widths(self, s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left and right widths (periodic linear interpolation of the input widths).

        :param s: arc length(s).
        :return: ``(w_left, w_right)``, each of shape ``s.shape``.
        """
        sw = self.wrap_s(s)
        wl = np.interp(sw, self._width_s, self._width_lr[0])
        wr = np.interp(sw, self._width_s, self._width_lr[1])
        return wl, wr

    @property
    def min_radius(self) -> float:
        """Smallest radius of curvature of the centerline, m."""
        return float(1.0 / np.max(np.abs(self.curvature(self.table_s))))

    def summary(self) -> dict[str, Any]:
        """Key figures: length, width range, min radius, direction, closure report."""
        total = self._table_wl + self._table_wr
        return {
            "name": self.name,
            "length_m": self.length,
            "width_total_m": (float(total.min()), float(total.max())),
            "min_radius_m": self.min_radius,
            "direction": "ccw" if self.is_ccw else "cw",
            **self.meta,
        }

    # ------------------------------------------------------------------ Frenet frame
    def to_frenet(
        self,
        xy: ArrayLike,
        s_hint: ArrayLike | None = None,
        *,
        window_m: float = 2.0,
        newton_steps: int = 2,
    ) -> tuple[FloatArray, FloatArray]:
        """Frenet coordinates of Cartesian points.

        Without a hint the nearest point of a centerline table is found globally (k-d tree).
        With a hint (e.g. the car's previous ``s``) only the table within ``window_m`` of the
        hint is searched, so a car never jumps to a nearby other part of the track. A hint is
        treated as stale, and that point searched globally, if the best candidate lies on the
        window's edge or the point is farther than ``window_m`` outside the track there. Both
        are refined by Newton steps on the spline.

        :param xy: (n, 2) points (or a single (2,) point).
        :param s_hint: (n,) previous arc lengths, NaN for "no hint", or None.
        :param window_m: half-width of the search window around the hint, m.
        :param newton_steps: Newton refinements of the foot point.
        :return: ``(s, ey)`` with s in [0, length) and ey positive to the left.
        """
        p = np.asarray(xy, dtype=float)
        single = p.ndim == 1
        p = np.atleast_2d(p)
        px, py = p[:, 0], p[:, 1]
        s = self._table_search(p, s_hint, window_m)
        spline, clamp = self._spline, self._search_ds
        # Minimise |p - c(s)|^2 / 2. Steps are clamped to the table spacing so a poor Hessian near
        # a centre of curvature cannot throw the foot point to another part of the track.
        for _ in range(newton_steps):
            x, y, dx, dy, ddx, ddy = spline.eval_xy(s, 2)
            ex, ey = px - x, py - y
            speed2 = dx * dx + dy * dy
            hess = np.maximum(speed2 - ex * ddx - ey * ddy, 0.1 * speed2)
            s = s + np.clip((ex * dx + ey * dy) / hess, -clamp, clamp)
        s = self.wrap_s(s)
        x, y, dx, dy = spline.eval_xy(s, 1)
        lat = (dx * (py - y) - dy * (px - x)) / np.hypot(dx, dy)
        return (s[0], lat[0]) if single else (s, lat)

    def _table_search(self, p: FloatArray, s_hint: ArrayLike | None, window_m: float) -> FloatArray:
        if s_hint is None:
            return self._search_s[self._tree.query(p)[1]]
        n_table = len(self._search_s)
        hint = np.broadcast_to(np.asarray(s_hint, dtype=float), (len(p),))
        has = np.isfinite(hint)
        m = max(int(np.ceil(window_m / self._search_ds)), 1)
        j0 = np.rint(self.wrap_s(np.where(has, hint, 0.0)) / self._search_ds).astype(np.intp)
        cand = (j0[:, None] + np.arange(-m, m + 1)) % n_table
        diff = self._search_xy[cand] - p[:, None, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)
        k = np.argmin(d2, axis=1)
        best = cand[np.arange(len(p)), k]
        s = self._search_s[best]
        far = d2[np.arange(len(p)), k] > (self._search_wmax[best] + window_m) ** 2
        fallback = ~has | (k == 0) | (k == 2 * m) | far
        if fallback.any():
            s[fallback] = self._search_s[self._tree.query(p[fallback])[1]]
        return s

    def to_cartesian(self, s: ArrayLike, ey: ArrayLike) -> FloatArray:
        """Cartesian points of Frenet coordinates.

        :param s: (n,) arc lengths (any real value; wrapped).
        :param ey: (n,) lateral offsets, positive to the left.
        :return: (n, 2) points (``(2,)`` for scalar input).
        """
        s_arr, ey_arr = np.broadcast_arrays(np.asarray(s, float), np.asarray(ey, float))
        return self.position(s_arr) + ey_arr[..., None] * self.normal(s_arr)

    def contains(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether points lie inside the drivable area (boundaries included).

        :param xy: (n, 2) points.
        """
        pts = np.atleast_2d(np.asarray(xy, dtype=float))
        return shapely.covers(self.drivable_area, shapely.points(pts))

    def boundary_distance(self, xy: ArrayLike) -> FloatArray:
        """Euclidean distance of points to the nearest boundary.

        :param xy: (n, 2) points.
        """
        pts = shapely.points(np.atleast_2d(np.asarray(xy, dtype=float)))
        both = shapely.union(self.left_boundary, self.right_boundary)
        return shapely.distance(both, pts)

    def __repr__(self) -> str:
        return (
            f"Track(name={self.name!r}, length={self.length:.2f} m, "
            f"min_radius={self.min_radius:.2f} m)"
        )


__all__ = ["ClosedSpline", "GivenRaceline", "Track", "TrackError", "drop_duplicate_points"]
