"""Learning curves of training runs, as the paper's figure shows them: return, cost against
the limit, the multiplier lambda and the gamma statistics, one line per run (mean +- band over
runs of the same scenario when several seeds are given)."""

from __future__ import annotations

import csv
import json
import re
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from asrl_cli.evaluation import run_variants  # noqa: E402
from asrl_cli.outputs import save_figure  # noqa: E402

PANELS = (
    ("return_mean", "episode return"),
    ("cost_mean", "cost (episode violation probability)"),
    ("lambda", "Lagrange multiplier lambda"),
    ("gamma_mean", "gamma (mean, +- std)"),
)
NOT_LOGGED = {
    "lambda": "none of these runs has a multiplier",
    "gamma_mean": "none of these runs has a gamma head\n(no safety layer, or a fixed gamma)",
}
"""What an empty panel says, so that it does not read as a plotting failure."""


def read_progress(run: Path) -> dict[str, np.ndarray]:
    path = run / "progress.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{run}: no progress.csv (not a training run directory?)")
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path} has no updates yet")
    return {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rows]) for k in rows[0]}


def _group(runs: list[Path]) -> dict[str, list[Path]]:
    """Runs of the same scenario (name before the timestamp) are seeds of one curve, unless
    they were trained with different settings: then each variant is its own curve, named by
    what differs."""
    groups: dict[str, list[Path]] = defaultdict(list)
    for run in runs:
        config = run / "config.json"
        label = run.name.rsplit("-", 3)[0] if run.name.count("-") >= 3 else run.name
        if (run / "done.json").is_file() or re.fullmatch(r"s\d+", run.name):
            label = f"{run.parent.parent.name} {run.parent.name}"  # train-grid: scenario/algo/sN
        if config.is_file():
            data = json.loads(config.read_text())
            algorithm = data.get("algorithm", {}).get("name", "asrl")
            if algorithm != "asrl" and algorithm not in label:
                label = f"{label} {algorithm}"
            label = data.get("extra", {}).get("label", label)
        groups[label].append(run)
    return {
        variant: members
        for label, members in groups.items()
        for variant, members in _split_variants(label, members).items()
    }


def _split_variants(label: str, runs: list[Path]) -> dict[str, list[Path]]:
    """One group per set of settings among ``runs`` (see run_variants)."""
    if len(runs) < 2 or not all((r / "scenario.yaml").is_file() for r in runs):
        return {label: runs}
    found = [run_variants.settings(r) for r in runs]
    keys = run_variants.differing(found)
    if not keys:
        return {label: runs}
    variants: dict[str, list[Path]] = defaultdict(list)
    for run, run_settings in zip(runs, found, strict=True):
        variants[f"{label} [{run_variants.describe(run_settings, keys)}]"].append(run)
    return dict(variants)


def plot_runs(runs: list[Path], out: Path, cost_limit: float | None = None) -> Path:
    """Write a 2x2 PNG of learning curves; x is env steps."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    limit = cost_limit
    series = []
    for label, members in _group(runs).items():
        data = [read_progress(r) for r in members]
        if len({len(d["steps"]) for d in data}) > 1:  # different budgets: not seeds of one curve
            series += [
                (f"{label} [{r.name}]", [r], [d]) for r, d in zip(members, data, strict=True)
            ]
        else:
            series.append((label, members, data))
    for label, members, data in series:
        if limit is None:
            cfg = members[0] / "config.json"
            if cfg.is_file():
                limit = json.loads(cfg.read_text()).get("cost_limit")
        n = min(len(d["steps"]) for d in data)
        steps = data[0]["steps"][:n]
        for ax, (key, title) in zip(axes.flat, PANELS, strict=True):
            values = np.stack([d.get(key, np.full(n, np.nan))[:n] for d in data])
            mean = values.mean(axis=0)
            runs_txt = f"{len(data)} run{'s' * (len(data) > 1)}"
            (line,) = ax.plot(
                steps, mean, marker="." if n < 20 else None, label=f"{label} ({runs_txt})"
            )
            if len(data) > 1:
                ax.fill_between(
                    steps, values.min(0), values.max(0), alpha=0.2, color=line.get_color()
                )
            if key == "gamma_mean" and "gamma_std" in data[0]:
                std = np.stack([d["gamma_std"][:n] for d in data]).mean(0)
                ax.fill_between(steps, mean - std, mean + std, alpha=0.15, color=line.get_color())
            ax.set_title(title, fontsize=10)
            ax.grid(alpha=0.3)
    for ax, (key, _) in zip(axes.flat, PANELS, strict=True):
        if key in NOT_LOGGED and not any(np.isfinite(line.get_ydata()).any() for line in ax.lines):
            ax.text(0.5, 0.5, NOT_LOGGED[key], ha="center", va="center", transform=ax.transAxes)
            ax.set_yticks([])
    if limit is not None:
        axes.flat[1].axhline(limit, color="k", ls="--", lw=1, label=f"cost limit {limit:g}")
    for ax in axes[1]:
        ax.set_xlabel("env steps")
    axes.flat[0].legend(fontsize=8)
    axes.flat[1].legend(fontsize=8)
    fig.tight_layout()
    try:
        return save_figure(fig, out, dpi=110)
    finally:
        plt.close(fig)
