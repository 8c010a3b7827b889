"""No safety layer (`agents.ego.safety.filter: false`): the baselines' scenarios have the ASRL
end-to-end scenarios' observation, reward, cost and action head, no gamma head, and apply the
nominal input as it is."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

import asrl_cli
from asrl_cli.cli import app
from asrl_cli.scenario.errors import ScenarioError
from asrl_cli.scenario.registry import load_scenario


def _rollout(env, actions, seed: int):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    infos = []
    for a in actions:
        obs, r, terminated, truncated, info = env.step(a)
        out.append(obs)
        infos.append((r, info, terminated, truncated))
        if terminated or truncated:
            break
    return out, infos


def test_navigation_nofilter_matches_e2e_without_the_gamma_head() -> None:
    e2e = asrl_cli.make("navigation_e2e")
    bare = asrl_cli.make("navigation_e2e_nofilter")
    assert e2e.unwrapped.action_heads == {"action": 2, "gamma": 1}
    assert bare.unwrapped.action_heads == {"action": 2, "gamma": 0}
    assert bare.observation_space == e2e.observation_space
    assert bare.action_space.shape == (2,)
    obs_e2e, _ = e2e.reset(seed=3)
    obs_bare, _ = bare.reset(seed=3)
    np.testing.assert_array_equal(obs_e2e, obs_bare)  # same episode, same observation

    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(60, 2)).astype(np.float32)
    _, infos = _rollout(bare, actions, seed=3)
    for reward, info, terminated, _ in infos:
        assert info["qp_status"] == "filter off"
        assert info["intervention"] == 0.0  # the nominal input is applied as it is
        assert info["qp_solves"] > 0 and info["qp_infeasible"] == 0
        assert np.isfinite(info["h_min"])  # the barrier is still evaluated and reported
        assert info["cost"] in (0.0, 1.0) and (info["cost"] == 0.0 or terminated)
        assert np.isfinite(reward)


def test_racing_nofilter_has_no_gamma_heads() -> None:
    env = asrl_cli.make("racing_2opp_nofilter")
    assert env.unwrapped.action_heads == {"action": 2, "gamma": 0}
    spec = load_scenario("racing_2opp").spec
    bare = load_scenario("racing_2opp_nofilter").spec
    assert bare.observation == spec.observation and bare.reward == spec.reward
    assert bare.world == spec.world and bare.agents.opponents == spec.agents.opponents
    assert bare.agents.ego.nominal == spec.agents.ego.nominal
    assert bare.training.frame_stack == spec.training.frame_stack
    obs, _ = env.reset(seed=1)
    obs, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["qp_status"] == "filter off" and info["intervention"] == 0.0
    assert obs.shape == env.observation_space.shape


def test_only_the_egos_filter_can_be_switched_off() -> None:
    with pytest.raises(ScenarioError, match="only the ego's safety filter"):
        asrl_cli.make("navigation", **{"agents.others.safety.filter": False})


def test_eval_without_a_safety_layer_needs_no_gamma() -> None:
    runner = CliRunner()
    result = runner.invoke(
        app, ["eval", "--scenario", "navigation_e2e_nofilter", "--episodes", "2", "--seed", "1"]
    )
    assert result.exit_code == 0, result.output
    assert "no safety" in " ".join(result.output.split())  # the title may wrap
    refused = runner.invoke(
        app, ["eval", "--scenario", "navigation_e2e_nofilter", "--gamma", "0.5", "--episodes", "1"]
    )
    assert refused.exit_code == 2 and "no safety layer" in " ".join(refused.output.split())
