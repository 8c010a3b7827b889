"""The racing opponents as behaviours: pure pursuit, follow-the-gap and the lattice planner.

Each adapts one planner of this package to :class:`~asrl_cli.behaviours.registry.Behaviour`:
built once per env from the track, the raceline and the opponents' vehicle limits (from their
compiled model's params), it returns the ``[a, beta]`` of every opponent per control step.
The racing env's view carries ``kinematics`` ([x, y, psi, v] of every car), ``track_s`` (the
cars' wrapped arc lengths), ``track_heading`` (the centerline's heading there) and
``speed_scale`` (one per opponent, drawn per episode).
"""

from __future__ import annotations

import numpy as np

from asrl_cli.behaviours.compiled_control import pursuit_command
from asrl_cli.behaviours.follow_the_gap import FollowTheGap, FollowTheGapParams
from asrl_cli.behaviours.lattice import LatticePlanner
from asrl_cli.behaviours.pure_pursuit import PurePursuit
from asrl_cli.behaviours.registry import AgentsView, Behaviour, BehaviourSetup
from asrl_cli.behaviours.vehicle_control import to_model_input
from asrl_cli.worlds.lidar import Lidar


class PurePursuitOpponents(Behaviour):
    """Pure pursuit of the raceline, all opponents in one compiled call."""

    def __init__(self, setup: BehaviourSetup):
        super().__init__(setup)
        lim, world = setup.limits, setup.world
        self.pursuit = PurePursuit(
            world["raceline"], wheelbase_m=lim.wheelbase, max_steer_rad=lim.steer_max
        )
        self.pursuit.use_track(world["track"])
        self._command = pursuit_command(lim)  # steer + speed laws, compiled once per limits

    def reset(self, seed, view: AgentsView) -> None:
        # Slices made once: the compiled call sees the same buffers every step (no re-binding).
        kin = view.world["kinematics"][view.driven]
        self._pose, self._v, self._speed_v = kin[:, :3], kin[:, 3:], kin[:, 3]

    def inputs(self, view: AgentsView) -> np.ndarray:
        scale = view.world["speed_scale"]
        track_s = view.world["track_s"][view.driven]
        target, speed, _ = self.pursuit.targets_by_s(track_s, self._speed_v, scale)
        return self._command.batch(self._pose, self._v, target, speed[:, None])[0]


class FollowTheGapOpponents(Behaviour):
    """Follow-the-gap on each opponent's LiDAR scan of the track and the other cars."""

    def __init__(self, setup: BehaviourSetup):
        super().__init__(setup)
        world = setup.world
        beams, fov = world["lidar_beams"], world["lidar_fov_rad"]
        self.lidar = Lidar(world["track"], n_beams=beams, fov_rad=fov)
        params = FollowTheGapParams(max_steer_rad=setup.limits.steer_max)
        self.gap = FollowTheGap(beams, fov, params)

    def inputs(self, view: AgentsView) -> np.ndarray:
        kin = view.world["kinematics"]
        poses, heading, scale = kin[:, :3], view.world["track_heading"], view.world["speed_scale"]
        rows = range(view.n)[view.driven]
        u = np.zeros((len(rows), 2))
        for j, k in enumerate(rows):
            scan = self.lidar.scan(poses[k], np.delete(poses, k, axis=0))
            act = self.gap.act(scan, scale[j], poses[k, 2] - heading[k])
            u[j] = to_model_input(act.steer, act.speed, kin[k, 3], self.setup.limits)[0]
        return u


class LatticeOpponents(Behaviour):
    """The lattice planner, one per opponent (each keeps its plan between replans)."""

    def reset(self, seed, view: AgentsView) -> None:
        world, lim = self.setup.world, self.setup.limits
        rows = range(view.n)[view.driven]
        self._planners = [
            LatticePlanner(world["track"], world["raceline"], limits=lim) for _ in rows
        ]

    def inputs(self, view: AgentsView) -> np.ndarray:
        kin, scale = view.world["kinematics"], view.world["speed_scale"]
        rows = range(view.n)[view.driven]
        u = np.zeros((len(rows), 2))
        for j, k in enumerate(rows):
            u[j] = self._planners[j].model_input(
                kin[k, :3], float(kin[k, 3]), np.delete(kin, k, axis=0), scale[j]
            )
        return u


__all__ = ["FollowTheGapOpponents", "LatticeOpponents", "PurePursuitOpponents"]
