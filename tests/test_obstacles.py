"""Static obstacles (issue 12, part 4): placed per episode clear of starts and goals, observed,
entered only as a collision, and kept out by a `for_each: obstacle` barrier on feasible steps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from typer.testing import CliRunner

import asrl_cli
from asrl_cli.cli import app
from asrl_cli.envs.factory import compile_file
from asrl_cli.model.compile import sample
from asrl_cli.safety.filter import SafetyFilter
from asrl_cli.scenario.schema import CircleObstacle, PolygonObstacle
from asrl_cli.worlds.obstacles import place

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
runner = CliRunner()

KEEP_OUT = """\
    - name: keep_out
      for_each: obstacle
      where:
        dp: "ego.p - obstacle.p"
        dist: "max(norm(dp), 1e-6)"
      h: "dot(dp, ego.v) / dist + sqrt(a_brake * max(dist - obstacle.r - margin, 0))"
      params: {a_brake: 6.4, margin: 0.5}
      gamma: obstacles
"""

SCENARIO = f"""\
asrl: 1
extends: {SCENARIOS / "navigation.yaml"}
name: obstacles
world:
  obstacles:
    - {{p: [15, 15], r: 3.0}}
    - {{p: [{{uniform: [5, 10]}}, {{uniform: [18, 25]}}], r: {{uniform: [1.5, 2.5]}}}}
    - {{polygon: [[20, 5], [25, 5], [25, 9]], offset: [{{uniform: [-1, 1]}}, 0]}}
agents:
  ego:
    safety: {{barriers: [collision, keep_out]}}
  others:
    safety: {{barriers: [collision, keep_out]}}
