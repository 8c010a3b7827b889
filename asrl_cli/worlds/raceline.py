"""Racelines: the minimum-curvature raceline of a track (osqp QP) and a velocity profile.

The raceline is the closed path ``p_i = c(s_i) + alpha_i n(s_i)`` through lateral offsets
``alpha_i`` at uniformly spaced centerline points, minimising the bending energy
``sum_i kappa_i^2 ds_i`` (~ integral of curvature squared) subject to staying ``margin_m`` inside
the boundaries. The discrete curvature is nonlinear in ``alpha``; it is linearised around the
current solution and the QP re-solved a few times (sequential minimum-curvature QP, as in
Heilmeier et al. 2019).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import ArrayLike

from asrl_cli.worlds.collision import CAR_WIDTH_M
from asrl_cli.worlds.track import ClosedSpline, FloatArray, periodic_table

if TYPE_CHECKING:
    from asrl_cli.worlds.track import Track

log = logging.getLogger(__name__)

# Default vehicle limits (F1TENTH-scale car); the racing layer normally passes its own.
A_LAT_MAX = 5.0
A_ACCEL_MAX = 3.0
A_BRAKE_MAX = 5.0
V_MAX = 8.0


# Weight of the trust region |z - z_last|^2 against the bending (both of order one after scaling).
PROXIMAL = 1e-3


class RacelineError(ValueError):
    """The raceline optimisation failed (e.g. the QP solver did not converge)."""


@dataclass(frozen=True)
class Raceline:
    """A closed reference path with a velocity profile, sampled at its own arc length ``s``.

    ``heading`` and ``curvature`` come from a periodic spline through the points.
    """

    s: FloatArray
    x: FloatArray
    y: FloatArray
    heading: FloatArray
    curvature: FloatArray
    v: FloatArray
    a: FloatArray
    length: float
    heading_convention: str | None = None  # of the imported file: "tangent" or "tum"
    s_track: FloatArray | None = None  # centerline s of each point, if built from a track
    ey: FloatArray | None = None  # lateral offset from the centerline, if built from a track
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def xy(self) -> FloatArray:
        """(n, 2) points."""
        return np.column_stack([self.x, self.y])

    @classmethod
    def from_points(
        cls,
        xy: ArrayLike,
        v: ArrayLike | None = None,
        a: ArrayLike | None = None,
        *,
        spacing_m: float = 0.2,
        **extra: Any,
    ) -> Raceline:
        """Raceline through given closed-loop points (kept as given).

        :param xy: (n, 2) points in driving order, no repeated closing point.
        :param v: (n,) speeds (default 0).
        :param a: (n,) longitudinal accelerations (default 0).
        :param spacing_m: knot spacing of the spline used for s, heading and curvature.
        :param extra: further dataclass fields (``heading_convention``, ``s_track``, ...).
        """
        pts = np.asarray(xy, dtype=float)
        spline = ClosedSpline(pts, spacing_m=spacing_m)
        s = spline.input_s
        zeros = np.zeros(len(pts))
        return cls(
            s=s,
            x=pts[:, 0].copy(),
            y=pts[:, 1].copy(),
            heading=spline.heading(s),
            curvature=spline.curvature(s),
            v=zeros if v is None else np.asarray(v, dtype=float),
            a=zeros.copy() if a is None else np.asarray(a, dtype=float),
            length=spline.length,
            **extra,
        )

    def velocity_at(self, s: ArrayLike) -> FloatArray:
        """Speed at raceline arc length(s), periodic linear interpolation.

        :param s: arc length(s) along the raceline.
        """
        knots, v = periodic_table(self.s, self.v, self.length)
        return np.interp(np.mod(s, self.length), knots, v)

    @property
    def lap_time(self) -> float:
        """Lap time of the velocity profile, s (inf if it stops somewhere)."""
        step = np.diff(np.append(self.s, self.length))
        v_mid = 0.5 * (self.v + np.roll(self.v, -1))
        return float(np.sum(step / v_mid)) if np.all(v_mid > 0) else math.inf


def bending_energy(xy: FloatArray) -> float:
    """Discrete ``sum kappa_i^2 ds_i`` (~ integral of curvature squared) of a closed polyline.

    :param xy: (n, 2) closed polyline, roughly uniformly spaced.
    """
    kappa, step = _discrete_curvature(xy)
    return float(np.sum(kappa**2 * step))


def _discrete_curvature(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    d1 = 0.5 * (np.roll(q, -1, axis=0) - np.roll(q, 1, axis=0))
    d2 = np.roll(q, -1, axis=0) - 2.0 * q + np.roll(q, 1, axis=0)
    speed = np.linalg.norm(d1, axis=1)
    return (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3, speed


def _curvature_jacobian(
    q: FloatArray, normals: FloatArray
) -> tuple[FloatArray, FloatArray, sp.csc_matrix]:
    """Discrete curvature of the closed polyline q, node spacing, and d kappa / d alpha.

    ``kappa_i`` uses the periodic central differences ``d1 = (q+ - q-)/2``, ``d2 = q+ - 2q + q-``
    (parametrisation-invariant); node j moves along ``normals[j]`` with its offset.
    """
    n = len(q)
    d1 = 0.5 * (np.roll(q, -1, axis=0) - np.roll(q, 1, axis=0))
    d2 = np.roll(q, -1, axis=0) - 2.0 * q + np.roll(q, 1, axis=0)
    sq = np.sum(d1 * d1, axis=1)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    kappa = cross / sq**1.5
    # Partial derivatives of kappa w.r.t. the components of d1 and d2.
    g1 = (
        np.column_stack([d2[:, 1], -d2[:, 0]]) / sq[:, None] ** 1.5
        - 3.0 * (cross / sq**2.5)[:, None] * d1
    )
    g2 = np.column_stack([-d1[:, 1], d1[:, 0]]) / sq[:, None] ** 1.5
    idx = np.arange(n)
    prev, nxt = (idx - 1) % n, (idx + 1) % n
    vals = np.concatenate(
        [
            np.sum((-0.5 * g1 + g2) * normals[prev], axis=1),
            np.sum(-2.0 * g2 * normals, axis=1),
            np.sum((0.5 * g1 + g2) * normals[nxt], axis=1),
        ]
    )
    jac = sp.csc_matrix((vals, (np.tile(idx, 3), np.concatenate([prev, idx, nxt]))), shape=(n, n))
    return kappa, np.sqrt(sq), jac


class _SequentialQP:
    """The minimum-curvature problem of one track: osqp set up once, re-solved in place.

    Each solve is the QP linearised at the last path, in the lifted form ``min sum_i w_i k_i^2``
    over offsets ``alpha`` and curvatures ``k`` with the equality ``k = kappa + J (alpha -
    alpha_last)``: the Hessian is diagonal and the constraint matrix has the sparsity of J
    (three entries a row), which osqp solves in a few hundred iterations at any track length,
    where the condensed Hessian ``J^T W J`` (a fourth difference, condition number ~ n^4) stalls
    on km-long tracks. Offsets are scaled by the half-width and curvatures by its inverse, so
    both are of order one; later solves update the matrices in place and start warm.
    """

    def __init__(self, center: FloatArray, normals: FloatArray, half_width: float):
        self.center, self.normals, self.half = center, normals, half_width
        self.n = len(center)
        self.solver: osqp.OSQP | None = None
        self.osqp_iterations = 0
        self.last_status = "not run"

    def energy(self, alpha: FloatArray) -> float:
        kappa, step, _ = _curvature_jacobian(
            self.center + alpha[:, None] * self.normals, self.normals
        )
        return float(np.sum(step * kappa**2))

    def step(
        self, alpha: FloatArray, lower: FloatArray, upper: FloatArray
    ) -> tuple[FloatArray | None, bool]:
        """One linearised solve from ``alpha``: (new offsets within the bounds, solved?)."""
        n, half = self.n, self.half
        kappa, step, jac = _curvature_jacobian(
            self.center + alpha[:, None] * self.normals, self.normals
        )
        # x = [z, q], alpha = half z, k = q / half:  min sum w q^2 + rho |z - z_last|^2
        #   s.t. q - half^2 J z = half (kappa - J alpha_last),  lower / half <= z <= upper / half
        # The proximal term is a trust region: the linearisation holds near the last path, and
        # an offset along a straight (which does not change its curvature) stays where it is.
        weights = 2.0 * step / float(np.mean(step))
        p_mat = sp.diags(np.concatenate([np.full(n, 2.0 * PROXIMAL), weights]), format="csc")
        q_vec = np.concatenate([-2.0 * PROXIMAL * alpha / half, np.zeros(n)])
        a_mat = sp.bmat(
            [[-(half * half) * jac, sp.identity(n)], [sp.identity(n), None]], format="csc"
        )
        rhs = half * (kappa - jac @ alpha)
        lo, hi = np.concatenate([rhs, lower / half]), np.concatenate([rhs, upper / half])
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(
                p_mat,
                q_vec,
                a_mat,
                lo,
                hi,
                verbose=False,
                eps_abs=1e-5,
                eps_rel=1e-5,
                max_iter=20000,
                polishing=True,
                warm_starting=True,
            )
        else:  # same sparsity: update in place, start from the last solution
            self.solver.update(
                q=q_vec, Px=sp.triu(p_mat, format="csc").data, Ax=a_mat.data, l=lo, u=hi
            )
            self.solver.warm_start(x=np.concatenate([alpha / half, half * kappa]))
        res = self.solver.solve(raise_error=False)  # the status is checked by the caller
        self.osqp_iterations += int(res.info.iter)
        self.last_status = str(res.info.status)
        if res.x is None or not np.all(np.isfinite(res.x[:n])):
            return None, False
        # An early-stopped iterate may leave the bounds a little: clipped, it is a valid path.
        solved = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        return np.clip(half * res.x[:n], lower, upper), solved

    def descend(
        self, alpha: FloatArray, lower: FloatArray, upper: FloatArray, iterations: int
    ) -> tuple[FloatArray, float, str, int]:
        """Re-linearise and solve until the bending stops falling by 0.1 %: (offsets, energy,
        status, solves); status is ``solved``, ``iterate`` (an unconverged osqp iterate was
        the best) or ``start`` (nothing bent less than ``alpha``)."""
        best_alpha, best = alpha, self.energy(alpha)
        status, solves = "start", 0
        while solves < iterations:
            solves += 1
            candidate, solved = self.step(best_alpha, lower, upper)
            if candidate is None:
                break
            energy = self.energy(candidate)
            if energy >= best:
                break  # no progress (an unconverged or over-long step): keep the best path
            gain = (best - energy) / best
            best_alpha, best = candidate, energy
            status = "solved" if solved else ("iterate" if status == "start" else status)
            if gain < 1e-3:
                break
        return best_alpha, best, status, solves


def _node_bounds(
    track: Track, s_nodes: FloatArray, margin_m: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Offset bounds of the nodes and the mask of nodes where the margin leaves no room.

    Each node keeps the margin from the narrowest width within half a node of it, so the path
    between the nodes stays clear where the width changes quickly (narrowed corners). Where the
    track is narrower than twice the margin, the node is held to the middle.
    """
    node_ds = track.length / len(s_nodes)
    sub = s_nodes[:, None] + (np.linspace(-0.5, 0.5, 9) * node_ds)[None, :]
    wl, wr = (w.min(axis=1) for w in track.widths(sub))
    lower, upper = -(wr - margin_m), wl - margin_m
    squeezed = lower > upper
    middle = 0.5 * (wl - wr)
    return np.where(squeezed, middle, lower), np.where(squeezed, middle, upper), squeezed


