"""A barrier's `robust_margin` tightens its CBF row by exactly that much and nothing else, and on
the racing walls it is what keeps h >= 0 on slack-free steps (issue 11, part 4's goal)."""

from __future__ import annotations

import numpy as np
import pytest

import asrl_cli
from asrl_cli.evaluation.runner import BuiltinController
from asrl_cli.scenario.errors import ScenarioError
from asrl_cli.scenario.registry import load_scenario

FIXED = {"safety.class_k.gamma": "fixed", "safety.class_k.value": "0.5"}
NO_MARGIN = {f"safety.barriers.{i}.robust_margin": "0" for i in (0, 1)}  # wall_left, wall_right
WALLS = slice(0, 2)


def _racing(**overrides: str):
    env = asrl_cli.make("racing_2opp", **FIXED, **overrides)
    env.reset(seed=3)
    return env


def test_the_margin_shifts_h_next_by_its_size_and_leaves_h_and_the_gradient() -> None:
    tight, loose = _racing().unwrapped, _racing(**NO_MARGIN).unwrapped
    margins = np.array([b.robust_margin for b in tight.compiled.ego_plan.barriers[WALLS]])
    assert np.all(margins > 0)  # the shipped walls carry one
    u = np.array([1.5, 0.1])
    (h_t, next_t, grad_t, _), (h_l, next_l, grad_l, _) = (
        e._barrier_rows(u) for e in (tight, loose)
    )
    np.testing.assert_array_equal(h_t, h_l)
    np.testing.assert_array_equal(grad_t, grad_l)
    np.testing.assert_allclose(next_l[WALLS] - next_t[WALLS], margins, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(next_t[2:], next_l[2:])  # the opponent rows carry none


def _wall_h_below_zero_share(steps: int, **overrides: str) -> float:
    """Share of slack-free RL steps ending with a wall h < 0, built-in controller."""
    env = _racing(**overrides)
    controller = BuiltinController(env)
    obs, _ = env.reset(seed=0)
    below, free, episodes = 0, 0, 0
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(controller.act(obs))
        if info["qp_infeasible"] == 0:
            free += 1
            below += bool(np.min(info["h"][WALLS]) < 0)
        if terminated or truncated:
            episodes += 1
            obs, _ = env.reset(seed=episodes)
    assert free > 0.9 * steps
    return below / free


def test_the_walls_margin_keeps_h_nonnegative_on_slack_free_steps() -> None:
    """Without the margin h rides at 0 where the raceline meets the walls' boundary and a
    sub-millimetre miss of the one-step prediction ends many steps below 0; with 1 mm, at most
    2 % of the slack-free steps (the goal of issue 11; benchmarks/wall_violations_per_track.py
    measures every circuit)."""
    assert _wall_h_below_zero_share(400) <= 0.02
    assert _wall_h_below_zero_share(400, **NO_MARGIN) > 0.05


@pytest.mark.parametrize("value", ["-0.001", ".nan", ".inf"])
def test_a_negative_or_non_finite_margin_is_refused_with_its_position(value: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("racing_2opp", [f"safety.barriers.0.robust_margin={value}"])
    problem = info.value.problems[0]
    assert "robust_margin" in str(info.value)
    assert problem.pos.line == 1 and problem.pos.col > 1
