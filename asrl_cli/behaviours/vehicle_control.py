"""Low-level car control: (steer, target speed) -> model input (a, beta), and pure pursuit.

Planners speak in steering angle ``delta`` and target speed; the kinematic bicycle takes the
acceleration ``a`` and the slip angle ``beta = atan(lr / (lf + lr) * tan(delta))`` (paper
appendix, racing low-level model). The acceleration comes from a proportional speed controller
with the F1TENTH simulator's gains and acceleration limits. Everything is vectorised over cars.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from asrl_cli.worlds.track import FloatArray

# The car-model params the planners' limits are read from (VehicleLimits.from_params).
VEHICLE_LIMIT_PARAMS = ("lf", "lr", "a_max", "beta_max", "steer_max", "v_min", "v_max", "v_switch")


@dataclass(frozen=True)
class VehicleLimits:
    """Geometry, input limits and speed-controller gains of the F1TENTH car.

    Defaults are the authors' simulator parameters (f110_gym fork, reference notes §3.2); the
    P gains are that simulator's ``10 a_max / v_max`` (speeding up) and ``10 a_max / |v_min|``
    (slowing down).
    """

    lf: float = 0.15875  # CG to front axle, m
    lr: float = 0.17145  # CG to rear axle, m
    a_max: float = 9.51  # |a| limit, m/s^2
    beta_max: float = 0.22  # |beta| limit, rad
    steer_max: float = 0.4189  # |delta| limit, rad
    v_min: float = -5.0  # m/s
    v_max: float = 20.0  # m/s
    v_switch: float | None = 7.319  # above it the drive limit falls as a_max v_switch / v, m/s
    kp_accel: float = 4.755  # 1/s, 10 * 9.51 / 20
    kp_brake: float = 19.02  # 1/s, 10 * 9.51 / 5

    @property
    def wheelbase(self) -> float:
        """lf + lr, m."""
        return self.lf + self.lr

    @classmethod
    def from_params(cls, params: dict[str, float]) -> VehicleLimits:
        """The limits of a car model's params: ``lf``, ``lr``, ``a_max``, ``beta_max``,
        ``v_min``, ``v_max`` (and ``steer_max``, ``v_switch`` if the model has them) where
        present, the F1TENTH defaults for the rest; the P gains follow the simulator's rule
        ``10 a_max / v_max`` and ``10 a_max / |v_min|`` (the default braking gain when v_min is 0;
        exactly the defaults for the shipped
        car, tests/test_behaviour_registry.py)."""
        given = {k: float(params[k]) for k in VEHICLE_LIMIT_PARAMS if k in params}
        limits = cls(**given)
        gains = {}
        if "a_max" in given or "v_max" in given:
            gains["kp_accel"] = 10.0 * limits.a_max / limits.v_max
        # A car that cannot reverse (v_min 0) has no such range: it keeps the default gain.
        if ("a_max" in given or "v_min" in given) and limits.v_min != 0.0:
            gains["kp_brake"] = 10.0 * limits.a_max / abs(limits.v_min)
        return cls(**given, **gains)

    @classmethod
    def of_model(cls, model, overrides: dict) -> VehicleLimits:
        """A car group's limits: its compiled model's params (``param_names``,
        ``param_defaults``) with the group's fixed ``params:`` overrides."""
        params = dict(zip(model.param_names, model.param_defaults.tolist(), strict=True))
        params.update({k: v for k, v in overrides.items() if isinstance(v, int | float)})
        return cls.from_params(params)


F1TENTH = VehicleLimits()


def steer_to_slip(steer: ArrayLike, limits: VehicleLimits = F1TENTH) -> FloatArray:
    """Slip angle ``beta = atan(lr / (lf + lr) tan(delta))``, not clipped.

    :param steer: steering angle(s) delta, rad.
    :param limits: car geometry.
    """
    return np.arctan(limits.lr / limits.wheelbase * np.tan(np.asarray(steer, dtype=float)))


def slip_to_steer(beta: ArrayLike, limits: VehicleLimits = F1TENTH) -> FloatArray:
    """Steering angle of a slip angle, the inverse of :func:`steer_to_slip`.

    :param beta: slip angle(s), rad.
    :param limits: car geometry.
    """
    return np.arctan(limits.wheelbase / limits.lr * np.tan(np.asarray(beta, dtype=float)))