def _overshoot(
    track: Track, path: ClosedSpline, s_nodes: FloatArray, margin_m: float
) -> tuple[FloatArray, FloatArray]:
    """How far the path's points pass the margin, left and right, per nearest node."""
    s_track, ey = track.to_frenet(path.nodes)
    wl, wr = track.widths(s_track)
    node = np.rint(s_track / (track.length / len(s_nodes))).astype(np.intp) % len(s_nodes)
    left, right = np.zeros(len(s_nodes)), np.zeros(len(s_nodes))
    np.maximum.at(left, node, ey - (wl - margin_m))
    np.maximum.at(right, node, -(wr - margin_m) - ey)
    return left, right


def min_curvature_raceline(
    track: Track,
    margin_m: float,
    *,
    spacing_m: float | None = None,
    iterations: int = 12,
    out_spacing_m: float | None = None,
    a_lat_max: float = A_LAT_MAX,
    a_long_accel_max: float = A_ACCEL_MAX,
    a_long_brake_max: float = A_BRAKE_MAX,
    v_max: float = V_MAX,
) -> Raceline:
    """Minimum-curvature raceline of a track with a velocity profile; never fails on a valid
    track (``info["status"]`` says how it was found).

    The sequential QP (:class:`_SequentialQP`) bends the path through offsets at uniformly
    spaced nodes. The path between the nodes is a cubic spline, which can pass an apex node by
    ~1 cm: where it does, those nodes' bounds are tightened by the excess and the QP resumes
    warm (at most 3 times), so the returned path keeps the margin everywhere.

    Where osqp stops early, its iterate is used (clipped to the bounds, so it stays inside the
    track) if it bends less than the centerline; if no solve gives such a path, the raceline is
    the centerline itself. Both are logged as warnings, with ``info["status"]`` ``iterate`` or
    ``centerline`` (else ``solved``). Where the track is narrower than twice the margin, the
    raceline keeps to the middle (a warning too; ``info["squeezed_m"]`` says over how long).

    :param track: the track.
    :param margin_m: clearance kept from each boundary (e.g. half the car width plus safety).
    :param spacing_m: spacing of the optimisation nodes along the centerline (default 0.75 m,
        times the track's ``size_factor``: the raceline bends on the scale of the width).
    :param iterations: QP solves, each re-linearising the curvature around the last solution.
    :param out_spacing_m: spacing of the returned raceline points (default: the track's knots).
    :param a_lat_max: lateral acceleration limit for the velocity profile, m/s^2.
    :param a_long_accel_max: longitudinal acceleration limit, m/s^2.
    :param a_long_brake_max: braking limit (positive), m/s^2.
    :param v_max: top speed, m/s.
    """
    t0 = time.perf_counter()
    spacing = spacing_m if spacing_m is not None else 0.75 * track.size_factor
    out_spacing = out_spacing_m if out_spacing_m is not None else track.spline.spacing
    n = max(int(round(track.length / spacing)), 16)
    s_nodes = np.arange(n) * (track.length / n)
    center, normals = track.position(s_nodes), track.normal(s_nodes)
    lower, upper, squeezed = _node_bounds(track, s_nodes, margin_m)
    if squeezed.any():
        wl, wr = track.widths(s_nodes)
        i = int(np.argmin(wl + wr))
        log.warning(
            "%s: margin %g m leaves no room where the track is narrower than %g m (%.1f m of"
            " it, narrowest %.2f m at s=%.1f m): the raceline keeps to the middle there",
            track.name,
            margin_m,
            2 * margin_m,
            float(squeezed.sum() * track.length / n),
            float(wl[i] + wr[i]),
            float(s_nodes[i]),
        )
    qp = _SequentialQP(center, normals, 0.5 * float(np.mean(upper - lower)) + margin_m)
    start = np.clip(np.zeros(n), lower, upper)
    centerline_energy = qp.energy(start)
    alpha, energy, status, solves = qp.descend(start, lower, upper, max(int(iterations), 1))
    tightened = 0
    for _ in range(3):
        path = ClosedSpline(center + alpha[:, None] * normals, spacing_m=out_spacing)
        left, right = _overshoot(track, path, s_nodes, margin_m)
        if max(left.max(), right.max()) <= 1e-4 * track.size_factor or status == "start":
            break
        tightened += 1
        grow = 1.5  # a little beyond the excess: tightening moves the bulge too
        upper = np.maximum(upper - grow * np.maximum(left, 0.0), lower)
        lower = np.minimum(lower + grow * np.maximum(right, 0.0), upper)
        alpha = np.clip(alpha, lower, upper)
        alpha, energy, resumed, more = qp.descend(alpha, lower, upper, max(int(iterations), 1))
        solves += more
    if status == "iterate":
        log.warning(
            "%s: the minimum-curvature QP did not converge (osqp: %s); using its last iterate,"
            " which bends less than the centerline",
            track.name,
            qp.last_status,
        )
    elif status == "start":
        log.warning(
            "%s: %s; the raceline is the centerline",
            track.name,
            f"the minimum-curvature QP did not converge (osqp: {qp.last_status})"
            if qp.last_status != "solved"
            else "no path within the margin bends less than the centerline",
        )
    status = "centerline" if status == "start" else status
    solve_s = time.perf_counter() - t0
    s = np.arange(path.n_nodes) * path.spacing
    xy = path.nodes
    kappa = path.curvature(s)
    v, a = velocity_profile(
        s, kappa, a_lat_max, a_long_accel_max, a_long_brake_max, v_max, length=path.length
    )
    s_track, ey = track.to_frenet(xy)
    return Raceline(
        s=s,
        x=xy[:, 0],
        y=xy[:, 1],
        heading=path.heading(s),
        curvature=kappa,
        v=v,
        a=a,
        length=path.length,
        s_track=s_track,
        ey=ey,
        info={
            "status": status,
            "margin_m": margin_m,
            "nodes": n,
            "iterations": solves,
            "osqp_iterations": qp.osqp_iterations,
            "tightened": tightened,
            "solve_time_s": solve_s,
            "bending_energy": energy,
            "centerline_bending_energy": centerline_energy,
            "squeezed_m": float(squeezed.sum() * track.length / n),
            "alpha": alpha,
            "alpha_bounds": (lower, upper),
            "s_nodes": s_nodes,
        },
    )


