"""Planar LiDAR: exact ray casting against the track boundary polylines and other cars.

A scan of ``n_beams`` rays spread uniformly over ``fov_rad`` (beam 0 on the right, angles
increasing counter-clockwise, centred on the car's heading) returns the distance to the first
boundary segment or car edge along each ray, capped at ``max_range_m``.

Casting every ray against every segment would be ~1080 x 6600 tests. Instead each segment is
mapped to the contiguous run of beams whose angles fall inside the angular interval it subtends
from the sensor; only those (segment, beam) pairs are intersected exactly, and the nearest hit per
beam is a scatter-min. Near segments cover many beams and far ones at most one or two, so the
work is about (boundary layers in view) x n_beams. Before that, a coarse spatial prefilter works
on chunks of consecutive segments with bounding circles: chunks out of range are dropped, chunks
within ``near_m`` are cast first, and a farther chunk is cast only if some block of beams through
its circle is still open beyond the circle's nearest point (occlusion culling, conservative so
the result stays exact). A prefilter by the car's ``s`` alone would miss other legs of the track
that are within range, e.g. across a hairpin.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asrl_cli.worlds.collision import CAR_LENGTH_M, CAR_WIDTH_M, TrackSegments, footprint_corners
from asrl_cli.worlds.track import FloatArray, Track

TWO_PI = 2.0 * np.pi

# Hokuyo-like F1TENTH scan of the authors' simulator (f110_gym, reference notes §3.2).
N_BEAMS = 1080
FOV_RAD = 4.7
MAX_RANGE_M = 30.0


class Lidar:
    """Ray-casting LiDAR on a track.

    Beam ``k`` points at ``psi - fov/2 + k * fov/(n_beams - 1)`` from the sensor at the car's
    centre.
    """

    def __init__(
        self,
        track: Track,
        n_beams: int = N_BEAMS,
        fov_rad: float = FOV_RAD,
        max_range_m: float = MAX_RANGE_M,
        *,
        chunk_segments: int = 32,
        near_m: float = 4.0,
        block_beams: int = 24,
        segments: TrackSegments | None = None,
    ):
        """Prepare the boundary segments and their chunk bounding circles.

        :param track: the track whose boundaries the rays hit.
        :param n_beams: number of beams (>= 2).
        :param fov_rad: angle between the first and the last beam, rad (< 2 pi).
        :param max_range_m: range reported when nothing is hit, m.
        :param chunk_segments: consecutive segments per chunk of the range prefilter.
        :param near_m: chunks nearer than this are cast first; farther ones only where some
            beam through them is still open beyond them (occlusion culling).
        :param block_beams: beams per block of the occlusion check.
        :param segments: the track's boundary segments, if already built (shared with collision).
        """
        if n_beams < 2 or not 0.0 < fov_rad < TWO_PI:
            raise ValueError("need n_beams >= 2 and 0 < fov_rad < 2 pi")
        self.track = track
        self.n_beams = int(n_beams)
        self.fov_rad = float(fov_rad)
        self.max_range_m = float(max_range_m)
        self.step_rad = self.fov_rad / (self.n_beams - 1)
        self.near_m = float(near_m)
        self._block = max(int(block_beams), 1)
        self.angles: FloatArray = -0.5 * self.fov_rad + self.step_rad * np.arange(self.n_beams)
        segs = segments if segments is not None else TrackSegments(track)
        self._a = segs.start.reshape(-1, 2)  # both sides, one list
        self._b = segs.end.reshape(-1, 2)
        n = len(self._a)
        n_chunks = -(-n // chunk_segments)
        members = np.arange(n_chunks * chunk_segments).reshape(n_chunks, chunk_segments)
        self._chunks = np.minimum(members, n - 1)  # pad the last chunk with repeats
        pts = np.concatenate([self._a[self._chunks], self._b[self._chunks]], axis=1)
        lo, hi = pts.min(axis=1), pts.max(axis=1)
        self._chunk_centre = 0.5 * (lo + hi)
        self._chunk_radius = 0.5 * np.hypot(*(hi - lo).T)

    def scan(
        self,
        pose: ArrayLike,
        others: ArrayLike | None = None,
        *,
        car_length: float = CAR_LENGTH_M,
        car_width: float = CAR_WIDTH_M,
    ) -> FloatArray:
        """Ranges of one scan.

        :param pose: ``[x, y, psi]`` of the sensor (extra entries ignored).
        :param others: (m, >=3) poses of other cars, whose footprints the rays also hit; None
            for the walls only.
        :param car_length: length of the other cars, m.
        :param car_width: width of the other cars, m.
        :return: (n_beams,) ranges in ``[0, max_range_m]``.
        """
        x, y, psi = (float(v) for v in np.asarray(pose, dtype=float)[:3])
        origin = np.array([x, y])
        rel = self._chunk_centre - origin
        dist = np.hypot(rel[:, 0], rel[:, 1])
        closest = dist - self._chunk_radius  # no point of the chunk is nearer than this
        in_range = closest < self.max_range_m
        first = in_range & (closest < self.near_m)
        sel = self._chunks[first].ravel()
        a, b = self._a[sel] - origin, self._b[sel] - origin
        if others is not None and len(others):
            o = np.atleast_2d(np.asarray(others, dtype=float))
            corners = footprint_corners(o[:, 0], o[:, 1], o[:, 2], car_length, car_width)
            a = np.concatenate([a, corners.reshape(-1, 2) - origin])
            b = np.concatenate([b, np.roll(corners, -1, axis=1).reshape(-1, 2) - origin])
        ranges = self._cast(a, b, psi)
        rest = np.flatnonzero(in_range & ~first)
        if rest.size:
            keep = rest[self._visible(ranges, rel[rest], dist[rest], self._chunk_radius[rest], psi)]
            if keep.size:
                sel = self._chunks[keep].ravel()
                far = self._cast(self._a[sel] - origin, self._b[sel] - origin, psi)
                ranges = np.minimum(ranges, far)
        return ranges

    def _visible(
        self, ranges: FloatArray, rel: FloatArray, dist: FloatArray, radius: FloatArray, psi: float
    ) -> NDArray[np.bool_]:
        """Far chunks that could still shorten a beam: some beam through the chunk's bounding
        circle is not yet blocked nearer than the circle (checked per block of beams, which is
        conservative, so the scan stays exact)."""
        centre = np.arctan2(rel[:, 1], rel[:, 0]) - psi
        centre = np.mod(centre + np.pi, TWO_PI) - np.pi  # (-pi, pi] around the heading
        half = np.arcsin(np.minimum(radius / dist, 1.0))
        closest = dist - radius
        lo, hi = centre - half, centre + half
        wraps = (lo < -np.pi) | (hi > np.pi)  # rare (only large, near chunks): keep them
        k_lo = np.floor((lo + 0.5 * self.fov_rad) / self.step_rad).astype(np.intp)
        k_hi = np.ceil((hi + 0.5 * self.fov_rad) / self.step_rad).astype(np.intp)
        in_view = (k_hi >= 0) & (k_lo <= self.n_beams - 1)
        bs = self._block
        n_blocks = -(-self.n_beams // bs)
        padded = np.full(n_blocks * bs, -np.inf)
        padded[: self.n_beams] = ranges
        block_max = padded.reshape(n_blocks, bs).max(axis=1)
        b_lo = np.clip(k_lo, 0, self.n_beams - 1) // bs
        b_hi = np.clip(k_hi, 0, self.n_beams - 1) // bs
        blocks = np.arange(n_blocks)
        cover = (blocks >= b_lo[:, None]) & (blocks <= b_hi[:, None])
        open_beyond = np.where(cover, block_max, -np.inf).max(axis=1) > closest
        return wraps | (in_view & open_beyond)

    def _cast(self, a: FloatArray, b: FloatArray, psi: float) -> FloatArray:
        """Nearest hit per beam of segments a->b given relative to the sensor."""
        theta0 = psi - 0.5 * self.fov_rad
        phi_a = np.mod(np.arctan2(a[:, 1], a[:, 0]) - theta0, TWO_PI)
        # Signed angle swept from a to b as seen from the sensor (|.| < pi).
        sweep = np.arctan2(
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]
        )
        lo = phi_a + np.minimum(sweep, 0.0)
        hi = phi_a + np.maximum(sweep, 0.0)
        # The interval may reach below 0 or past 2 pi: try it shifted by -2 pi, 0 and +2 pi.
        # A hair of slack in beam units; the exact test below rejects any extra beam.
        shifts = np.array([-TWO_PI, 0.0, TWO_PI])[:, None]
        k_lo = np.maximum(np.ceil((lo + shifts) / self.step_rad - 1e-9), 0).astype(np.intp)
        k_hi = np.minimum(np.floor((hi + shifts) / self.step_rad + 1e-9), self.n_beams - 1)
        count = np.maximum(k_hi.astype(np.intp) - k_lo + 1, 0).ravel()
        total = int(count.sum())
        ranges = np.full(self.n_beams, self.max_range_m)
        if total == 0:
            return ranges
        seg = np.repeat(np.tile(np.arange(len(a)), 3), count)
        first = np.repeat(np.cumsum(count) - count, count)
        beam = np.repeat(k_lo.ravel(), count) + (np.arange(total) - first)
        ang = theta0 + self.step_rad * beam
        rx, ry = np.cos(ang), np.sin(ang)
        ax, ay = a[seg, 0], a[seg, 1]
        ex, ey = b[seg, 0] - ax, b[seg, 1] - ay
        # Ray t r = a + u e:  t = (a x e) / (r x e),  u = (a x r) / (r x e).
        den = rx * ey - ry * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ax * ey - ay * ex) / den
            u = (ax * ry - ay * rx) / den
        ok = (den != 0.0) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
        np.minimum.at(ranges, beam[ok], t[ok])
        return ranges


__all__ = ["FOV_RAD", "MAX_RANGE_M", "N_BEAMS", "Lidar"]
