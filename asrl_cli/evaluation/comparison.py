"""The paper's end-to-end comparison figure ("Learning curves of our approach and safe-RL
baselines"): training runs grouped by domain and algorithm.

Rows: episode return, episode cost (violation probability, with the cost limit) and the
cumulative cost (episodes with a violation so far); columns: the domains (navigation, racing).
Every curve is the moving average over the last ``window`` (100) *training* episodes of
``training_episodes.csv``, read at a common grid of env steps, then averaged over the seeds
of one (domain, algorithm) with a min-max band. The table gives the same numbers at the last
step all seeds reached.
"""

from __future__ import annotations

import csv
import json
import warnings
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from asrl_cli.envs.domains import DOMAINS  # noqa: E402
from asrl_cli.evaluation import run_variants  # noqa: E402

WINDOW = 100
LABELS = {
    "asrl": "ASRL",
    "ppo_lag": "PPO-Lag",
    "cppo_pid": "CPPO-PID",
    "ipo": "IPO",
    "ppo_saute": "PPO-Saute",
    "cpo": "CPO",
    "ddpg_lag": "DDPG-Lag",
    "td3_lag": "TD3-Lag",
}
ROWS = (("return", "episode return"), ("cost", "episode cost"), ("total", "cumulative cost"))


@dataclass
class Run:
    path: Path
    domain: str  # navigation | racing
    algorithm: str
    cost_limit: float
    steps: np.ndarray  # env steps at which each training episode ended
    returns: np.ndarray
    violations: np.ndarray  # 1.0 where the episode had any cost
    scenario: str = ""  # the scenario's name: one per (domain, algorithm) group
    settings: dict = field(default_factory=dict)  # run_variants.settings_of its scenario


def read_run(path: Path) -> Run:
    """A run directory with config.json, scenario.yaml and training_episodes.csv."""
    from asrl_cli.scenario.registry import load_scenario

    episodes = path / "training_episodes.csv"
    if not episodes.is_file():
        raise FileNotFoundError(f"{path}: no training_episodes.csv (trained before it existed?)")
    with open(episodes, newline="") as f:
        rows = list(csv.DictReader(f))
    config = json.loads((path / "config.json").read_text())
    algorithm = config.get("algorithm", {}).get("name", "asrl")
    spec = load_scenario(path / "scenario.yaml").spec
    order = np.argsort([int(r["steps"]) for r in rows], kind="stable")
    return Run(
        path=path,
        domain=spec.world.kind,
        algorithm=algorithm,
        scenario=spec.name,
        settings=run_variants.settings_of(spec),
        cost_limit=float(config.get("cost_limit", 0.25)),
        steps=np.array([int(rows[i]["steps"]) for i in order], dtype=float),
        returns=np.array([float(rows[i]["return"]) for i in order]),
        violations=np.array([float(float(rows[i]["cost"]) > 0) for i in order]),
    )


def curves(run: Run, grid: np.ndarray, window: int = WINDOW) -> dict[str, np.ndarray]:
    """Moving averages over the last ``window`` episodes ended at or before each grid step,
    and the cumulative count of violating episodes; NaN before the first episode."""
    count = np.searchsorted(run.steps, grid, side="right")  # episodes ended by each step
    csum_r = np.concatenate([[0.0], np.cumsum(run.returns)])
    csum_v = np.concatenate([[0.0], np.cumsum(run.violations)])
    lo = np.maximum(count - window, 0)
    n = count - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        ret = np.where(n > 0, (csum_r[count] - csum_r[lo]) / n, np.nan)
        cost = np.where(n > 0, (csum_v[count] - csum_v[lo]) / n, np.nan)
    return {"return": ret, "cost": cost, "total": csum_v[count]}