def given_raceline(
    track: Track,
    *,
    a_lat_max: float = A_LAT_MAX,
    a_long_accel_max: float = A_ACCEL_MAX,
    a_long_brake_max: float = A_BRAKE_MAX,
    v_max: float = V_MAX,
) -> Raceline:
    """The raceline that came with a track file, as given: its points, and its speeds if it has
    them (else timed by :func:`velocity_profile` with these limits).

    ``info["clearance_min_m"]`` is its smallest distance to a boundary (negative: it leaves the
    track somewhere), logged as a warning below half the F1TENTH car width.

    :param track: a track with a given raceline (``track.raceline``).
    """
    given = track.raceline
    if given is None:
        raise ValueError(f"track {track.name!r} has no given raceline")
    line = Raceline.from_points(given.xy, spacing_m=track.spline.spacing)
    if given.v is None:
        v, a = velocity_profile(
            line.s,
            line.curvature,
            a_lat_max,
            a_long_accel_max,
            a_long_brake_max,
            v_max,
            length=line.length,
        )
    else:
        v = np.asarray(given.v, dtype=float)
        a = (np.roll(v, -1) ** 2 - v**2) / (2.0 * np.diff(np.append(line.s, line.length)))
    s_track, ey = track.to_frenet(line.xy)
    wl, wr = track.widths(s_track)
    clearance = float(np.min(np.minimum(wl - ey, wr + ey)))
    if clearance < 0.5 * CAR_WIDTH_M * track.size_factor:
        log.warning(
            "%s: the given raceline (%s) comes within %.3g m of a boundary: cars that follow it"
            " may touch the wall",
            track.name,
            given.source,
            clearance,
        )
    return Raceline(
        s=line.s,
        x=line.x,
        y=line.y,
        heading=line.heading,
        curvature=line.curvature,
        v=v,
        a=a,
        length=line.length,
        s_track=s_track,
        ey=ey,
        info={
            "status": "given" if given.v is not None else "given, timed",
            "source": given.source,
            "clearance_min_m": clearance,
            "solve_time_s": 0.0,
            "iterations": 0,
            "nodes": len(line.s),
        },
    )


