"""scripts/paper_claims.py judges the paper's six end-to-end claims: the paper's own figure (as
read off in baselines-notes 1.4) must pass every one, a run that breaks a claim must fail it,
and a claim without its runs is not judged."""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "paper_claims.py"
spec = importlib.util.spec_from_file_location("paper_claims", SCRIPT)
claims = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = claims  # dataclasses look their module up there
spec.loader.exec_module(claims)

# (return, cost, cumulative cost) at 1M steps; the paper's curves mapped onto algorithms the way
# its text allows (the PNG has no legend), CPPO-PID (not in the paper) given an unsafe curve.
PAPER_FIGURE = {
    "navigation": {
        "asrl": (0.52, 0.25, 900),
        "cppo_pid": (0.38, 0.70, 9000),
        "ppo_lag": (0.36, 0.72, 9000),
        "ipo": (0.41, 0.72, 9000),
        "ppo_saute": (0.30, 0.72, 9000),
        "cpo": (-0.30, 0.27, 3000),
        "ddpg_lag": (-0.07, 0.19, 2000),
        "td3_lag": (-0.09, 0.19, 2000),
    },
    "racing": {
        "asrl": (1.27, 0.19, 300),
        "cppo_pid": (0.80, 0.60, 900),
        "ppo_lag": (0.80, 0.58, 900),
        "ipo": (0.70, 0.65, 900),
        "ppo_saute": (0.93, 0.53, 900),
        "cpo": (0.44, 0.77, 900),
        "ddpg_lag": (0.50, 0.70, 900),
        "td3_lag": (1.45, 0.32, 700),
    },
}


def table(seeds: int = 3, drop: tuple[tuple[str, str], ...] = ()) -> dict:
    return {
        (domain, name): claims.Row(name, seeds, 1_000_000, ret, cost, total)
        for domain, runs in PAPER_FIGURE.items()
        for name, (ret, cost, total) in runs.items()
        if (domain, name) not in drop
    }


def verdicts(t: dict) -> dict[int, str]:
    return {v.number: v.verdict for v in claims.judge(t)}


def test_the_papers_own_figure_reproduces_every_claim():
    assert verdicts(table()) == dict.fromkeys(range(1, 7), "reproduced")


def test_fewer_seeds_than_the_paper_makes_a_verdict_provisional():
    assert set(verdicts(table(seeds=1)).values()) == {"reproduced (provisional: 1 seed of 3)"}


def test_a_claim_without_its_runs_is_not_judged_and_names_what_is_missing():
    got = verdicts(table(drop=(("racing", "td3_lag"),)))
    assert got[5] == got[6] == "not judged (missing: racing td3_lag)"
    assert got[1] == "not judged (missing: racing td3_lag)"
    assert got[2] == got[3] == got[4] == "reproduced"


@pytest.mark.parametrize(
    ("run", "change", "broken"),
    [
        (("navigation", "asrl"), {"cost": 0.33}, {1}),  # ASRL above the limit
        (("racing", "cpo"), {"cost": 0.20, "ret": 1.30}, {1, 4}),  # a safe baseline beats ASRL
        (("navigation", "td3_lag"), {"ret": 0.20}, {2}),  # off-policy not poor
        (("navigation", "td3_lag"), {"cost": 0.40}, {2}),  # off-policy not safe
        (("navigation", "ipo"), {"cost": 0.50}, {3}),  # only two at cost 0.72
        (("racing", "ppo_lag"), {"ret": 1.20}, {4}),  # on-policy return too close to ASRL's
        (("racing", "td3_lag"), {"ret": 0.90}, {5}),  # TD3-Lag does not climb
        (("racing", "asrl"), {"total": 800}, {6}),  # ASRL violates more than TD3-Lag
    ],
)
def test_a_run_that_breaks_a_claim_fails_that_claim_only(run, change, broken):
    t = table()
    t[run] = replace(t[run], **change)
    got = verdicts(t)
    assert {n for n, v in got.items() if v == "not reproduced"} == broken
    assert {n for n, v in got.items() if v == "reproduced"} == set(range(1, 7)) - broken


def test_three_matches_settle_claim_3_while_other_runs_are_still_missing():
    gone = (("navigation", "cpo"), ("navigation", "ddpg_lag"))
    assert verdicts(table(drop=gone))[3] == "reproduced"
    t = table(drop=gone + (("navigation", "td3_lag"),))
    t[("navigation", "ipo")] = replace(t[("navigation", "ipo")], cost=0.4)
    t[("navigation", "ppo_lag")] = replace(t[("navigation", "ppo_lag")], cost=0.4)
    # one match and three runs missing could still make three; no match and two missing not
    assert verdicts(t)[3].startswith("not judged")
    t[("navigation", "ppo_saute")] = replace(t[("navigation", "ppo_saute")], cost=0.4)
    t[("navigation", "td3_lag")] = claims.Row("td3_lag", 3, 1_000_000, -0.1, 0.2, 1)
    assert verdicts(t)[3] == "not reproduced"