def speed_control(v: ArrayLike, v_target: ArrayLike, limits: VehicleLimits = F1TENTH) -> FloatArray:
    """P speed controller: acceleration towards the target speed, within the car's limits.

    The gain is ``kp_accel`` when the speed magnitude should grow and ``kp_brake`` when it should
    shrink; above ``v_switch`` the drive limit is ``a_max v_switch / v`` (motor power limit), and
    no acceleration pushes beyond ``[v_min, v_max]``.

    :param v: (n,) current speeds, m/s.
    :param v_target: (n,) target speeds, m/s.
    :param limits: gains and limits.
    :return: (n,) accelerations, m/s^2.
    """
    v = np.asarray(v, dtype=float)
    dv = np.asarray(v_target, dtype=float) - v
    speeding_up = dv * np.where(v >= 0.0, 1.0, -1.0) > 0.0
    a = np.where(speeding_up, limits.kp_accel, limits.kp_brake) * dv
    upper = np.full_like(a, limits.a_max)
    if limits.v_switch is not None:
        fast = v > limits.v_switch
        upper = np.where(fast, limits.a_max * limits.v_switch / np.where(fast, v, 1.0), upper)
    a = np.clip(a, -limits.a_max, upper)
    stop = ((v <= limits.v_min) & (a < 0.0)) | ((v >= limits.v_max) & (a > 0.0))
    return np.where(stop, 0.0, a)


def to_model_input(
    steer: ArrayLike, v_target: ArrayLike, v: ArrayLike, limits: VehicleLimits = F1TENTH
) -> FloatArray:
    """Model input ``[a, beta]`` of planner commands, clipped to the input box.

    :param steer: (n,) steering angles, rad.
    :param v_target: (n,) target speeds, m/s.
    :param v: (n,) current speeds, m/s.
    :param limits: car geometry, gains and limits.
    :return: (n, 2) rows ``[a, beta]``.
    """
    beta = np.clip(steer_to_slip(steer, limits), -limits.beta_max, limits.beta_max)
    a = speed_control(v, v_target, limits)
    return np.column_stack(np.broadcast_arrays(a, beta))


# ---------------------------------------------------------------------------- pure pursuit
def project_onto_path(
    xy: ArrayLike, path_xy: ArrayLike, *, closed: bool = False
) -> tuple[np.ndarray, FloatArray]:
    """Nearest point of each car on its path polyline (all segments searched).

    :param xy: (n, 2) car positions.
    :param path_xy: (m, 2) path shared by all cars, or (n, m, 2) one path per car.
    :param closed: whether the last point connects back to the first.
    :return: ``(segment, t)``: (n,) index of the nearest segment and (n,) fraction along it.
    """
    p = np.atleast_2d(np.asarray(xy, dtype=float))
    path = _per_car(path_xy, len(p))
    a = path
    b = np.roll(path, -1, axis=1) if closed else path[:, 1:]
    a = a[:, : b.shape[1]]
    e = b - a
    rel = p[:, None, :] - a
    t = np.clip(np.sum(rel * e, -1) / np.maximum(np.sum(e * e, -1), 1e-300), 0.0, 1.0)
    d2 = np.sum((rel - t[..., None] * e) ** 2, -1)
    seg = np.argmin(d2, axis=1)
    return seg, t[np.arange(len(p)), seg]


def lookahead_point(
    xy: ArrayLike,
    path_xy: ArrayLike,
    segment: ArrayLike,
    t: ArrayLike,
    lookahead_m: ArrayLike,
    *,
    closed: bool = False,
    max_segments: int | None = None,
) -> FloatArray:
    """Where each path, followed on from the car's projection, leaves the lookahead circle.

    The point is interpolated exactly on the crossing segment (circle-segment intersection).
    If the car is farther than the lookahead from its path, the end of its nearest segment is
    used (steer back to the path); if an open path ends inside the circle, its last point.

    :param xy: (n, 2) car positions.
    :param path_xy: (m, 2) shared path or (n, m, 2) per-car paths.
    :param segment: (n,) nearest segment (from :func:`project_onto_path`).
    :param t: (n,) fraction along it.
    :param lookahead_m: (n,) or scalar lookahead distance, m.
    :param closed: whether the path is a closed loop.
    :param max_segments: how many segments ahead to search (default: all, for open paths; for a
        closed path enough to cover 3 lookaheads at the path's smallest spacing).
    :return: (n, 2) target points.
    """
    p = np.atleast_2d(np.asarray(xy, dtype=float))
    n = len(p)
    path = _per_car(path_xy, n)
    m = path.shape[1]
    n_seg = m if closed else m - 1
    look = np.broadcast_to(np.asarray(lookahead_m, dtype=float), (n,))
    seg = np.asarray(segment, dtype=np.intp)
    tt = np.asarray(t, dtype=float)
    if max_segments is None:
        if closed:
            step = np.linalg.norm(np.diff(path[0], axis=0), axis=1)
            h = max(float(step[step > 0].min()) if np.any(step > 0) else 1.0, 1e-6)
            max_segments = int(np.ceil(3.0 * float(look.max()) / h)) + 2
        else:
            max_segments = n_seg
    k = min(max_segments, n_seg)
    idx = seg[:, None] + np.arange(k)  # (n, k) segments from the nearest one forward
    valid = np.ones(idx.shape, dtype=bool) if closed else idx < n_seg
    idx = idx % n_seg if closed else np.minimum(idx, n_seg - 1)
    rows = np.arange(n)[:, None]
    start = path[rows, idx]
    end = path[rows, (idx + 1) % m]
    foot = start[:, 0] + tt[:, None] * (end[:, 0] - start[:, 0])
    start[:, 0] = foot  # the first piece starts at the projection, not at the vertex
    d_end = np.linalg.norm(end - p[:, None], axis=-1)
    leaves = valid & (d_end >= look[:, None])
    has = leaves.any(axis=1)
    first = np.argmax(leaves, axis=1)
    s0, s1 = start[np.arange(n), first], end[np.arange(n), first]
    # Exit root of |s0 + tau (s1 - s0) - p|^2 = L^2.
    dv, f = s1 - s0, s0 - p
    qa = np.maximum(np.sum(dv * dv, 1), 1e-300)
    qb = 2.0 * np.sum(f * dv, 1)
    qc = np.sum(f * f, 1) - look**2
    disc = qb * qb - 4.0 * qa * qc
    tau = np.clip((-qb + np.sqrt(np.maximum(disc, 0.0))) / (2.0 * qa), 0.0, 1.0)
    target = s0 + tau[:, None] * dv
    off_path = np.linalg.norm(foot - p, axis=1) >= look
    target = np.where(off_path[:, None], end[:, 0], target)
    last = path[:, 0] if closed else path[:, -1]
    return np.where(has[:, None] | off_path[:, None], target, last)


