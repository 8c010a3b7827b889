"""The domain seam: every shipped scenario meets the env contract (`check_safe_env`) and is a
gymnasium id; the checker catches broken envs; a toy domain registered from this file runs
through the generic callers (factory, runner, summaries, tables) with no change to them."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import asrl_cli
from asrl_cli.envs import domains
from asrl_cli.envs.checker import SafeEnvProblems, check_safe_env
from asrl_cli.envs.contract import (
    EnvDescription,
    MetricSpec,
    SafeEnv,
    StepInfo,
    summary_metrics_of,
)
from asrl_cli.envs.domains import BenchKnobs, Domain, domain_for_metrics, register_domain
from asrl_cli.envs.factory import env_from_compiled, make_env
from asrl_cli.envs.registration import env_id
from asrl_cli.evaluation.runner import BuiltinController, episode_seeds, run_episodes, summarize
from asrl_cli.evaluation.tables import grid_metrics, headline_metrics, summary_row
from asrl_cli.scenario.registry import shipped_scenarios

PACKAGE = Path(asrl_cli.__file__).parent
KIND = r"""["'](racing|navigation)["']"""
BRANCH = re.compile(  # world.kind == ..., == "racing", ("navigation", "racing")
    rf"""world\.kind\s*[=!]=|[=!]=\s*{KIND}|{KIND}\s*[=!]=|\(\s*{KIND}\s*,\s*{KIND}"""
)


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_scenario_meets_the_env_contract(name: str) -> None:
    env = gym.make(env_id(name))
    assert isinstance(env.unwrapped, SafeEnv)
    check_safe_env(env, seed=3)


def test_gymnasium_make_passes_overrides() -> None:
    env = gym.make(env_id("navigation"), overrides=["world.n_agents=3"])
    env.reset(seed=0)
    assert env.unwrapped.n_agents == 3


def test_checker_names_a_missing_info_key_and_a_wrong_type() -> None:
    env = make_env("navigation")

    original = env.step

    def step(action):
        obs, r, term, trunc, info = original(action)
        del info["h_min"]
        info["qp_status"] = 3
        return obs, r, term, trunc, info

    env.step = step
    with pytest.raises(SafeEnvProblems) as err:
        check_safe_env(env)
    assert "info has no 'h_min'" in str(err.value)
    assert "info['qp_status'] is int" in str(err.value)


def test_checker_finds_an_episode_that_a_seed_does_not_fix() -> None:
    env = make_env("navigation")
    original, draws = env.step, np.random.default_rng()  # unseeded: differs between runs

    def step(action):
        obs, r, term, trunc, info = original(action)
        return obs, r + float(draws.uniform()), term, trunc, info

    env.step = step
    with pytest.raises(SafeEnvProblems, match="does not give the same episode twice"):
        check_safe_env(env)


def test_checker_refuses_an_env_without_the_contract() -> None:
    with pytest.raises(SafeEnvProblems, match="not a SafeEnv"):
        check_safe_env(gym.make("CartPole-v1"))


# ------------------------------------------------------------------ a toy domain, this file only


class ToyInfo(StepInfo):
    bumps: int


class ToyEnv(gym.Env):
    """A point on a line driven to x = 1 at up to 0.3 per step, kept below a wall at x = 1.2
    by a one-row barrier h = 1.2 - x (a clipped step stands in for the QP)."""

    metrics = MetricSpec(
        summary={"bumps": "mean_bumps"}, headline=("success_rate", "collision_rate", "mean_bumps")
    )
    info_type = ToyInfo
    episodes = 1

    def __init__(self, compiled, render_mode=None):
        self.compiled = compiled
        self.action_heads = {"action": 1, "gamma": 0}
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(1,), dtype=np.float32)
        self.x, self.t, self.bumps = 0.0, 0, 0

    @property
    def n_agents(self) -> int:
        return 1

    @property
    def elapsed_s(self) -> float:
        return 0.1 * self.t

    def builtin_action(self):
        return np.array([np.clip((1.0 - self.x) / 0.3, -1, 1)])

    def describe(self):
        return EnvDescription(1, dict(self.action_heads), [1], {"u": 1, "gamma": 0, "slack": 0},
                              1, [], 0.1, 1, 20)  # fmt: skip

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t, self.bumps = float(self.np_random.uniform(-1, 0)), 0, 0
        return np.array([self.x], np.float32), {}

    def step(self, action):
        u = 0.3 * float(np.clip(action[0], -1, 1))
        safe = min(u, 1.2 - self.x)  # h(x + u) >= 0
        self.bumps += int(safe < u)
        self.x += safe
        self.t += 1
        success, truncated = abs(self.x - 1.0) < 0.05, self.t >= 20
        info = ToyInfo(
            cost=0.0, collision=False, success=success, h=np.array([1.2 - self.x]),
            h_min=1.2 - self.x, slack=np.zeros(1), slack_max=0.0, intervention=abs(u - safe),
            qp_status="nominal safe", qp_iterations=0, qp_infeasible=0, qp_solves=1,
            fallback=0, gamma=np.zeros(0), gamma_requested=np.zeros(0), min_distance=np.inf,
            steps=self.t, bumps=self.bumps,
        )  # fmt: skip
        if success or truncated:
            info["episode_metrics"] = {"bumps": float(self.bumps)}
        return np.array([self.x], np.float32), 0.0, success, truncated and not success, info


@pytest.fixture
def toy_domain():
    domain = register_domain(
        Domain(
            kind="toy",
            compile=lambda loaded: SimpleNamespace(loaded=loaded, spec=loaded.spec),
            env=ToyEnv,
            bench=BenchKnobs("n_agents", False, lambda c: 1, lambda n: []),
        )
    )
    yield domain
    del domains.DOMAINS["toy"]


def test_a_toy_domain_runs_through_the_generic_callers(toy_domain) -> None:
    loaded = SimpleNamespace(spec=SimpleNamespace(world=SimpleNamespace(kind="toy")), sha256="0")
    compiled = domains.domain_of("toy").compile_scenario(loaded)
    env = env_from_compiled(compiled)
    check_safe_env(env)
    records = run_episodes(env, BuiltinController(env), episode_seeds(0, 4))
    summary = summarize(
        records, seed=0, scenario_sha256="0", controller="toy",
        domain_metrics=summary_metrics_of(env),
    )  # fmt: skip
    assert summary["success_rate"] == 1.0 and "mean_bumps" in summary
    row = summary_row(summary)
    assert domain_for_metrics(row) is toy_domain
    assert headline_metrics(row) == ["success_rate", "collision_rate", "mean_bumps"]
    assert grid_metrics(row) == ["success_rate", "collision_rate", "mean_bumps"]


def test_a_domain_is_registered_once(toy_domain) -> None:
    with pytest.raises(ValueError, match="already registered"):
        register_domain(toy_domain)
    with pytest.raises(ValueError, match="no domain for world kind 'nope'"):
        domains.domain_of("nope")


def test_shipped_results_are_told_apart_by_their_own_summary_figures() -> None:
    assert domain_for_metrics({"success_rate", "collision_rate"}).kind == "navigation"
    assert domain_for_metrics({"success_rate", "win_rate", "mean_rank"}).kind == "racing"


def test_no_world_kind_branch_outside_the_domains_table() -> None:
    """World kinds are named only by the table, the schema that defines them and their own
    domain's modules."""
    allowed = {"envs/domains.py", "scenario/schema.py", "envs/racing.py", "envs/navigation.py"}
    found = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel in allowed:
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#")[0]
            if BRANCH.search(code):
                found.append(f"{rel}:{n}: {line.strip()}")
    assert not found, "\n".join(found)