def raceline_for(track: Track, margin_m: float, **limits: float) -> Raceline:
    """The raceline a track is raced on: the one given with it, else its minimum-curvature
    raceline with ``margin_m`` clearance.

    :param track: the track.
    :param margin_m: clearance of a computed raceline from the boundaries.
    :param limits: vehicle limits (``a_lat_max``, ``a_long_accel_max``, ``a_long_brake_max``,
        ``v_max``) for the velocity profile.
    """
    if track.raceline is not None:
        return given_raceline(track, **limits)
    return min_curvature_raceline(track, margin_m, **limits)


def velocity_profile(
    s: ArrayLike,
    kappa: ArrayLike,
    a_lat_max: float,
    a_long_accel_max: float,
    a_long_brake_max: float,
    v_max: float,
    *,
    length: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Closed-loop speed profile from a forward (acceleration) and backward (braking) pass.

    Limits are combined by a friction ellipse: with lateral acceleration ``v^2 |kappa|``, the
    available longitudinal acceleration is ``a_long_max * sqrt(1 - (v^2 |kappa| / a_lat_max)^2)``.
    Both passes start at the slowest corner and run over two laps, so the profile is consistent
    across the start/finish seam.

    :param s: (n,) increasing arc lengths of a closed path.
    :param kappa: (n,) curvature at ``s``, 1/m.
    :param a_lat_max: lateral acceleration limit, m/s^2.
    :param a_long_accel_max: longitudinal acceleration limit, m/s^2.
    :param a_long_brake_max: braking deceleration limit (positive), m/s^2.
    :param v_max: top speed, m/s.
    :param length: loop length (default ``s[-1]`` plus the mean spacing).
    :return: ``(v, a)``: speeds (m/s) and the longitudinal acceleration from each point to the next.
    """
    s_arr = np.asarray(s, dtype=float)
    k_abs = np.abs(np.asarray(kappa, dtype=float))
    n = len(s_arr)
    total = length if length is not None else s_arr[-1] + (s_arr[-1] - s_arr[0]) / (n - 1)
    step = np.diff(np.append(s_arr, s_arr[0] + total))
    v_lat = np.minimum(np.sqrt(a_lat_max / np.maximum(k_abs, 1e-12)), v_max)
    start = int(np.argmin(v_lat))
    # Python floats: the passes are sequential and this is ~10x faster than numpy scalars.
    v2 = (v_lat**2).tolist()
    kl = (k_abs / a_lat_max).tolist()
    st = step.tolist()
    for k in range(2 * n):
        i = (start + k) % n
        j = (i + 1) % n
        avail = a_long_accel_max * math.sqrt(max(0.0, 1.0 - (v2[i] * kl[i]) ** 2))
        v2[j] = min(v2[j], v2[i] + 2.0 * avail * st[i])
    for k in range(2 * n):
        j = (start - k) % n
        i = (j - 1) % n
        avail = a_long_brake_max * math.sqrt(max(0.0, 1.0 - (v2[j] * kl[j]) ** 2))
        v2[i] = min(v2[i], v2[j] + 2.0 * avail * st[i])
    vsq = np.asarray(v2)
    accel = (np.roll(vsq, -1) - vsq) / (2.0 * step)
    return np.sqrt(vsq), accel


__all__ = [
    "Raceline",
    "RacelineError",
    "bending_energy",
    "given_raceline",
    "min_curvature_raceline",
    "raceline_for",
    "velocity_profile",
]