safety:
  barriers:
    - name: collision
      for_each: other
      where:
        dp: "ego.p - other.p"
        dv: "ego.v - other.v"
        dist: "max(norm(dp), 1e-6)"
      h: "dot(dp, dv) / dist + sqrt(a_brake * max(dist - D_s, 0))"
      params: {{D_s: 5.0, a_brake: 6.4}}
      gamma: agents
{KEEP_OUT}"""


def _scenario(tmp_path: Path, text: str = SCENARIO) -> str:
    path = tmp_path / "obstacles.yaml"
    path.write_text(text)
    return str(path)


def test_polygon_and_disc_signed_distances():
    rng = np.random.default_rng(0)
    obstacles = place(
        [
            PolygonObstacle(polygon=[(0, 0), (2, 0), (2, 2), (0, 2)]),
            CircleObstacle(p=(10.0, 0.0), r=1.0),
        ],
        rng,
        lambda v, _: float(v),
    )
    points = np.array([[1.0, 1.0], [3.0, 1.0], [1.0, -0.5], [10.0, 0.5], [12.0, 0.0]])
    d = obstacles.signed_distance(points)
    np.testing.assert_allclose(d[:, 0], [-1.0, 1.0, 0.5, np.hypot(8.0, 0.0), 10.0])
    np.testing.assert_allclose(
        d[:, 1], [np.hypot(9, 1) - 1, np.hypot(7, 1) - 1, np.hypot(9, 0.5) - 1, -0.5, 1.0]
    )
    np.testing.assert_allclose(obstacles.circles[0], [1.0, 1.0, np.sqrt(2.0)])  # bounding circle
    assert obstacles.contains(np.array([1.5, 0.2])) and not obstacles.contains(np.array([5.0, 5.0]))


def test_starts_and_goals_are_clear_and_obstacles_are_observed(tmp_path):
    env = asrl_cli.make(_scenario(tmp_path))
    base = env.unwrapped
    assert env.observation_space.shape == (4 + 7 * 6 + 4 * 3,)
    radii = set()
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        ep = base.ep
        clear = base.world.obstacle_clearance_m
        assert ep.obstacles.signed_distance(ep.x[:, :2]).min() >= clear - 1e-9
        assert ep.obstacles.signed_distance(ep.goals).min() >= clear - 1e-9
        # rows [present, dx, dy, r], the closest obstacle (by its boundary) first
        circles = ep.obstacles.circles
        order = np.argsort(ep.obstacles.signed_distance(ep.x[0, :2])[0])
        expected = np.column_stack(
            [np.ones(3), circles[order, :2] - ep.x[0, :2], circles[order, 2]]
        )
        np.testing.assert_allclose(obs[4 + 7 * 6 :].reshape(3, 4), expected, rtol=1e-6)
        radii.add(round(float(circles[1, 2]), 6))
    assert len(radii) > 1  # sampled per episode


def test_entering_an_obstacle_ends_the_episode_as_a_collision(tmp_path):
    """Without its obstacle barrier the ego is pushed into the central disc: the step that
    takes its centre inside terminates the episode with the collision cost."""
    text = SCENARIO.replace(
        "ego:\n    safety: {barriers: [collision, keep_out]}",
        "ego:\n    safety: {barriers: [collision]}",
    )
    env = asrl_cli.make(_scenario(tmp_path, text), **{"world.n_agents": 2})
    env.reset(seed=1)
    ep = env.unwrapped.ep
    ep.x[0, :4] = [15.0 - 3.3, 15.0, 5.0, 0.0]  # 0.3 m from the disc, driving into it
    ep.x[1, :2] = [1.0, 29.0]
    _, _, terminated, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert ep.obstacles.contains(ep.x[0, :2])
    assert terminated and info["collision"] and info["cost"] == 1.0


def test_a_robot_driven_at_an_obstacle_never_enters_it_on_feasible_steps(tmp_path):
    """The obstacle barrier's rows against the disc and the polygon's bounding circle, the ego
    pushed at an obstacle's centre at full acceleration, its true model in the filter: over
    2,000 steps that meet the QP without slack the centre never comes inside any obstacle."""
    compiled = compile_file(_scenario(tmp_path))
    model = compiled.model
    b = next(b for b in compiled.ego_plan.barriers if b.name == "keep_out")
    assert b.per_obstacle and b.affine_in_u
    theta = model.params({"kd": 0.04, "ka": 0.1})
    _, _, u_lo, u_hi = model.bounds(theta)
    filt = SafetyFilter.for_barriers(
        compiled.spec.safety, model.nu, [b], [3], ["obstacles"], forms=compiled.forms
    )
    filt.set_input_bounds(u_lo, u_hi)
    rng = np.random.default_rng(4)
    checked = near = 0
    while checked < 2000:
        obstacles = place(compiled.spec.world.obstacles, rng, sample)
        circles = obstacles.circles
        ego = np.concatenate([rng.uniform(0, 30, 2), rng.uniform(-3, 3, 2)])
        if obstacles.signed_distance(ego[:2]).min() < 1.0:
            continue
        target = circles[rng.integers(3), :2]
        gamma = np.array([rng.uniform(0.05, 1.0)])
        for _ in range(60):
            u_nom = u_hi * (target - ego[:2]) / max(np.linalg.norm(target - ego[:2]), 1e-9)
            h, hn, g = b.rows_batch(ego, u_nom, circles, b.param_defaults, theta, np.zeros((3, 0)))
            res = filt.solve(u_nom, h, hn, g, np.ones(3, bool), gamma)
            if res.infeasible:
                break
            ego = model.step_batch(ego[None], res.u[None], theta[None])[0]
            assert not obstacles.contains(ego[:2]), (ego, circles)
            near += bool(obstacles.signed_distance(ego[:2]).min() < 1.0)
            checked += 1
    assert near > 100  # the filter stopped it close to an obstacle many times


def test_an_obstacle_barrier_needs_obstacles(tmp_path):
    text = f"""\
asrl: 1
extends: {SCENARIOS / "navigation.yaml"}
name: no_obstacles
agents:
  ego:
    safety: {{barriers: [collision, keep_out]}}
safety:
  barriers:
    - name: collision
      for_each: other
      where:
        dp: "ego.p - other.p"
        dv: "ego.v - other.v"
        dist: "max(norm(dp), 1e-6)"
      h: "dot(dp, dv) / dist + sqrt(a_brake * max(dist - D_s, 0))"
      params: {{D_s: 5.0, a_brake: 6.4}}
      gamma: agents
{KEEP_OUT}"""
    result = runner.invoke(app, ["validate", _scenario(tmp_path, text)])
    assert result.exit_code == 2
    line = text.splitlines().index("      for_each: obstacle") + 1
    message = "for_each: obstacle, but the world has no obstacles"
    assert f"obstacles.yaml:{line}:17: safety.barriers[1].for_each: {message}" in result.output
