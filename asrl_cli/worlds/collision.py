"""Exact, vectorised collision geometry for racing cars: footprints, car-car, car-boundary.

Cars are oriented rectangles (centre, heading, length along the heading, width across it).
Car-car overlap is a separating-axis test on whole arrays of pairs. Car-boundary clearance is the
exact Euclidean distance of each footprint rectangle to the left and right boundary polylines of
the track (the same polylines as ``Track.left_boundary`` / ``right_boundary``), computed as
segment-segment distances between the 4 footprint edges and the boundary segments near the car.
Shapely is not used here; the tests use it as the oracle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asrl_cli.worlds.track import FloatArray, Track

BoolArray = NDArray[np.bool_]

# F1TENTH car footprint (f110_gym vehicle params, reference notes §3.2).
CAR_LENGTH_M = 0.58
CAR_WIDTH_M = 0.31


def _cross(ax: ArrayLike, ay: ArrayLike, bx: ArrayLike, by: ArrayLike) -> FloatArray:
    return np.asarray(ax) * by - np.asarray(ay) * bx


def footprint_corners(
    x: ArrayLike,
    y: ArrayLike,
    psi: ArrayLike,
    length: ArrayLike = CAR_LENGTH_M,
    width: ArrayLike = CAR_WIDTH_M,
) -> FloatArray:
    """Corners of oriented rectangles, counter-clockwise from the front-right corner.

    :param x: centre x, any shape (broadcast with the other arguments).
    :param y: centre y.
    :param psi: heading, rad (the length axis points along it).
    :param length: extent along the heading, m.
    :param width: extent across the heading, m.
    :return: array of shape ``broadcast_shape + (4, 2)``: front-right, front-left, rear-left,
        rear-right.
    """
    x, y, psi, hl, hw = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (x, y, psi, length, width))
    )
    hl, hw = 0.5 * hl, 0.5 * hw
    c, s = np.cos(psi), np.sin(psi)
    # Body-frame corner signs (along, across), counter-clockwise.
    along = np.array([1.0, 1.0, -1.0, -1.0])
    across = np.array([-1.0, 1.0, 1.0, -1.0])
    lx = hl[..., None] * along
    ly = hw[..., None] * across
    cx = x[..., None] + c[..., None] * lx - s[..., None] * ly
    cy = y[..., None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([cx, cy], axis=-1)


def rectangles_overlap(
    centre_a: ArrayLike,
    psi_a: ArrayLike,
    centre_b: ArrayLike,
    psi_b: ArrayLike,
    length: ArrayLike = CAR_LENGTH_M,
    width: ArrayLike = CAR_WIDTH_M,
    length_b: ArrayLike | None = None,
    width_b: ArrayLike | None = None,
) -> BoolArray:
    """Separating-axis test for many pairs of oriented rectangles (touching counts as overlap).

    Two rectangles are disjoint iff their projections are disjoint on one of the four edge
    normals; with relative heading ``c = cos(psi_b - psi_a)``, ``s = sin(psi_b - psi_a)`` each
    projection radius is a closed form in the half extents, so the whole test is a few array ops.

    :param centre_a: (..., 2) centres of the first rectangles.
    :param psi_a: (...) their headings, rad.
    :param centre_b: (..., 2) centres of the second rectangles.
    :param psi_b: (...) their headings, rad.
    :param length: extent along the heading (of both, unless ``length_b`` is given), m.
    :param width: extent across the heading (of both, unless ``width_b`` is given), m.
    :param length_b: extent of the second rectangles along their heading, m.
    :param width_b: extent of the second rectangles across their heading, m.
    :return: bool array of the broadcast pair shape, True where the pair overlaps.
    """
    ca_, cb_ = np.asarray(centre_a, dtype=float), np.asarray(centre_b, dtype=float)
    dx, dy = cb_[..., 0] - ca_[..., 0], cb_[..., 1] - ca_[..., 1]
    pa, pb = np.asarray(psi_a, dtype=float), np.asarray(psi_b, dtype=float)
    la, wa = 0.5 * np.asarray(length, float), 0.5 * np.asarray(width, float)
    lb = la if length_b is None else 0.5 * np.asarray(length_b, float)
    wb = wa if width_b is None else 0.5 * np.asarray(width_b, float)
    cos_a, sin_a = np.cos(pa), np.sin(pa)
    cos_b, sin_b = np.cos(pb), np.sin(pb)
    c = np.abs(cos_a * cos_b + sin_a * sin_b)
    s = np.abs(sin_b * cos_a - cos_b * sin_a)
    # Offset of b's centre along a's axes (u along, v across) and along b's axes.
    du_a = np.abs(dx * cos_a + dy * sin_a)
    dv_a = np.abs(-dx * sin_a + dy * cos_a)
    du_b = np.abs(dx * cos_b + dy * sin_b)
    dv_b = np.abs(-dx * sin_b + dy * cos_b)
    separated = (
        (du_a > la + lb * c + wb * s)
        | (dv_a > wa + lb * s + wb * c)
        | (du_b > lb + la * c + wa * s)
        | (dv_b > wb + la * s + wa * c)
    )
    return ~separated


def pairwise_overlaps(
    poses: ArrayLike, length: float = CAR_LENGTH_M, width: float = CAR_WIDTH_M
) -> BoolArray:
    """Symmetric (n, n) matrix of car-car overlaps (diagonal False), one SAT call for all pairs.

    :param poses: (n, >=3) rows ``[x, y, psi, ...]``.
    :param length: car length, m.
    :param width: car width, m.
    """
    p = np.asarray(poses, dtype=float)
    n = len(p)
    i, j = np.triu_indices(n, k=1)
    hit = rectangles_overlap(p[i, :2], p[i, 2], p[j, :2], p[j, 2], length, width)
    out = np.zeros((n, n), dtype=bool)
    out[i, j] = hit
    out[j, i] = hit
    return out


def car_collisions(
    poses: ArrayLike, length: float = CAR_LENGTH_M, width: float = CAR_WIDTH_M
) -> BoolArray:
    """Whether each car overlaps any other car.

    :param poses: (n, >=3) rows ``[x, y, psi, ...]``.
    :param length: car length, m.
    :param width: car width, m.
    :return: (n,) bool.
    """
    return pairwise_overlaps(poses, length, width).any(axis=1)


def point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Euclidean distance of points to segments, broadcast over leading axes.

    :param p: (..., 2) points.
    :param a: (..., 2) segment starts.
    :param b: (..., 2) segment ends.
    """
    ex, ey = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    px, py = p[..., 0] - a[..., 0], p[..., 1] - a[..., 1]
    t = np.clip((px * ex + py * ey) / np.maximum(ex * ex + ey * ey, 1e-300), 0.0, 1.0)
    return np.hypot(px - t * ex, py - t * ey)