def group(runs: list[Run]) -> dict[tuple[str, str], list[Run]]:
    """Runs by (domain, algorithm); the members are seeds of one experiment, so a variant is
    refused rather than averaged in: another scenario (racing_2opp_nofilter_centerline beside
    racing_2opp_nofilter), or the same one trained with other settings (a ``--set``)."""
    out: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for run in runs:
        out[(run.domain, run.algorithm)].append(run)
    for (domain, algorithm), members in out.items():
        scenarios = sorted({m.scenario for m in members})
        if len(scenarios) > 1:
            listing = "; ".join(
                f"{name}: " + ", ".join(str(m.path) for m in members if m.scenario == name)
                for name in scenarios
            )
            raise ValueError(
                f"the {domain} {algorithm} runs come from {len(scenarios)} scenarios ({listing}); "
                "a curve averages seeds of one scenario: report each scenario's runs separately"
            )
        keys = run_variants.differing([m.settings for m in members])
        if keys:
            listing = "; ".join(
                f"{m.path}: {run_variants.describe(m.settings, keys)}" for m in members
            )
            raise ValueError(
                f"the {domain} {algorithm} runs of {scenarios[0]} were trained with different "
                f"settings ({listing}); a curve averages seeds of one experiment: report each "
                "variant's runs separately"
            )
    return dict(out)


def summary_rows(groups: dict[tuple[str, str], list[Run]]) -> list[dict]:
    """Per (domain, algorithm): the curves at the last step every seed reached."""
    rows = []
    for (domain, algorithm), members in sorted(groups.items()):
        end = min(float(r.steps[-1]) if r.steps.size else 0.0 for r in members)
        at = [curves(r, np.array([end])) for r in members]
        rows.append(
            {
                "domain": domain,
                "algorithm": LABELS.get(algorithm, algorithm),
                "seeds": len(members),
                "steps": int(end),
                "return": float(np.nanmean([c["return"][0] for c in at])),
                "cost": float(np.nanmean([c["cost"][0] for c in at])),
                "total_cost": float(np.mean([c["total"][0] for c in at])),
            }
        )
    return rows


def plot_comparison(paths: list[Path], out: Path, points: int = 200) -> tuple[Path, list[dict]]:
    """Write the figure (PNG) and return it with the table rows."""
    runs = [read_run(p) for p in paths]
    groups = group(runs)
    domains = [d for d in DOMAINS if any(k[0] == d for k in groups)]
    fig, axes = plt.subplots(
        len(ROWS), len(domains), figsize=(5.5 * len(domains), 9), sharex="col", squeeze=False
    )
    colours: dict[str, str] = {}
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (domain, algorithm), members in sorted(groups.items(), key=lambda kv: kv[0][1] != "asrl"):
        col = domains.index(domain)
        colour = colours.setdefault(algorithm, cycle[len(colours) % len(cycle)])
        end = max(float(r.steps[-1]) for r in members if r.steps.size)
        grid = np.linspace(0.0, end, points)
        data = [curves(r, grid) for r in members]
        for row, (key, title) in enumerate(ROWS):
            ax = axes[row][col]
            values = np.stack([d[key] for d in data])
            with warnings.catch_warnings():  # before the first episode every seed is NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(values, axis=0)
                low, high = np.nanmin(values, 0), np.nanmax(values, 0)
            label = f"{LABELS.get(algorithm, algorithm)} ({len(members)})"
            ax.plot(grid, mean, color=colour, label=label, lw=1.5)
            if len(members) > 1:
                ax.fill_between(grid, low, high, color=colour, alpha=0.15)
            ax.set_title(f"{domain}: {title}" if row == 0 else title, fontsize=10)
            ax.grid(alpha=0.3)
    for col, domain in enumerate(domains):
        limits = {r.cost_limit for r in runs if r.domain == domain}
        for limit in limits:
            axes[1][col].axhline(limit, color="k", ls="--", lw=1, label=f"limit {limit:g}")
        axes[-1][col].set_xlabel("env steps (training)")
        axes[0][col].legend(fontsize=8)
    axes[1][0].set_ylabel(f"moving average of {WINDOW} training episodes")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out, summary_rows(groups)


__all__ = ["LABELS", "WINDOW", "curves", "plot_comparison", "read_run", "summary_rows"]
