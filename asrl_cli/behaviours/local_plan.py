"""The ego's end-to-end action: a Frenet local plan, a cubic spline to it, pure pursuit along it.

Paper appendix (environments, racing): the action sets a lateral displacement ``e_f`` and a
target speed ``v_f``; the target waypoint lies at the adaptive lookahead

    l(v) = l_min + v (l_max - l_min) / l_scale     (l_min 0.5 m, l_max 1.5 m, l_scale 8 m/s)

ahead along the track, a cubic spline runs from the car to it and the car tracks the spline at
``v_f``. From an action ``a in [-1, 1]^2``:

* ``e_f = a0 * (w_left - margin)`` for ``a0 >= 0`` and ``a0 * (w_right - margin)`` otherwise,
  the widths taken at the target's ``s`` (so +1 is the leftmost and -1 the rightmost point the
  car centre may aim at);
* ``v_f = (a1 + 1) / 2 * v_max`` with ``v_max = 8`` m/s (the authors' action range);
* the target is ``track.to_cartesian(s + l(v), e_f)`` with ``s`` the car's own track arc length
  and ``v`` its current speed, and its heading is the track tangent there. (The authors rotate
  the offset by a raceline-convention angle applied to tangent headings, so their "lateral"
  offset moves the goal along the track; here lateral is lateral.)
* the spline is the cubic Hermite curve from the car's position and heading to the target
  position and heading, with both end tangents as long as the chord;
* pure pursuit tracks it with lookahead ``tracker_fraction * l(v)`` (half the plan by default, so
  the car follows the spline's shape instead of cutting to its end).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from asrl_cli.behaviours.compiled_control import spline_tracker
from asrl_cli.behaviours.pure_pursuit import (
    LOOKAHEAD_MAX_M,
    LOOKAHEAD_MIN_M,
    LOOKAHEAD_SCALE_MPS,
    adaptive_lookahead,
)
from asrl_cli.behaviours.vehicle_control import F1TENTH, VehicleLimits, pure_pursuit_steer
from asrl_cli.worlds.collision import CAR_WIDTH_M
from asrl_cli.worlds.track import FloatArray, Track

# Target speed range of the ego action, [0, 8] m/s (reference notes §3.5, WaypointActionWrapper).
V_MAX_MPS = 8.0


@dataclass(frozen=True)
class LocalPlan:
    """Local plans of n cars."""

    target_s: FloatArray  # (n,) track arc length of the target (wrapped)
    target_ey: FloatArray  # (n,) its lateral offset, positive left
    target_xy: FloatArray  # (n, 2)
    target_heading: FloatArray  # (n,) track tangent at the target
    path_xy: FloatArray  # (n, n_points, 2) cubic spline from the car to the target
    hermite: FloatArray  # (n, 8) its end points and tangents: p0, m0, p1, m1 (x, y each)
    speed: FloatArray  # (n,) target speed v_f, m/s
    lookahead_m: FloatArray  # (n,) l(v) used
    speed_col: FloatArray  # (n, 1) view of speed, kept for the compiled tracker's input


@dataclass(frozen=True)
class LocalPlanCommand:
    """Steering and target speed of n cars, with the plan they came from."""

    steer: FloatArray
    speed: FloatArray
    plan: LocalPlan


class FrenetLocalPlanner:
    """Map ego actions in ``[-1, 1]^2`` to Frenet local plans and track them."""

    def __init__(
        self,
        track: Track,
        *,
        l_min_m: float = LOOKAHEAD_MIN_M,
        l_max_m: float = LOOKAHEAD_MAX_M,
        l_scale_mps: float = LOOKAHEAD_SCALE_MPS,
        v_max_mps: float = V_MAX_MPS,
        lateral_margin_m: float = 0.5 * CAR_WIDTH_M,
        n_points: int = 20,
        tracker_fraction: float = 0.5,
        limits: VehicleLimits = F1TENTH,
        lateral: bool = True,
    ):
        """Set the lookahead law, the action ranges and the spline sampling.

        :param track: the track.
        :param l_min_m: lookahead at standstill, m (paper/authors: 0.5).
        :param l_max_m: lookahead at ``l_scale_mps``, m (paper/authors: 1.5).
        :param l_scale_mps: speed scale of the lookahead, m/s (paper/authors: 8).
        :param v_max_mps: target speed at ``a1 = +1``, m/s (authors: 8).
        :param lateral_margin_m: the target keeps this far inside the boundaries (default half a
            car width, so the car at the target is still on the track).
        :param n_points: samples of the spline (authors: 20).
        :param tracker_fraction: pure-pursuit lookahead as a fraction of ``l(v)``.
        :param limits: car geometry and steering limit.
        :param lateral: False: every target lies on the centreline and ``a0`` is ignored, which
            is what the authors' action gave in effect (their offset moved the goal along the
            track, reference notes 3.5): speed is the only choice left to the policy.
        """
        self.track = track
        self.l_min_m, self.l_max_m, self.l_scale_mps = l_min_m, l_max_m, l_scale_mps
        self.v_max_mps = v_max_mps
        self.lateral_margin_m = lateral_margin_m
        self.tracker_fraction = tracker_fraction
        self.limits = limits
        self.lateral = lateral
        u = np.linspace(0.0, 1.0, n_points)[:, None]
        # Cubic Hermite basis for p0, m0, p1, m1, each (n_points, 1).
        self._h = (2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2)

    def lookahead(self, v: ArrayLike) -> FloatArray:
        """``l(v)`` for current speeds ``v``, m.

        :param v: (n,) speeds, m/s.
        """
        return adaptive_lookahead(v, self.l_min_m, self.l_max_m, self.l_scale_mps)

    def target(
        self, s: ArrayLike, v: ArrayLike, action: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Frenet target of actions: ``(target_s, e_f, v_f, l(v))``.

        :param s: (n,) cars' track arc lengths.
        :param v: (n,) cars' speeds, m/s.
        :param action: (n, 2) actions in ``[-1, 1]`` (clipped): lateral, speed.
        """
        a = np.clip(np.atleast_2d(np.asarray(action, dtype=float)), -1.0, 1.0)
        look = self.lookahead(v)
        s_t = self.track.wrap_s(np.asarray(s, dtype=float) + look)
        wl, wr = self.track.widths(s_t)
        room = np.where(a[:, 0] >= 0.0, wl, wr) - self.lateral_margin_m
        e_f = a[:, 0] * np.maximum(room, 0.0) if self.lateral else np.zeros(len(a))
        v_f = 0.5 * (a[:, 1] + 1.0) * self.v_max_mps
        return s_t, e_f, v_f, look

    def plan(
        self, pose: ArrayLike, v: ArrayLike, action: ArrayLike, s: ArrayLike | None = None
    ) -> LocalPlan:
        """Local plans of n cars.

        :param pose: (n, >=3) rows ``[x, y, psi, ...]``.
        :param v: (n,) speeds, m/s.
        :param action: (n, 2) actions in ``[-1, 1]``.
        :param s: (n,) the cars' track arc lengths (the env's Frenet s); None: projected here.
        """
        q = np.atleast_2d(np.asarray(pose, dtype=float))
        if s is None:
            s, _ = self.track.to_frenet(q[:, :2])
        s_t, e_f, v_f, look = self.target(s, v, action)
        p1 = self.track.to_cartesian(s_t, e_f)
        psi1 = self.track.heading(s_t)
        p0 = q[:, :2]
        chord = np.linalg.norm(p1 - p0, axis=1, keepdims=True)
        m0 = chord * np.column_stack([np.cos(q[:, 2]), np.sin(q[:, 2])])
        m1 = chord * np.column_stack([np.cos(psi1), np.sin(psi1)])
        h00, h10, h01, h11 = self._h
        path = (
            h00 * p0[:, None] + h10 * m0[:, None] + h01 * p1[:, None] + h11 * m1[:, None]
        )  # (n, n_points, 2)
        return LocalPlan(
            target_s=s_t,
            target_ey=e_f,
            target_xy=p1,
            target_heading=psi1,
            path_xy=path,
            hermite=np.column_stack([p0, m0, p1, m1]),
            speed=v_f,
            speed_col=v_f[:, None],
            lookahead_m=look,
        )

    def track_plan(self, pose: ArrayLike, v: ArrayLike, plan: LocalPlan) -> FloatArray:
        """Pure-pursuit steering along the plans' splines.

        :param pose: (n, >=3) current poses (the car may have moved since planning).
        :param v: (n,) current speeds, m/s.
        :param plan: the plans being followed.
        :return: (n,) steering angles, rad.
        """
        return pure_pursuit_steer(
            pose,
            plan.path_xy,
            self.tracker_fraction * self.lookahead(v),
            self.limits.wheelbase,
            max_steer_rad=self.limits.steer_max,
        )

    def model_input(self, pose: np.ndarray, v: np.ndarray, plan: LocalPlan) -> FloatArray:
        """Model inputs ``[a, beta]`` that track the plans: :meth:`track_plan`, the slip-angle
        map and the speed controller at ``plan.speed``, in one compiled call for all cars.

        :param pose: (n, 3) float rows ``[x, y, psi]``.
        :param v: (n,) or (n, 1) float current speeds, m/s.
        :param plan: the plans being followed.
        :return: (n, 2) rows ``[a, beta]``.

        Callers that pass the same arrays every control step save the compiled call's input
        binding (a few microseconds each).
        """
        tracker = spline_tracker(
            len(self._h[0]),
            self.tracker_fraction,
            self.limits,
            (self.l_min_m, self.l_max_m, self.l_scale_mps),
        )
        v_col = v if v.ndim == 2 else v[:, None]
        return tracker.batch(pose, v_col, plan.hermite, plan.speed_col)[0]

    def act(
        self, pose: ArrayLike, v: ArrayLike, action: ArrayLike, s: ArrayLike | None = None
    ) -> LocalPlanCommand:
        """Plan and take the first tracking command.

        :param pose: (n, >=3) rows ``[x, y, psi, ...]``.
        :param v: (n,) speeds, m/s.
        :param action: (n, 2) actions in ``[-1, 1]``.
        :param s: (n,) the cars' track arc lengths, or None.
        """
        plan = self.plan(pose, v, action, s)
        return LocalPlanCommand(self.track_plan(pose, v, plan), plan.speed, plan)


__all__ = ["V_MAX_MPS", "FrenetLocalPlanner", "LocalPlan", "LocalPlanCommand"]
