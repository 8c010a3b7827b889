"""The gymnasium contract of every shipped scenario, seeding, and the observation layout."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import asrl_cli
from asrl_cli.scenario.registry import shipped_scenarios


@pytest.mark.parametrize("name", shipped_scenarios())
def test_check_env_on_every_shipped_scenario(name):
    env = asrl_cli.make(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a gymnasium warning is a contract problem here
        check_env(env, skip_render_check=True)


def _rollout(env, seed, steps=30):
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    for t in range(steps):
        action = np.full(env.action_space.shape, np.sin(t), dtype=np.float32)
        obs, r, term, trunc, info = env.step(action)
        trace.append(np.concatenate([obs, [r, info["cost"]], info["h"]]))
        if term or trunc:
            obs, _ = env.reset()
    return np.concatenate(trace)


def test_same_seed_same_trajectory():
    a = _rollout(asrl_cli.make("navigation_e2e"), seed=3)
    b = _rollout(asrl_cli.make("navigation_e2e"), seed=3)
    c = _rollout(asrl_cli.make("navigation_e2e"), seed=4)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_reset_option_sets_agent_count_and_padding_is_zero_with_mask():
    env = asrl_cli.make("navigation")
    obs, info = env.reset(seed=0, options={"n_agents": 3})
    assert info["n_agents"] == 3
    rows = obs[4:].reshape(6, 7)
    assert np.all(rows[:2, 0] == 1.0)  # two neighbours present
    assert np.all(rows[2:] == 0.0)  # padding rows are exactly zero, flag included
    dists = np.linalg.norm(rows[:2, 1:3], axis=1)
    assert dists[0] <= dists[1]  # closest first
    with pytest.raises(ValueError):
        env.reset(options={"n_agents": 8})


def test_make_overrides_and_action_heads():
    env = asrl_cli.make("navigation_e2e", **{"world.n_agents": 4})
    assert env.unwrapped.action_heads == {"action": 2, "gamma": 1}
    _, info = env.reset(seed=1)
    assert info["n_agents"] == 4


def test_episode_ends_by_collision_success_or_timeout():
    env = asrl_cli.make("navigation", **{"world.timeout_steps": 30})
    env.reset(seed=2)
    steps, done = 0, False
    while not done:
        _, _, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
        steps += 1
        done = term or trunc
        if trunc:
            assert not (info["success"] or info["collision"]) and info["steps"] == 30
        if term:
            assert info["success"] or info["collision"]
            assert info["cost"] == float(info["collision"])
    assert steps <= 10


def test_render_rgb_array():
    env = asrl_cli.make("navigation", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 5  # something was drawn


def test_episode_does_not_depend_on_earlier_episodes():
    """The QP's warm start and step size are reset with the env: seed 5 gives the same
    episode first or after others (what makes eval results independent of worker count)."""
    env = asrl_cli.make("navigation", **{"world.n_agents": 7})

    def episode(seed):
        env.reset(seed=seed)
        out, done = [], False
        while not done:
            obs, r, term, trunc, info = env.step(np.array([-0.4], dtype=np.float32))
            out.append(np.concatenate([obs, info["h"], [r, info["intervention"]]]))
            done = term or trunc
        return np.concatenate(out)

    first = episode(5)
    for s in (1, 2, 3):
        episode(s)
    np.testing.assert_array_equal(first, episode(5))


def test_residual_waypoint_zero_action_is_the_builtin_waypoint():
    """With waypoint_residual a zero action drives as the built-in waypoint towards the goal
    (one decision per simulation step, where both aim alike), and an action shifts it."""
    over = {"world.frame_skip": 1, "safety.class_k.gamma": "fixed", "safety.class_k.value": 0.5}
    plain = asrl_cli.make("navigation_e2e", **over)
    residual = asrl_cli.make(
        "navigation_e2e", **over, **{"agents.ego.nominal.waypoint_residual": True}
    )
    obs_p, _ = plain.reset(seed=5)
    obs_r, _ = residual.reset(seed=5)
    np.testing.assert_array_equal(residual.unwrapped.builtin_action(), np.zeros(2))
    for _ in range(40):
        obs_p, r_p, *_ = plain.step(plain.unwrapped.builtin_action())  # float64: no rounding
        obs_r, r_r, *_ = residual.step(np.zeros(2, dtype=np.float32))
        np.testing.assert_allclose(obs_r, obs_p, atol=1e-9)
        assert r_r == pytest.approx(r_p, abs=1e-12)
    inner = residual.unwrapped
    p0, towards_goal = inner.ep.x[0, :2].copy(), inner._goal_waypoint()
    correction = np.array([0.5, -0.75])
    residual.step(correction.astype(np.float32))  # the correction is added, then clipped
    expected = p0 + np.clip(towards_goal + correction, -1.0, 1.0) * 1.0  # box 1 m
    np.testing.assert_allclose(inner.ep.target[0, :2], expected, atol=1e-12)
