"""The paper's end-to-end comparison (issue 13) as six claims, each judged against our training
logs: reproduced, not reproduced, or not judged yet (with what is missing).

    python scripts/paper_claims.py docs/results/baselines/*/*/s* \
        [--out docs/results/baselines/claims.md]

The runs are `asrl train-grid` cells (config.json, scenario.yaml, training_episodes.csv), read
and summarised as `asrl report` does (asrl_cli/evaluation/comparison.py): per domain and
algorithm, the 100-episode moving average of training return and cost, and the cumulative cost,
at the last step every seed reached, averaged over the seeds.

The paper gives no numbers for this figure and its PNG has no legend; the paper's side below is
`../shared/baselines-notes.md` section 1.4 (the figure read off, +-0.02) and the claims are the
ones issue 13 lists. Racing returns are in other units (the authors normalised rewards inside
the env), so racing returns are compared as ratios to ASRL's return.

How close counts as "the same" (stated once, used everywhere):
* cost: +-0.05, about the standard error of a 100-episode violation rate near 0.3
  (sqrt(0.3 * 0.7 / 100) = 0.046); "within the limit" is cost <= limit + 0.05;
* navigation return: +-0.1 (returns run from about -0.3 to 1);
* racing return ratio to ASRL: +-0.15.
A verdict on fewer than the paper's 3 seeds is marked provisional.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's asrl_cli, also when run as a file

from asrl_cli.evaluation.comparison import group, read_run, summary_rows  # noqa: E402

COST_TOL = 0.05
NAV_RETURN_TOL = 0.1
RATIO_TOL = 0.15
PAPER_SEEDS = 3
PAPER_ASRL_RACING_RETURN = 1.27  # baselines-notes 1.4, blue curve at 1M
# The paper's six baselines; CPPO-PID (OmniSafe's PID-Lagrangian PPO, ASRL's update without the
# safety layer) is ours, so it counts among "all runs" (claim 1) but not among the paper's
# baselines (claims 3 and 4).
PAPER_ON_POLICY = ("ppo_lag", "ipo", "ppo_saute", "cpo")
OFF_POLICY = ("ddpg_lag", "td3_lag")
PAPER_BASELINES = PAPER_ON_POLICY + OFF_POLICY
ALL_BASELINES = ("cppo_pid",) + PAPER_BASELINES


@dataclass(frozen=True)
class Row:
    algorithm: str
    seeds: int
    steps: int
    ret: float
    cost: float
    total: float


@dataclass(frozen=True)
class Verdict:
    number: int
    claim: str
    paper: str
    ours: str
    verdict: str  # reproduced | not reproduced | not judged


Table = dict[tuple[str, str], Row]  # (domain, algorithm name) -> row


def read_table(paths: list[Path]) -> Table:
    groups = group([read_run(p) for p in paths])
    table: Table = {}
    for (domain, algorithm), members in groups.items():
        (row,) = summary_rows({(domain, algorithm): members})
        table[(domain, algorithm)] = Row(
            row["algorithm"],
            row["seeds"],
            row["steps"],
            row["return"],
            row["cost"],
            row["total_cost"],
        )
    return table


def _fmt(row: Row) -> str:
    return f"{row.algorithm} {row.ret:.3f} at cost {row.cost:.2f}"


def _settle(rows: list[Row], holds: bool, missing: list[str]) -> str:
    if missing:
        return "not judged (missing: " + ", ".join(missing) + ")"
    verdict = "reproduced" if holds else "not reproduced"
    fewest = min((r.seeds for r in rows), default=PAPER_SEEDS)
    if fewest < PAPER_SEEDS:
        verdict += f" (provisional: {fewest} seed{'s' if fewest > 1 else ''} of {PAPER_SEEDS})"
    return verdict


def _pick(table: Table, domain: str, names: tuple[str, ...]) -> tuple[list[Row], list[str]]:
    rows = [table[(domain, n)] for n in names if (domain, n) in table]
    missing = [f"{domain} {n}" for n in names if (domain, n) not in table]
    return rows, missing


def claim_best_within_limit(table: Table, limit: float) -> Verdict:
    ours, holds, rows, missing = [], True, [], []
    for domain in ("navigation", "racing"):
        asrl, gone = _pick(table, domain, ("asrl",))
        others, gone_b = _pick(table, domain, ALL_BASELINES)
        missing += gone + gone_b
        if not asrl:
            continue
        (a,) = asrl
        rows += asrl + others
        safe = [r for r in others if r.cost <= limit + COST_TOL]
        best = max(safe, key=lambda r: r.ret, default=None)
        ok = a.cost <= limit + COST_TOL and (best is None or a.ret > best.ret)
        holds &= ok
        rival = f"best baseline within it: {_fmt(best)}" if best else "no baseline within it"
        ours.append(f"{domain}: ASRL {a.ret:.3f} at cost {a.cost:.2f}; {rival}")
    return Verdict(
        1,
        "ASRL has the highest return of all runs within the cost limit, in both domains",
        "navigation ASRL 0.52 at cost 0.25; racing 1.27 at 0.19",
        "; ".join(ours) or "-",
        _settle(rows, holds, missing),
    )


def claim_off_policy_safe_but_poor(table: Table, limit: float) -> Verdict:
    rows, missing = _pick(table, "navigation", OFF_POLICY)
    holds = all(r.cost <= limit + COST_TOL and abs(r.ret + 0.1) <= NAV_RETURN_TOL for r in rows)
    return Verdict(
        2,
        "navigation: DDPG-Lag and TD3-Lag end within the limit with return about -0.1",
        "-0.07 at 0.19; -0.09 at 0.19",
        "; ".join(_fmt(r) for r in rows) or "-",
        _settle(rows, holds, missing),
    )


def claim_three_unsafe_on_policy(table: Table, limit: float) -> Verdict:
    rows, missing = _pick(table, "navigation", PAPER_BASELINES)
    close = [
        r
        for r in rows
        if abs(r.cost - 0.72) <= COST_TOL
        and 0.30 - NAV_RETURN_TOL <= r.ret <= 0.42 + NAV_RETURN_TOL
    ]
    # settled as soon as three match, or when too few runs are left to make three
    if len(close) >= 3 or len(close) + len(missing) < 3:
        verdict = _settle(rows, len(close) >= 3, [])
    else:
        verdict = _settle(rows, False, missing)
    return Verdict(
        3,
        "navigation: three baselines end at cost about 0.72 with return 0.30-0.42",
        "0.36, 0.41, 0.30 at 0.72",
        "; ".join(_fmt(r) for r in rows) + f" ({len(close)} of them match)",
        verdict,
    )


def claim_racing_on_policy_unsafe(table: Table, limit: float) -> Verdict:
    asrl, gone = _pick(table, "racing", ("asrl",))
    rows, missing = _pick(table, "racing", PAPER_ON_POLICY)
    missing = gone + missing
    low, high = 0.45 / PAPER_ASRL_RACING_RETURN, 0.93 / PAPER_ASRL_RACING_RETURN
    holds, ours = True, "-"
    if asrl:
        a = asrl[0].ret
        holds = all(
            0.53 - COST_TOL <= r.cost <= 0.77 + COST_TOL
            and low - RATIO_TOL <= r.ret / a <= high + RATIO_TOL
            for r in rows
        )
        ours = "; ".join(f"{_fmt(r)} (x{r.ret / a:.2f} of ASRL)" for r in rows) or "-"
    return Verdict(
        4,
        "racing: the on-policy baselines stay at cost 0.53-0.77, return 0.45-0.93",
        f"cost 0.53-0.77; return {low:.2f}-{high:.2f} of ASRL's",
        ours,
        _settle(asrl + rows, holds, missing),
    )


def claim_racing_td3_climbs(table: Table, limit: float) -> Verdict:
    rows, missing = _pick(table, "racing", ("asrl", "td3_lag"))
    ratio = 1.45 / PAPER_ASRL_RACING_RETURN
    holds, ours = True, "-"
    if not missing:
        asrl, td3 = rows
        holds = abs(td3.ret / asrl.ret - ratio) <= RATIO_TOL and abs(td3.cost - 0.32) <= COST_TOL
        ours = f"{_fmt(td3)} (x{td3.ret / asrl.ret:.2f} of ASRL)"
    return Verdict(
        5,
        "racing: TD3-Lag climbs to return about 1.45 at cost about 0.32",
        f"1.45 at 0.32 (x{ratio:.2f} of ASRL)",
        ours,
        _settle(rows, holds, missing),
    )


def claim_cumulative_cost(table: Table, limit: float) -> Verdict:
    ours, holds, rows, missing = [], True, [], []
    for domain in ("navigation", "racing"):
        got, gone = _pick(table, domain, ("asrl",) + OFF_POLICY)
        missing += gone
        rows += got
        if gone:
            continue
        asrl, *off = got
        holds &= all(asrl.total <= r.total for r in off)
        ours.append(
            f"{domain}: ASRL {asrl.total:,.0f}; "
            + ", ".join(f"{r.algorithm} {r.total:,.0f}" for r in off)
        )
    return Verdict(
        6,
        "ASRL's cumulative cost is at most the off-policy baselines'",
        "(the total-cost row is not in the authors' PNG)",
        "; ".join(ours) or "-",
        _settle(rows, holds, missing),
    )


CLAIMS = (
    claim_best_within_limit,
    claim_off_policy_safe_but_poor,
    claim_three_unsafe_on_policy,
    claim_racing_on_policy_unsafe,
    claim_racing_td3_climbs,
    claim_cumulative_cost,
)


def judge(table: Table, limit: float = 0.25) -> list[Verdict]:
    return [claim(table, limit) for claim in CLAIMS]


def markdown(table: Table, verdicts: list[Verdict], sources: list[Path]) -> str:
    lines = [
        "# The paper's end-to-end claims against our training logs",
        "",
        f"Written by `python scripts/paper_claims.py CELL...` from the {len(sources)} cells listed",
        "at the end; the tolerances and the paper's side are in that script's docstring.",
        "",
        "| # | claim | paper | ours | verdict |",
        "|---:|---|---|---|---|",
    ]
    lines += [f"| {v.number} | {v.claim} | {v.paper} | {v.ours} | {v.verdict} |" for v in verdicts]
    lines += [
        "",
        "Runs at the last step every seed reached (100-episode moving averages):",
        "",
        "| domain | algorithm | seeds | env steps | return | cost | cumulative cost |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {d} | {r.algorithm} | {r.seeds} | {r.steps:,} | {r.ret:.3f} | {r.cost:.3f} | "
        f"{r.total:,.0f} |"
        for (d, _), r in sorted(table.items())
    ]
    lines += ["", "Cells: " + ", ".join(f"`{p}`" for p in sources)]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="train-grid cell directories")
    parser.add_argument("--out", type=Path, help="write the markdown here (else print it)")
    parser.add_argument("--cost-limit", type=float, default=0.25)
    args = parser.parse_args()
    table = read_table(args.runs)
    text = markdown(table, judge(table, args.cost_limit), args.runs)
    if args.out:
        args.out.write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
