"""Learning curves of training runs, as the paper's figure shows them: return, cost against
the limit, the multiplier lambda and the gamma statistics, one line per run (mean +- band over
runs of the same scenario when several seeds are given)."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from asrl_cli.outputs import save_figure  # noqa: E402

PANELS = (
    ("return_mean", "episode return"),
    ("cost_mean", "cost (episode violation probability)"),
    ("lambda", "Lagrange multiplier lambda"),
    ("gamma_mean", "gamma (mean, +- std)"),
)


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
    """Runs of the same scenario (name before the timestamp) are seeds of one curve."""
    groups: dict[str, list[Path]] = defaultdict(list)
    for run in runs:
        config = run / "config.json"
        label = run.name.rsplit("-", 3)[0] if run.name.count("-") >= 3 else run.name
        if config.is_file():
            label = json.loads(config.read_text()).get("extra", {}).get("label", label)
        groups[label].append(run)
    return groups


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
            values = np.stack([d[key][:n] for d in data])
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
