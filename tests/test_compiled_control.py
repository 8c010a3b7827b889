"""The compiled driving laws equal their numpy references (`vehicle_control`, `local_plan`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from asrl_cli.behaviours.compiled_control import pursuit_command
from asrl_cli.behaviours.local_plan import FrenetLocalPlanner
from asrl_cli.behaviours.vehicle_control import steer_towards, to_model_input
from asrl_cli.worlds.track_files import read_track

TRACKS_DIR = Path(__file__).resolve().parents[1] / "tracks"


def test_pursuit_command_equals_numpy_laws():
    rng = np.random.default_rng(0)
    n = 400
    pose = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    target = pose[:, :2] + rng.normal(scale=2.0, size=(n, 2))
    v = rng.uniform(-6.0, 21.0, n)  # beyond both speed limits, and around v_switch
    v_target = rng.uniform(-6.0, 21.0, n)
    want = to_model_input(steer_towards(pose, target), v_target, v)
    got = pursuit_command().batch(pose, v[:, None], target, v_target[:, None])[0]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["general", "hairpins"])
def test_spline_tracker_equals_numpy_pure_pursuit_on_the_plan(name):
    """Poses on and off the plan (the car drifts from it between replans, or starts far from
    it): same target on the same segment, so the same (a, beta)."""
    track = read_track(TRACKS_DIR / f"{name}.yaml")
    planner = FrenetLocalPlanner(track)
    rng = np.random.default_rng(1)
    n = 300
    s = rng.uniform(0.0, track.length, n)
    wl, wr = track.widths(s)
    e = rng.uniform(-0.8 * wr, 0.8 * wl)
    poses = np.column_stack(
        [track.to_cartesian(s, e), track.heading(s) + rng.uniform(-0.5, 0.5, n)]
    )
    v = rng.uniform(0.0, 9.0, n)
    plan = planner.plan(poses, v, rng.uniform(-1.0, 1.0, (n, 2)), s)
    # Move the cars as they move between replans: along and across their plans.
    moved = poses + np.column_stack([rng.normal(scale=0.3, size=(n, 2)), rng.normal(0, 0.1, n)])
    for q in (poses, moved):
        want = to_model_input(planner.track_plan(q, v, plan), plan.speed, v)
        got = planner.model_input(q, v, plan)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_lattice_model_input_equals_act_then_model_input():
    """The lattice planner's compiled tracker gives the inputs of `act` + `to_model_input`."""
    from asrl_cli.behaviours.lattice import LatticePlanner
    from asrl_cli.worlds.raceline import min_curvature_raceline

    track = read_track(TRACKS_DIR / "general.yaml")
    raceline = min_curvature_raceline(track, 0.35)
    rng = np.random.default_rng(4)
    for _ in range(20):
        s = rng.uniform(0.0, track.length)
        pose = np.array([*track.to_cartesian(np.array([s]), np.array([0.1]))[0], 0.0])
        pose[2] = track.heading(np.array([s]))[0] + rng.uniform(-0.2, 0.2)
        v, scale = float(rng.uniform(0.5, 7.0)), float(rng.uniform(0.5, 1.0))
        reference, compiled = LatticePlanner(track, raceline), LatticePlanner(track, raceline)
        cmd = reference.act(pose, v, None)
        want = to_model_input([cmd.steer], [scale * cmd.speed], [v])[0]
        got = compiled.model_input(pose, v, None, speed_scale=scale)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
        # Between replans both track the same plan from a moved pose.
        moved = pose + np.array([0.05, -0.03, 0.02])
        cmd = reference.act(moved, v, None)
        want = to_model_input([cmd.steer], [scale * cmd.speed], [v])[0]
        np.testing.assert_allclose(compiled.model_input(moved, v, None, scale), want, atol=1e-9)