def segment_segment_distance(
    p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray
) -> FloatArray:
    """Exact distance between segments [p0, p1] and [q0, q1], broadcast over leading axes.

    Zero when they cross; otherwise the minimum of the four endpoint-to-segment distances (which
    also covers touching and collinear overlap, where an endpoint lies on the other segment).

    :param p0: (..., 2) first segment starts.
    :param p1: (..., 2) first segment ends.
    :param q0: (..., 2) second segment starts.
    :param q1: (..., 2) second segment ends.
    """
    rx, ry = p1[..., 0] - p0[..., 0], p1[..., 1] - p0[..., 1]
    sx, sy = q1[..., 0] - q0[..., 0], q1[..., 1] - q0[..., 1]
    o1 = _cross(rx, ry, q0[..., 0] - p0[..., 0], q0[..., 1] - p0[..., 1])
    o2 = _cross(rx, ry, q1[..., 0] - p0[..., 0], q1[..., 1] - p0[..., 1])
    o3 = _cross(sx, sy, p0[..., 0] - q0[..., 0], p0[..., 1] - q0[..., 1])
    o4 = _cross(sx, sy, p1[..., 0] - q0[..., 0], p1[..., 1] - q0[..., 1])
    crossing = (o1 * o2 < 0.0) & (o3 * o4 < 0.0)
    d = np.minimum(
        np.minimum(point_segment_distance(p0, q0, q1), point_segment_distance(p1, q0, q1)),
        np.minimum(point_segment_distance(q0, p0, p1), point_segment_distance(q1, p0, p1)),
    )
    return np.where(crossing, 0.0, d)


class TrackSegments:
    """The track's left and right boundary polylines as segment arrays, indexed by table s.

    Boundary vertex ``i`` of either side lies at centerline arc length ``track.table_s[i]``, so
    the segments near a car are a contiguous (cyclic) index window around the car's ``s``.
    """

    def __init__(self, track: Track):
        """Copy the boundary polylines of a track.

        :param track: the track (its ``left_boundary`` / ``right_boundary`` rings are used).
        """
        self.track = track
        rings = [
            np.asarray(r.coords, dtype=float) for r in (track.left_boundary, track.right_boundary)
        ]
        if rings[0].shape != rings[1].shape or len(rings[0]) != len(track.table_s) + 1:
            raise ValueError("boundary rings are not sampled on the track's table")
        # (2 sides, n segments, 2): side 0 = left, side 1 = right; ring coords repeat the start.
        self.start: FloatArray = np.stack([r[:-1] for r in rings])
        self.end: FloatArray = np.stack([r[1:] for r in rings])
        self.n_segments = self.start.shape[1]
        self.spacing_m = track.length / self.n_segments

    def window(self, s: ArrayLike, half_window_m: float) -> NDArray[np.intp]:
        """Segment indices within ``half_window_m`` of arc lengths ``s`` (cyclic).

        :param s: (n,) centerline arc lengths.
        :param half_window_m: half-width of the window along the track, m.
        :return: (n, 2 m + 1) indices.
        """
        m = int(np.ceil(half_window_m / self.spacing_m))
        i0 = np.floor(self.track.wrap_s(np.asarray(s, float)) / self.spacing_m).astype(np.intp)
        return (i0[:, None] + np.arange(-m, m + 1)) % self.n_segments


