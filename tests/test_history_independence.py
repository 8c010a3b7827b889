"""An episode is a function of (scenario, controller, seed) alone: run first in a fresh env or
after other episodes in the same env, it gives bit-identical results, step by step.

The case that once failed: the filter's osqp workspace carried its scaling from one episode to
the next, so `asrl eval --workers 2` (episodes split over fresh envs) differed from one worker
in the last bits of mean_intervention."""

from __future__ import annotations

import hashlib
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from asrl_cli.evaluation.controllers import setup_controller
from asrl_cli.evaluation.runner import episode_seeds

POLICIES = Path(__file__).resolve().parents[1] / "policies"

# (scenario, overrides, gamma, od_cbf, policy): S-CBF, OD-CBF and a policy in both domains.
# The racing episodes are cut to 4 s so the case stays CI-sized; OD-CBF always solves with osqp.
SHORT_RACE = ["world.timeout_s=4.0"]
CASES = {
    "navigation-scbf": ("navigation", [], 0.5, None, None),
    "navigation-odcbf": ("navigation", [], None, 0.5, None),
    "navigation-policy": ("navigation", [], None, None, POLICIES / "navigation.pt"),
    "racing-scbf": ("racing_2opp", SHORT_RACE, 0.5, None, None),
    "racing-odcbf": ("racing_2opp", SHORT_RACE, None, 0.5, None),
    "racing-policy": ("racing_2opp", SHORT_RACE, None, None, POLICIES / "racing_2opp.pt"),
}


def _episode_digest(env, controller, seed: int) -> tuple[str, dict]:
    """(sha256 of every step's observation, reward, cost, filtered input and h; the episode's
    summary numbers) for one episode: equal digests mean bit-identical episodes."""
    digest = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    controller.reset(seed)
    digest.update(np.ascontiguousarray(obs).tobytes())
    done, total_r, steps = False, 0.0, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(controller.act(obs))
        for part in (obs, [reward, info["cost"], info["intervention"]], info["h"]):
            digest.update(np.ascontiguousarray(part, dtype=float).tobytes())
        total_r += reward
        steps += 1
        done = terminated or truncated
    return digest.hexdigest(), {"return": total_r, "steps": steps, "h_min": info["h_min"]}


@pytest.mark.parametrize("case", list(CASES))
def test_an_episode_does_not_depend_on_the_episodes_before_it(case):
    scenario, overrides, gamma, od_cbf, policy = CASES[case]
    seeds = episode_seeds(7, 3)
    target = seeds[-1]

    def fresh():
        _, env, controller, _ = setup_controller(
            scenario, overrides, gamma, od_cbf, policy, stochastic=False, nominal=None
        )
        return env, controller

    env, controller = fresh()
    first = _episode_digest(env, controller, target)
    env.close()

    env, controller = fresh()
    for seed in seeds[:-1]:  # other episodes run before it in the same env
        _episode_digest(env, controller, seed)
    after = _episode_digest(env, controller, target)
    env.close()
    assert after == first


def test_eval_records_are_identical_whatever_ran_before(tmp_path):
    """The runner's per-episode records (full precision) for a seed run alone and as the last
    of a run of three, OD-CBF navigation (osqp on every QP)."""
    from asrl_cli.evaluation.runner import run_episodes

    seeds = episode_seeds(11, 3)
    records = []
    for run_seeds in ([seeds[-1]], seeds):
        _, env, controller, _ = setup_controller(
            "navigation", [], None, 0.5, None, stochastic=False, nominal=None
        )
        rec = asdict(run_episodes(env, controller, run_seeds)[-1])
        rec.pop("episode")  # its index in the run
        records.append(rec)
        env.close()
    alone, last = records
    assert alone.keys() == last.keys()
    for key in alone:
        a, b = alone[key], last[key]
        if isinstance(a, float) and np.isnan(a):
            assert np.isnan(b), key
        else:
            assert a == b, key
