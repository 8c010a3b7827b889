"""Figures of grids and sweeps, in the paper's style.

- `ablation_figure`: one panel per metric; per setting, a bar per family: the mean over its
  gammas with min/max whiskers for S-CBF and OD-CBF, the adaptive policy's value as a plain bar.
- `generalization_figure`: metric against the varied value, one line per controller with its
  95 % confidence band, the training distribution shaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from asrl_cli.evaluation.tables import family_stats, number, ordered, title  # noqa: E402
from asrl_cli.evaluation.vary import as_number  # noqa: E402
from asrl_cli.outputs import save_figure  # noqa: E402

COLORS = {"S-CBF": "#4c72b0", "OD-CBF": "#dd8452", "adaptive": "#55a868"}
DPI = 110


def _short_settings(labels: list[str]) -> tuple[list[str], str]:
    """Tick labels without the key when only one key is varied, and the axis label."""
    keys = {tuple(part.split("=", 1)[0] for part in label.split("; ")) for label in labels}
    if len(keys) == 1 and len(next(iter(keys))) == 1 and labels != ["default"]:
        key = next(iter(keys))[0]
        return [label.split("=", 1)[1] for label in labels], key
    return labels, ""


def ablation_figure(rows: list[dict], metrics: list[str], out: Path, name: str) -> Path:
    """Bars of S-CBF / OD-CBF (mean over gammas, min-max whiskers) and adaptive, per setting."""
    labels = ordered(rows, "setting")
    families = [f for f in COLORS if any(r["family"] == f for r in rows)]
    ticks, xlabel = _short_settings(labels)
    x = np.arange(len(labels))
    width = 0.8 / len(families)
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics) + 0.8, 3.9))
    for ax, metric in zip(np.atleast_1d(axes), metrics, strict=True):
        for j, family in enumerate(families):
            stats = np.array(
                [
                    family_stats(
                        [r for r in rows if r["setting"] == s and r["family"] == family], metric
                    )
                    for s in labels
                ]
            )
            mean, lo, hi = stats.T
            whiskers = None
            if family != "adaptive":
                whiskers = np.nan_to_num(np.vstack([mean - lo, hi - mean]))
            ax.bar(
                x + (j - (len(families) - 1) / 2) * width,
                np.nan_to_num(mean),
                width * 0.92,
                yerr=whiskers,
                capsize=3,
                color=COLORS[family],
                label=family if family == "adaptive" else f"{family} (min/max over γ)",
            )
        ax.set_title(title(metric), fontsize=10)
        ax.set_xticks(x, ticks)
        if xlabel:
            ax.set_xlabel(xlabel, fontsize=9)
        if metric.endswith("_rate"):
            ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    handles, names = np.atleast_1d(axes)[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=len(families), fontsize=8, frameon=False)
    fig.suptitle(f"γ ablation: {name}", fontsize=11)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return _save(fig, out)


@dataclass
class TrainingRange:
    """What the policy saw in training for the varied key: an interval and/or points."""

    label: str
    low: float | None = None
    high: float | None = None
    points: tuple[float, ...] = ()


def generalization_figure(
    rows: list[dict],
    key: str,
    metrics: list[str],
    out: Path,
    name: str,
    training: TrainingRange | None = None,
) -> Path:
    """Each metric against the varied value: a line per controller, its 95 % CI as a band."""
    values = list(dict.fromkeys(str(r["value"]) for r in rows))
    numbers = [as_number(v) for v in values]
    numeric = all(n is not None for n in numbers)
    position = dict(zip(values, numbers if numeric else range(len(values)), strict=True))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 4.0))
    for ax, metric in zip(np.atleast_1d(axes), metrics, strict=True):
        if training is not None and numeric:
            if training.low is not None and training.high is not None:
                ax.axvspan(training.low, training.high, color="0.85", label=training.label)
            for i, p in enumerate(training.points):
                ax.axvline(p, color="0.5", ls="--", lw=1, label=None if i else training.label)
        for controller in controllers:
            mine = [r for r in rows if r["controller"] == controller]
            xs = np.array([position[str(r["value"])] for r in mine], dtype=float)
            ys = np.array([number(r.get(metric)) for r in mine])
            lo = np.array([number(r.get(f"{metric}_ci95_lo")) for r in mine])
            hi = np.array([number(r.get(f"{metric}_ci95_hi")) for r in mine])
            (line,) = ax.plot(xs, ys, marker="o", ms=4, label=controller)
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_title(title(metric), fontsize=10)
        ax.set_xlabel(key, fontsize=9)
        if not numeric:
            ax.set_xticks(range(len(values)), values)
        if metric.endswith("_rate"):
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    handles, names = np.atleast_1d(axes)[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(len(names), 4), fontsize=8)
    fig.suptitle(f"generalisation: {name}", fontsize=11)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return _save(fig, out)


def _save(fig: plt.Figure, out: Path) -> Path:
    try:
        return save_figure(fig, out, dpi=DPI)
    finally:
        plt.close(fig)
