"""Racing planners driving the compiled kinematic bicycle: laps, timing, avoidance, actions.

Cars are stepped at 100 Hz (the model's RK4 step, dt 0.01 s) and planners are asked for a command
every 0.02 s (the authors' control period); collisions are checked after every sim step with
``worlds.collision`` (SAT between cars, exact footprint clearance to the walls).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from asrl_cli.behaviours.follow_the_gap import FollowTheGap
from asrl_cli.behaviours.lattice import LatticeConfig, LatticePlanner
from asrl_cli.behaviours.local_plan import FrenetLocalPlanner
from asrl_cli.behaviours.pure_pursuit import PurePursuit, sample_speed_scale
from asrl_cli.behaviours.vehicle_control import (
    F1TENTH,
    lookahead_point,
    project_onto_path,
    pure_pursuit_steer,
    slip_to_steer,
    speed_control,
    steer_to_slip,
    to_model_input,
)
from asrl_cli.model.context import CompileContext
from asrl_cli.model.dynamics import LIBRARY, CompiledModel, compile_model
from asrl_cli.scenario.errors import ScenarioError
from asrl_cli.scenario.loader import load_document, validate
from asrl_cli.scenario.registry import load_scenario
from asrl_cli.scenario.schema import DynamicsModel
from asrl_cli.worlds.collision import TrackSegments, boundary_clearance, car_collisions
from asrl_cli.worlds.lidar import Lidar
from asrl_cli.worlds.raceline import Raceline, min_curvature_raceline
from asrl_cli.worlds.track import Track
from asrl_cli.worlds.track_files import read_track

TRACKS_DIR = Path(__file__).resolve().parents[1] / "tracks"
SHIPPED = sorted(p.stem for p in TRACKS_DIR.glob("*.yaml"))
DT = 0.01  # sim step, s
CONTROL_EVERY = 2  # sim steps per planner call (0.02 s)
RACELINE_MARGIN_M = 0.35  # half a car width plus 0.2 m


@cache
def bicycle() -> CompiledModel:
    spec = validate(load_document(LIBRARY / "kinematic_bicycle.yaml"), DynamicsModel)
    return compile_model(spec, DT, CompileContext(None))


@cache
def track(name: str) -> Track:
    return read_track(TRACKS_DIR / f"{name}.yaml")


@cache
def raceline(name: str) -> Raceline:
    return min_curvature_raceline(track(name), RACELINE_MARGIN_M)


def raceline_pose(rl: Raceline, s_track: float) -> np.ndarray:
    """[x, y, psi] of the raceline point nearest to centerline arc length ``s_track``."""
    tr_len = float(rl.s_track.max()) if rl.s_track is not None else rl.length
    i = int(np.argmin(np.abs((rl.s_track - s_track + 0.5 * tr_len) % tr_len - 0.5 * tr_len)))
    return np.array([rl.x[i], rl.y[i], rl.heading[i]])


class Sim:
    """Cars on a track: the compiled bicycle, lap progress and collision bookkeeping."""

    def __init__(self, name: str, poses: np.ndarray, speeds: np.ndarray):
        self.track = track(name)
        self.segments = TrackSegments(self.track)
        self.model = bicycle()
        self.x = np.column_stack([poses, speeds]).astype(float)
        self.theta = np.tile(self.model.param_defaults, (len(poses), 1))
        self.s, _ = self.track.to_frenet(self.x[:, :2])
        self.progress = np.zeros(len(poses))
        self.min_clearance = np.inf
        self.car_contact = False
        self.steps = 0

    def step(self, u: np.ndarray, static: np.ndarray | None = None) -> None:
        """One 0.01 s step; ``static`` (m, 3) are parked cars that count for car-car contact."""
        self.x = self.model.step_batch(self.x, u, self.theta)
        self.steps += 1
        s, _ = self.track.to_frenet(self.x[:, :2], self.s)
        self.progress += self.track.ds(s, self.s)
        self.s = s
        clear = boundary_clearance(self.segments, self.x[:, :3], s)
        self.min_clearance = min(self.min_clearance, float(clear.signed.min()))
        cars = self.x[:, :3] if static is None else np.vstack([self.x[:, :3], static])
        self.car_contact |= bool(car_collisions(cars).any())


@pytest.mark.parametrize(
    ("name", "scales"),
    [("general", (0.9, 0.75, 0.6)), ("oval", (0.85, 0.7)), ("hairpins", (0.8,))],
)
def test_pure_pursuit_opponents_complete_a_lap(name, scales):
    rl = raceline(name)
    scales = np.array(scales)
    # The fastest car starts in front, 4 m apart (as the authors' 3-4 m grid), all from rest.
    starts = 4.0 * np.arange(len(scales))[::-1]
    sim = Sim(name, np.array([raceline_pose(rl, s) for s in starts]), np.zeros(len(scales)))
    pp = PurePursuit(rl)
    limit = int(1.6 * rl.lap_time / scales.min() / DT)
    while sim.progress.min() < sim.track.length and sim.steps < limit:
        if sim.steps % CONTROL_EVERY == 0:
            cmd = pp.act(sim.x[:, :3], sim.x[:, 3], scales)
            u = to_model_input(cmd.steer, cmd.speed, sim.x[:, 3])
        sim.step(u)
    assert sim.progress.min() >= sim.track.length, "a car did not finish its lap"
    assert not sim.car_contact
    assert sim.min_clearance > 0.0, "a car touched a wall"


def test_straight_line_crosses_finish_at_analytic_time():
    # Oval: s = 0 at the origin, the bottom straight runs along +x from x = -7.5 to 7.5.
    tr = track("oval")
    v, x0 = 4.0, -5.0
    sim = Sim("oval", np.array([[x0, 0.3, 0.0]]), np.array([v]))
    assert sim.s[0] == pytest.approx(tr.length + x0, abs=1e-6)
    u = np.zeros((1, 2))  # no acceleration, no slip: a straight line at constant speed
    crossing = None
    while sim.steps < 300 and crossing is None:
        s_prev = float(sim.s[0])
        sim.step(u)
        s = float(sim.s[0])
        if s < s_prev - 0.5 * tr.length:  # wrapped past the finish line
            frac = (tr.length - s_prev) / (s + tr.length - s_prev)
            crossing = (sim.steps - 1 + frac) * DT
    assert crossing == pytest.approx(-x0 / v, abs=1e-6)


def test_follow_the_gap_laps_the_oval():
    sim = Sim("oval", np.array([[*track("oval").position(0.0), 0.0]]), np.zeros(1))
    lidar = Lidar(sim.track, segments=sim.segments)
    ftg = FollowTheGap(lidar.n_beams, lidar.fov_rad)
    found = calls = 0
    while sim.progress[0] < sim.track.length and sim.steps < 4000:
        if sim.steps % CONTROL_EVERY == 0:
            calls += 1
            psi_track = float(sim.track.heading(sim.s[0]))
            heading_error = float(np.angle(np.exp(1j * (sim.x[0, 2] - psi_track))))
            act = ftg.act(lidar.scan(sim.x[0, :3]), 0.6, heading_error)
            found += act.gap_found
            u = to_model_input([act.steer], [act.speed], sim.x[:, 3])
        sim.step(u)
    assert sim.progress[0] >= sim.track.length
    assert sim.min_clearance > 0.0
    assert found == calls  # a gap was always there on an empty oval


def test_follow_the_gap_without_gap_brakes_and_aligns():
    ftg = FollowTheGap()
    act = ftg.act(np.full(1080, 0.4), 1.0, heading_error_rad=0.2)
    assert not act.gap_found and act.speed == 0.0 and act.steer < 0.0
    assert np.isfinite(act.steer)
    act = ftg.act(np.full(1080, 0.4), 1.0, heading_error_rad=-3.0)
    assert act.steer == pytest.approx(F1TENTH.steer_max)


def test_lattice_passes_a_static_car_on_the_raceline():
    name = "general"
    rl = raceline(name)
    s_obstacle = 12.0  # on the main straight
    parked = raceline_pose(rl, s_obstacle)[None]
    opponents = np.column_stack([parked, [0.0]])
    sim = Sim(name, raceline_pose(rl, 0.0)[None], np.array([5.0]))
    planner = LatticePlanner(sim.track, rl)
    while sim.progress[0] < s_obstacle + 6.0 and sim.steps < 1000:
        if sim.steps % CONTROL_EVERY == 0:
            cmd = planner.act(sim.x[0, :3], sim.x[0, 3], opponents, float(sim.s[0]))
            u = to_model_input([cmd.steer], [cmd.speed], sim.x[:, 3])
        sim.step(u, static=parked)
    assert sim.progress[0] >= s_obstacle + 6.0, "the ego did not get past the parked car"
    assert not sim.car_contact
    assert sim.min_clearance > 0.0


@pytest.mark.parametrize("every", [1, 3, 5])
def test_lattice_replans_exactly_every_n_steps(every):
    name = "oval"
    rl = raceline(name)
    planner = LatticePlanner(track(name), rl, LatticeConfig(replan_every_steps=every))
    sim = Sim(name, raceline_pose(rl, 0.0)[None], np.array([3.0]))
    flags = []
    for _ in range(23):
        cmd = planner.act(sim.x[0, :3], sim.x[0, 3], None, float(sim.s[0]))
        flags.append(cmd.replanned)
        for _ in range(CONTROL_EVERY):
            sim.step(to_model_input([cmd.steer], [cmd.speed], sim.x[:, 3]))
    assert planner.replan_steps == list(range(0, 23, every))
    assert [i for i, f in enumerate(flags) if f] == planner.replan_steps
    assert cmd.plan.n_candidates == 3 * 11 * 5
    planner.reset()
    assert planner.step_count == 0 and planner.current_plan is None


@pytest.mark.parametrize("name", SHIPPED)
def test_local_plan_lateral_is_lateral(name):
    tr = track(name)
    planner = FrenetLocalPlanner(tr)
    rng = np.random.default_rng(2)
    n = 50
    s = rng.uniform(0.0, tr.length, n)
    wl, wr = tr.widths(s)
    e = rng.uniform(-0.5 * wr, 0.5 * wl)
    poses = np.column_stack([tr.to_cartesian(s, e), tr.heading(s) + rng.uniform(-0.3, 0.3, n)])
    v = rng.uniform(0.0, 8.0, n)
    speed_action = rng.uniform(-1.0, 1.0, n)
    left = planner.plan(poses, v, np.column_stack([np.ones(n), speed_action]), s)
    right = planner.plan(poses, v, np.column_stack([-np.ones(n), speed_action]), s)
    centre = planner.plan(poses, v, np.column_stack([np.zeros(n), speed_action]), s)
    s_left, ey_left = tr.to_frenet(left.target_xy, left.target_s)
    s_right, ey_right = tr.to_frenet(right.target_xy, right.target_s)
    s_centre, ey_centre = tr.to_frenet(centre.target_xy, centre.target_s)
    assert np.all(ey_left > 0.0) and np.all(ey_right < 0.0)
    np.testing.assert_allclose(np.abs(ey_centre), 0.0, atol=1e-6)
    # Same s for all three, and that s is the car's s plus l(v).
    for got in (s_left, s_right, s_centre):
        np.testing.assert_allclose(tr.ds(got, left.target_s), 0.0, atol=1e-6)
    np.testing.assert_allclose(tr.ds(left.target_s, s), planner.lookahead(v), atol=1e-9)
    wl_t, wr_t = tr.widths(left.target_s)
    np.testing.assert_allclose(ey_left, wl_t - planner.lateral_margin_m, atol=1e-6)
    np.testing.assert_allclose(ey_right, -(wr_t - planner.lateral_margin_m), atol=1e-6)
    np.testing.assert_allclose(left.speed, (speed_action + 1.0) / 2.0 * 8.0)
    # The spline starts at the car and ends at the target, tangent to the track there.
    np.testing.assert_allclose(left.path_xy[:, 0], poses[:, :2], atol=1e-12)
    np.testing.assert_allclose(left.path_xy[:, -1], left.target_xy, atol=1e-12)
    cmd = planner.act(poses, v, np.column_stack([np.ones(n), speed_action]), s)
    assert np.all(np.abs(cmd.steer) <= F1TENTH.steer_max)


def test_a_centerline_plan_ignores_the_lateral_action():
    """lateral: centerline (the authors' action in effect): the target is on the centreline
    whatever a0 is, and the speed and lookahead are those of the offset planner."""
    tr = track(SHIPPED[0])
    offset, centre = FrenetLocalPlanner(tr), FrenetLocalPlanner(tr, lateral=False)
    rng = np.random.default_rng(3)
    n = 40
    s = rng.uniform(0.0, tr.length, n)
    poses = np.column_stack([tr.to_cartesian(s, np.zeros(n)), tr.heading(s)])
    v, speed_action = rng.uniform(0.0, 8.0, n), rng.uniform(-1.0, 1.0, n)
    plans = [
        centre.plan(poses, v, np.column_stack([np.full(n, a0), speed_action]), s)
        for a0 in (-1.0, 0.3, 1.0)
    ]
    reference = offset.plan(poses, v, np.column_stack([np.zeros(n), speed_action]), s)
    for plan in plans:
        np.testing.assert_array_equal(plan.target_ey, 0.0)
        np.testing.assert_array_equal(plan.path_xy, reference.path_xy)
        np.testing.assert_array_equal(plan.speed, reference.speed)


def test_an_unknown_lateral_mode_is_refused_with_its_line(tmp_path: Path):
    base = Path(__file__).resolve().parents[1] / "scenarios" / "racing_2opp_nofilter.yaml"
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        f"asrl: 1\nextends: {base}\nname: bad\n"
        "agents:\n  ego:\n    nominal: {lateral: sideways}\n"
    )
    with pytest.raises(ScenarioError) as err:
        load_scenario(bad)
    text = str(err.value)
    assert "bad.yaml:6:" in text and "'offset'" in text and "'centerline'" in text


def test_vehicle_control_conversions():
    delta = np.linspace(-0.4, 0.4, 9)
    np.testing.assert_allclose(slip_to_steer(steer_to_slip(delta)), delta, atol=1e-12)
    # beta = atan(lr / (lf + lr) tan(delta)), paper appendix.
    assert steer_to_slip(0.3) == pytest.approx(np.arctan(0.17145 / 0.3302 * np.tan(0.3)))
    u = to_model_input([1.0, -1.0, 0.0], [20.0, 0.0, 3.0], [0.0, 5.0, 3.0])
    np.testing.assert_allclose(u[:, 1], [0.22, -0.22, 0.0])  # slip clipped to +-0.22
    np.testing.assert_allclose(u[:, 0], [9.51, -9.51, 0.0])  # acceleration clipped to +-9.51
    a = speed_control([2.0, 2.0, 10.0], [2.5, 1.5, 11.0])
    np.testing.assert_allclose(a[:2], [4.755 * 0.5, -19.02 * 0.5])
    assert a[2] == pytest.approx(min(4.755, 9.51 * 7.319 / 10.0))


def test_pure_pursuit_uses_the_interpolated_lookahead_point():
    path = np.column_stack([np.arange(0.0, 5.0, 1.0), np.zeros(5)])  # vertices 1 m apart
    poses = np.array([[0.2, 0.3, 0.0], [1.1, -0.2, 0.1]])
    seg, t = project_onto_path(poses[:, :2], path)
    target = lookahead_point(poses[:, :2], path, seg, t, 1.5)
    np.testing.assert_allclose(np.hypot(*(target - poses[:, :2]).T), 1.5)
    np.testing.assert_allclose(target[:, 1], 0.0)
    assert not np.any(np.isin(target[:, 0], path[:, 0]))  # not a vertex
    # Steering along the arc through that point: atan(wb * 2 dy / d^2) in the body frame.
    steer = pure_pursuit_steer(poses, path, 1.5, 0.33)
    dx, dy = target[0] - poses[0, :2]
    assert steer[0] == pytest.approx(np.arctan(0.33 * 2.0 * -0.3 / (dx * dx + dy * dy)))
    # A path per car gives the same result as the shared path.
    per_car = np.broadcast_to(path, (2, *path.shape))
    np.testing.assert_allclose(pure_pursuit_steer(poses, per_car, 1.5, 0.33), steer)


def test_speed_scale_sampling():
    scales = sample_speed_scale(np.random.default_rng(0), 4000)
    assert scales.min() >= 0.0 and scales.max() <= 1.0
    assert scales.mean() == pytest.approx(0.6, abs=0.005)
    assert scales.std() == pytest.approx(0.05, abs=0.005)
