"""Roles instead of conventions (issue 12, part 5): a model declares which states are its
position, velocity, heading and speed; the world, the MPC defaults and the observations follow
them, and size-1 states index as vectors of one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import asrl_cli
from asrl_cli.cli import app
from asrl_cli.envs.factory import compile_file
from asrl_cli.scenario.errors import ScenarioError

runner = CliRunner()

# A unicycle crowd with no hand-set state weights: the defaults follow the model's 4 states.
UNICYCLE = {
    "dynamics.robot.model": "unicycle",
    "agents.ego.params": "{}",
    "agents.others.params": "{}",
    "agents.ego.safety.filter_model": "{}",
    "safety.barriers.0.h": "dist - D_s",
    "safety.barriers.0.where": '{dist: "max(norm(ego.p - other.p), 1e-6)"}',
    "safety.class_k.gamma": "fixed",
    "safety.class_k.value": "0.3",
    "world.collision_distance_m": "2.0",
    "agents.others.safety": "{barriers: []}",
}

# The same robot written by hand, its position called q and its heading yaw.
ROBOT = """\
asrl: 1
name: roles
world: {kind: navigation, n_agents: 3, collision_distance_m: 2.0}
dynamics:
  robot:
    state: {q: 2, yaw: 1, speed: 1}
    input: {acc: 1, turn: 1}
    params: {v_max: 3.0}
    ode:
      q: "[speed * cos(yaw), speed * sin(yaw)]"
      yaw: "turn"
      speed: "acc"
    bounds: {acc: [-2, 2], turn: [-2, 2], speed: ["-v_max", "v_max"]}
    integrator: rk4
    ROLES
agents:
  ego: {dynamics: robot, safety: {barriers: [apart]}}
  others: {dynamics: robot}
safety:
  barriers:
    - name: apart
      for_each: other
      h: "norm(ego.q - other.q) - 2.5 + 0 * ego.yaw[0]"
  class_k: {gamma: fixed, value: 0.3}
"""
ROLES = "roles: {position: q, heading: yaw, speed: speed}"


def _robot(tmp_path: Path, roles: str = ROLES) -> Path:
    path = tmp_path / "roles.yaml"
    path.write_text(ROBOT.replace("ROLES", roles))
    return path


def test_default_state_weights_follow_the_model():
    nav = compile_file("navigation")
    np.testing.assert_array_equal(nav.state_weights["ego"], [10.0, 10.0, 1.0, 1.0])  # paper
    uni = compile_file("navigation", [f"{k}={v}" for k, v in UNICYCLE.items()])
    assert uni.model.roles == {"position": "p", "heading": "theta", "speed": "v"}
    np.testing.assert_array_equal(uni.state_weights["ego"], [10.0, 10.0, 0.0, 1.0])
    wrong = [*(f"{k}={v}" for k, v in UNICYCLE.items()), "agents.ego.nominal.state_weights=[1, 2]"]
    with pytest.raises(ScenarioError, match=r"needs 4 values \(one per state component: "):
        compile_file("navigation", wrong)


def test_unicycles_start_facing_their_goals_and_observe_their_velocity():
    env = asrl_cli.make("navigation", **UNICYCLE)
    obs, _ = env.reset(seed=3, options={"n_agents": 3})
    ep = env.unwrapped.ep
    to_goal = ep.goals - ep.x[:, :2]
    np.testing.assert_allclose(ep.x[:, 2], np.arctan2(to_goal[:, 1], to_goal[:, 0]))
    for _ in range(5):
        obs, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    ep = env.unwrapped.ep
    theta, v = ep.x[0, 2], ep.x[0, 3]
    assert abs(v) > 0.1  # it moves, so the observed velocity is not trivially zero
    np.testing.assert_allclose(obs[2:4], v * np.array([np.cos(theta), np.sin(theta)]), rtol=1e-6)


def test_a_model_names_its_position_with_roles(tmp_path):
    compiled = compile_file(str(_robot(tmp_path)))
    assert compiled.model.role_slice("position") == slice(0, 2)
    env = asrl_cli.make(str(_robot(tmp_path)))
    env.reset(seed=0)
    ep = env.unwrapped.ep
    to_goal = ep.goals - ep.x[:, :2]
    np.testing.assert_allclose(ep.x[:, 2], np.arctan2(to_goal[:, 1], to_goal[:, 0]))
    _, _, _, _, info = env.step(np.zeros(0, dtype=np.float32))
    assert np.isfinite(info["h_min"])


def test_a_model_without_a_position_is_refused_with_the_roles_fix(tmp_path):
    result = runner.invoke(app, ["validate", str(_robot(tmp_path, roles=""))])
    assert result.exit_code == 2
    assert "navigation robots need a planar position" in result.output
    assert "roles: {position: NAME}" in result.output


@pytest.mark.parametrize(
    "roles, message",
    [
        ("roles: {position: p}", "'p' is not a state (states: q, yaw, speed)"),
        ("roles: {position: yaw}", "the position is a state of size 2; 'yaw' has size 1"),
    ],
)
def test_a_wrong_role_is_refused_at_its_position(tmp_path, roles, message):
    path = _robot(tmp_path, roles=roles)
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    line = ROBOT.splitlines().index("    ROLES") + 1
    col = 5 + len("roles: {position: ")
    assert f"roles.yaml:{line}:{col}: dynamics.robot.roles.position: {message}" in result.output


def test_a_racing_car_needs_heading_and_speed_roles(tmp_path):
    result = runner.invoke(
        app,
        ["validate", "racing_2opp", "--set", "dynamics.car.model=single_integrator"],
    )
    assert result.exit_code == 2
    assert "a racing car model needs a heading" in result.output
