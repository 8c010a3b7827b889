"""The `DOMAINS` table: world kind -> how its scenarios compile, which env runs them, how
`asrl bench` sizes them, and how their results are tabled. Nothing else branches on a kind.

Entry points are "module:attribute" strings (as in `gymnasium.register`), loaded on first use,
so a navigation run never imports the racing stack. A new domain is one row here (or a
`register_domain` call), its compile function, its env class (implementing
`asrl_cli.envs.contract.SafeEnv`) and its world in the schema.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from asrl_cli.envs.contract import MetricSpec


def _load(entry: str | Callable) -> Any:
    if callable(entry):
        return entry
    module, _, name = entry.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class BenchKnobs:
    """How `asrl bench` runs a scenario with n robots (the ego included).

    :param count_option: the `reset(options=...)` key that sets the count.
    :param others_only: the option counts the other agents only (n - 1), not all n.
    :param capacity: robots a compiled scenario has room for.
    :param widen: scenario overrides that give a scenario room for n robots.
    """

    count_option: str
    others_only: bool
    capacity: Callable[[Any], int]
    widen: Callable[[int], list[str]]

    def reset_options(self, n: int) -> dict[str, int]:
        return {self.count_option: n - 1 if self.others_only else n}


@dataclass(frozen=True)
class Domain:
    """One row of the table.

    :param kind: the `world.kind` of its scenarios.
    :param compile: "module:function" (or the function): LoadedScenario -> compiled scenario;
        raises ScenarioError with every problem found.
    :param env: "module:Class" (or the class): (compiled, render_mode=...) -> SafeEnv.
    :param bench: how `asrl bench` sizes it.
    """

    kind: str
    compile: str | Callable
    env: str | Callable
    bench: BenchKnobs

    def compile_scenario(self, loaded):
        return _load(self.compile)(loaded)

    def env_class(self):
        return _load(self.env)

    @property
    def metrics(self) -> MetricSpec:
        """How its results are summarised and tabled: its env class's `metrics`."""
        return self.env_class().metrics


DOMAINS: dict[str, Domain] = {
    "navigation": Domain(
        kind="navigation",
        compile="asrl_cli.worlds.navigation_scenario:compile_navigation",
        env="asrl_cli.envs.navigation:NavigationEnv",
        bench=BenchKnobs(
            count_option="n_agents",
            others_only=False,
            capacity=lambda compiled: compiled.max_agents,
            widen=lambda n: [f"world.n_agents={n}", f"world.max_agents={n}"],
        ),
    ),
    "racing": Domain(
        kind="racing",
        compile="asrl_cli.worlds.racing_scenario:compile_racing",
        env="asrl_cli.envs.racing:RacingEnv",
        bench=BenchKnobs(
            count_option="n_opponents",
            others_only=True,
            capacity=lambda compiled: compiled.max_opponents + 1,
            widen=lambda n: [f"agents.opponents.max_count={n - 1}"],
        ),
    ),
}


def register_domain(domain: Domain) -> Domain:
    """Add a domain (a plug-in, or a test's toy); a kind is registered once."""
    if domain.kind in DOMAINS:
        raise ValueError(f"domain '{domain.kind}' is already registered")
    DOMAINS[domain.kind] = domain
    return domain


def domain_of(kind: str) -> Domain:
    """The row of a world kind; an unknown kind is a ValueError naming the known ones."""
    try:
        return DOMAINS[kind]
    except KeyError:
        known = ", ".join(DOMAINS)
        raise ValueError(f"no domain for world kind '{kind}' (known: {known})") from None


def domain_for_metrics(keys: Iterable[str]) -> Domain:
    """The domain whose results carry these summary keys: the one with the most of its own
    summary figures (`metrics.summary`) present; a domain without figures of its own matches
    any row, as the fallback."""
    keys = set(keys)
    score = {kind: len(set(d.metrics.summary.values()) & keys) for kind, d in DOMAINS.items()}
    fits = [d for kind, d in DOMAINS.items() if score[kind] or not d.metrics.summary]
    if not fits:
        raise ValueError(f"no domain writes the columns {sorted(keys)}")
    return max(fits, key=lambda d: score[d.kind])
