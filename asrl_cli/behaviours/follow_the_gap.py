"""Follow-the-gap: a reactive planner on one LiDAR scan (paper: the out-of-distribution FTG).

Steps on a scan (beam 0 on the right, angles increasing to the left):

1. smooth the ranges with a moving average and cap them at ``horizon_m`` (only the near field
   decides where the gaps are);
2. keep the forward field of view ``|angle| <= view_half_angle_rad``;
3. safety bubble: every beam whose hit point lies within ``bubble_radius_m`` of the closest hit
   point is blocked;
4. free beams are those with range ``>= gap_min_range_m``; the widest run of consecutive free
   beams is the gap;
5. the best point of the gap is the range-weighted mean direction of its beams (deeper parts
   pull harder than the centre, but it does not hug a corner as the single farthest beam does);
6. steering ``= steer_gain * angle``, speed ``= speed_scale * v_max - steer_slowdown * |steer|``
   (at least ``v_min``).

It always returns an action: with no gap (everything blocked) it brakes to a stop and steers to
line up with the track (the caller passes the heading error to the track tangent).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from asrl_cli.behaviours.vehicle_control import F1TENTH
from asrl_cli.worlds.lidar import FOV_RAD, N_BEAMS
from asrl_cli.worlds.track import FloatArray


@dataclass(frozen=True)
class FollowTheGapParams:
    """Tuning of follow-the-gap. Sources are named where the authors' planner fixes a value."""

    smoothing_beams: int = 10  # moving-average window (authors' FTG: 10, reference notes §3.4)
    horizon_m: float = 6.0  # ranges capped here before finding gaps (ours)
    view_half_angle_rad: float = 0.5 * np.pi  # authors keep beam indices 190-900: about +-90 deg
    bubble_radius_m: float = 0.8  # safety bubble around the closest point (authors: 0.8 m)
    gap_min_range_m: float = 2.0  # a beam is free at >= this range (authors: safe gaps >= 2 m)
    steer_gain: float = 0.6  # steering per rad of target angle (authors: angle * 0.6)
    v_max_mps: float = 8.0  # speed at speed_scale 1 driving straight (authors: vgain * 8)
    steer_slowdown: float = 10.0  # m/s less per rad of steering (authors: |steer| / 0.1)
    v_min_mps: float = 0.5  # floor of the speed command while a gap exists (ours)
    align_gain: float = 1.0  # rad of steering per rad of heading error when no gap (ours)
    max_steer_rad: float = F1TENTH.steer_max


@dataclass(frozen=True)
class GapAction:
    """One follow-the-gap command."""

    steer: float  # rad
    speed: float  # target speed, m/s
    gap_found: bool
    target_angle: float  # direction aimed at, rad in the car frame (NaN without a gap)
    gap: tuple[int, int]  # first and last beam index of the chosen gap ((-1, -1) without one)


class FollowTheGap:
    """Follow-the-gap on scans of a fixed beam layout."""

    def __init__(
        self,
        n_beams: int = N_BEAMS,
        fov_rad: float = FOV_RAD,
        params: FollowTheGapParams | None = None,
    ):
        """Precompute the beam angles.

        :param n_beams: beams per scan (as the :class:`~asrl_cli.worlds.lidar.Lidar`).
        :param fov_rad: angle from the first to the last beam, rad.
        :param params: tuning (defaults: :class:`FollowTheGapParams`).
        """
        self.params = params or FollowTheGapParams()
        self.angles: FloatArray = np.linspace(-0.5 * fov_rad, 0.5 * fov_rad, n_beams)
        self._view = np.abs(self.angles) <= self.params.view_half_angle_rad
        self._cos, self._sin = np.cos(self.angles), np.sin(self.angles)
        w = max(int(self.params.smoothing_beams), 1)
        self._kernel = np.full(w, 1.0 / w)

    def act(
        self, ranges: ArrayLike, speed_scale: float = 1.0, heading_error_rad: float = 0.0
    ) -> GapAction:
        """Command for one scan.

        :param ranges: (n_beams,) LiDAR ranges, m.
        :param speed_scale: factor on ``v_max`` (per-episode, like the opponents' scale).
        :param heading_error_rad: car heading minus track heading, rad; used only without a gap.
        """
        p = self.params
        r = np.asarray(ranges, dtype=float)
        # Edge-padded moving average, so the ends are not pulled towards zero.
        w = len(self._kernel)
        padded = np.pad(r, (w // 2, w - 1 - w // 2), mode="edge")
        r = np.minimum(np.convolve(padded, self._kernel, mode="valid"), p.horizon_m)
        # Safety bubble around the closest point in view.
        closest = int(np.argmin(np.where(self._view, r, np.inf)))
        hx, hy = r * self._cos, r * self._sin
        near = np.hypot(hx - hx[closest], hy - hy[closest]) <= p.bubble_radius_m
        free = self._view & ~near & (r >= p.gap_min_range_m)
        edges = np.diff(np.concatenate([[0], free.astype(np.int8), [0]]))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        if starts.size == 0:
            steer = float(
                np.clip(-p.align_gain * heading_error_rad, -p.max_steer_rad, p.max_steer_rad)
            )
            return GapAction(steer, 0.0, False, float("nan"), (-1, -1))
        k = int(np.argmax(stops - starts))
        lo, hi = int(starts[k]), int(stops[k])  # beams lo .. hi - 1
        depth = r[lo:hi]
        angle = float(np.sum(depth * self.angles[lo:hi]) / np.sum(depth))
        steer = float(np.clip(p.steer_gain * angle, -p.max_steer_rad, p.max_steer_rad))
        speed = max(speed_scale * p.v_max_mps - p.steer_slowdown * abs(steer), p.v_min_mps)
        return GapAction(steer, float(speed), True, angle, (lo, hi - 1))


__all__ = ["FollowTheGap", "FollowTheGapParams", "GapAction"]