@dataclass(frozen=True)
class BoundaryClearance:
    """Exact footprint-to-boundary distances of n cars.

    ``left``/``right`` are the unsigned Euclidean distances of each footprint rectangle to the
    left/right boundary polylines (0 when the rectangle touches or crosses the boundary).
    ``signed_left``/``signed_right`` equal those distances while no corner is beyond that
    boundary; once one is, they are minus the largest distance of such a corner to the boundary
    (penetration depth). They are 0 when the boundary cuts an edge without any corner beyond it
    (a boundary bulging into the car). So ``signed <= 0`` exactly when the footprint touches or
    leaves the track.
    """

    left: FloatArray
    right: FloatArray
    signed_left: FloatArray
    signed_right: FloatArray

    @property
    def signed(self) -> FloatArray:
        """(n,) smaller of the two signed clearances, m."""
        return np.minimum(self.signed_left, self.signed_right)

    @property
    def contact(self) -> BoolArray:
        """(n,) True where the footprint touches, crosses or lies beyond a boundary."""
        return self.signed <= 0.0


def boundary_clearance(
    segments: TrackSegments,
    poses: ArrayLike,
    s: ArrayLike | None = None,
    *,
    length: float = CAR_LENGTH_M,
    width: float = CAR_WIDTH_M,
    half_window_m: float = 1.0,
) -> BoundaryClearance:
    """Exact distance of each car footprint to the left and right track boundaries.

    Works in each car's body frame, where the footprint is the box ``|u| <= l/2, |v| <= w/2``.
    For disjoint convex pieces the closest pair always involves a vertex, so the distance of the
    box to a boundary segment is the smaller of (segment endpoints to the box) and (box corners
    to the segment); a slab (Liang-Barsky) test tells whether a segment meets the box at all.
    Which side of a boundary a corner is on comes from its nearest boundary segment (the vertex
    pseudo-normal when the nearest point is a vertex), so no Frenet projection of the corners is
    needed.

    Only boundary segments within ``half_window_m`` (along the track) of each car's ``s`` are
    tested. That is exact whenever the nearest boundary point lies in the window, which holds
    for cars on or near the track: the foot point on a boundary (an offset of the centerline) is
    at about the car's own ``s``, and a 0.58 m car spans at most ~0.6 m of ``s`` either way
    (half its diagonal, stretched on the inside of a 2 m-radius corner).

    :param segments: the track's boundary segments.
    :param poses: (n, >=3) rows ``[x, y, psi, ...]``.
    :param s: (n,) centerline arc length of each car (e.g. the env's Frenet ``s``; it only
        places the window, so +-0.3 m errors are harmless). None: projected here.
    :param length: car length, m.
    :param width: car width, m.
    :param half_window_m: half-width of the boundary window along the track, m.
    """
    p = np.atleast_2d(np.asarray(poses, dtype=float))
    if s is None:
        s, _ = segments.track.to_frenet(p[:, :2])
    hl, hw = 0.5 * length, 0.5 * width
    # Window of k segments plus one neighbour each side (for vertex pseudo-normals).
    idx = segments.window(s, half_window_m + segments.spacing_m)  # (n, k + 2)
    verts = np.concatenate(
        [segments.start[:, idx], segments.end[:, idx[:, -1:]]], axis=2
    )  # (side, n, k + 3, 2)
    c, sn = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
    gx, gy = verts[..., 0] - p[:, None, 0], verts[..., 1] - p[:, None, 1]
    u, v = gx * c + gy * sn, -gx * sn + gy * c  # body-frame vertices, (side, n, k + 3)
    du, dv = np.diff(u, axis=2), np.diff(v, axis=2)  # (side, n, k + 2) segment vectors
    seg_len = np.maximum(np.hypot(du, dv), 1e-300)
    nu, nv = -dv / seg_len, du / seg_len  # unit left normals
    # Middle segments (the window proper): 1 .. k.
    au, av = u[..., 1:-2], v[..., 1:-2]
    eu, ev = du[..., 1:-1], dv[..., 1:-1]
    # Endpoint-to-box distances.
    vu, vv = u[..., 1:-1], v[..., 1:-1]
    d_vert = np.hypot(np.maximum(np.abs(vu) - hl, 0.0), np.maximum(np.abs(vv) - hw, 0.0))
    # Corner-to-segment distances, corners (4,) against segments (side, n, k).
    cu = np.array([hl, hl, -hl, -hl])
    cv = np.array([-hw, hw, hw, -hw])
    pu, pv = cu - au[..., None], cv - av[..., None]  # (side, n, k, 4)
    e2 = np.maximum(eu * eu + ev * ev, 1e-300)[..., None]
    t = np.clip((pu * eu[..., None] + pv * ev[..., None]) / e2, 0.0, 1.0)
    d_corner = np.hypot(pu - t * eu[..., None], pv - t * ev[..., None])
    # Slab test: does segment a + t e, t in [0, 1], meet the box?
    with np.errstate(divide="ignore", invalid="ignore"):
        t1u, t2u = (-hl - au) / eu, (hl - au) / eu
        t1v, t2v = (-hw - av) / ev, (hw - av) / ev
    in_u, in_v = np.abs(au) <= hl, np.abs(av) <= hw  # for segments parallel to an axis
    lo_u = np.where(eu == 0.0, np.where(in_u, -np.inf, np.inf), np.minimum(t1u, t2u))
    hi_u = np.where(eu == 0.0, np.where(in_u, np.inf, -np.inf), np.maximum(t1u, t2u))
    lo_v = np.where(ev == 0.0, np.where(in_v, -np.inf, np.inf), np.minimum(t1v, t2v))
    hi_v = np.where(ev == 0.0, np.where(in_v, np.inf, -np.inf), np.maximum(t1v, t2v))
    enter = np.maximum(np.maximum(lo_u, lo_v), 0.0)
    leave = np.minimum(np.minimum(hi_u, hi_v), 1.0)
    touches = (enter <= leave).any(axis=2)  # (side, n)
    dist = np.where(touches, 0.0, np.minimum(d_vert.min(axis=2), d_corner.min(axis=(2, 3))))
    # Side of each corner relative to its nearest segment j (index into the middle window).
    j = np.argmin(d_corner, axis=2)  # (side, n, 4)
    kk = d_corner.shape[2]
    rows = np.arange(2 * len(p)).reshape(2, len(p), 1)
    flat = (rows * kk + j) * 4 + np.arange(4)
    tj, dmin = t.reshape(-1)[flat], d_corner.reshape(-1)[flat]
    pad = rows * (kk + 2) + j + 1  # flat index into the padded (side, n, k + 2) segment arrays
    nu_f, nv_f = nu.reshape(-1), nv.reshape(-1)
    # At a vertex the pseudo-normal (sum of the two adjacent normals) gives the correct side.
    at_end, at_start = tj >= 1.0, tj <= 0.0
    other = np.where(at_end, pad + 1, pad - 1)
    at_vertex = at_end | at_start
    n_u = nu_f[pad] + np.where(at_vertex, nu_f[other], 0.0)
    n_v = nv_f[pad] + np.where(at_vertex, nv_f[other], 0.0)
    vpad = rows * (kk + 3) + j + 1  # flat index of the segment start in (side, n, k + 3)
    u_f, v_f = u.reshape(-1), v.reshape(-1)
    a_u, a_v = u_f[vpad], v_f[vpad]
    f_u = a_u + np.where(at_end, 1.0, np.where(at_start, 0.0, tj)) * (u_f[vpad + 1] - a_u)
    f_v = a_v + np.where(at_end, 1.0, np.where(at_start, 0.0, tj)) * (v_f[vpad + 1] - a_v)
    side = (cu - f_u) * n_u + (cv - f_v) * n_v  # > 0: left of the boundary polyline
    # Left boundary: the track is on its right; right boundary: the track is on its left.
    beyond = np.stack([side[0] > 0.0, side[1] < 0.0])  # (side, n, 4)
    depth = np.where(beyond, dmin, 0.0).max(axis=2)
    signed = np.where(beyond.any(axis=2), -depth, dist)
    return BoundaryClearance(
        left=dist[0], right=dist[1], signed_left=signed[0], signed_right=signed[1]
    )


__all__ = [
    "CAR_LENGTH_M",
    "CAR_WIDTH_M",
    "BoundaryClearance",
    "TrackSegments",
    "boundary_clearance",
    "car_collisions",
    "footprint_corners",
    "pairwise_overlaps",
    "point_segment_distance",
    "rectangles_overlap",
    "segment_segment_distance",
]