def steer_towards(
    pose: ArrayLike,
    target_xy: ArrayLike,
    wheelbase_m: float = F1TENTH.wheelbase,
    max_steer_rad: float = F1TENTH.steer_max,
) -> FloatArray:
    """Pure-pursuit steering onto the circular arc through the target point.

    The arc tangent to the car's heading through a target at body-frame ``(dx, dy)`` has
    curvature ``2 dy / (dx^2 + dy^2)``; the bicycle steers ``atan(wheelbase * curvature)``.

    :param pose: (n, >=3) rows ``[x, y, psi, ...]``.
    :param target_xy: (n, 2) target points.
    :param wheelbase_m: wheelbase, m.
    :param max_steer_rad: steering limit, rad.
    :return: (n,) steering angles, rad.
    """
    q = np.atleast_2d(np.asarray(pose, dtype=float))
    g = np.atleast_2d(np.asarray(target_xy, dtype=float)) - q[:, :2]
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    dy = -s * g[:, 0] + c * g[:, 1]
    kappa = 2.0 * dy / np.maximum(np.sum(g * g, axis=1), 1e-12)
    return np.clip(np.arctan(wheelbase_m * kappa), -max_steer_rad, max_steer_rad)


def pure_pursuit_steer(
    pose: ArrayLike,
    path_xy: ArrayLike,
    lookahead_m: ArrayLike,
    wheelbase_m: float = F1TENTH.wheelbase,
    *,
    closed: bool = False,
    max_steer_rad: float = F1TENTH.steer_max,
) -> FloatArray:
    """Pure-pursuit steering of many cars along paths.

    Each car is projected on its path, the target is the interpolated point where the path
    leaves the lookahead circle (:func:`lookahead_point`), and the steering follows the arc
    through it (:func:`steer_towards`).

    :param pose: (n, >=3) rows ``[x, y, psi, ...]``.
    :param path_xy: (m, 2) path shared by all cars, or (n, m, 2) one path per car.
    :param lookahead_m: (n,) or scalar lookahead distance, m.
    :param wheelbase_m: wheelbase, m.
    :param closed: whether the path is a closed loop (e.g. a raceline).
    :param max_steer_rad: steering limit, rad.
    :return: (n,) steering angles, rad.
    """
    q = np.atleast_2d(np.asarray(pose, dtype=float))
    seg, t = project_onto_path(q[:, :2], path_xy, closed=closed)
    target = lookahead_point(q[:, :2], path_xy, seg, t, lookahead_m, closed=closed)
    return steer_towards(q, target, wheelbase_m, max_steer_rad)


def _per_car(path_xy: ArrayLike, n: int) -> FloatArray:
    path = np.asarray(path_xy, dtype=float)
    return np.broadcast_to(path, (n, *path.shape)) if path.ndim == 2 else path


__all__ = [
    "F1TENTH",
    "VEHICLE_LIMIT_PARAMS",
    "VehicleLimits",
    "lookahead_point",
    "project_onto_path",
    "pure_pursuit_steer",
    "slip_to_steer",
    "speed_control",
    "steer_to_slip",
    "steer_towards",
    "to_model_input",
]
