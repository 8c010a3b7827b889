"""Rows and tables shared by grids, sweeps and reports: a cell summary as one flat CSV row, the
headline metrics of a domain (from the `DOMAINS` table), and how each metric is named and
printed."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from asrl_cli import outputs
from asrl_cli.envs.domains import domain_for_metrics

SKIP_KEYS = ("cell", "cell_id", "controller", "scenario_sha256", "seed", "episodes")

TITLES = {
    "success_rate": "success rate",
    "win_rate": "win rate",
    "collision_rate": "collision rate",
    "timeout_rate": "timeout rate",
    "mean_length_steps": "episode length (steps)",
    "mean_rank": "mean rank",
    "mean_time_to_arrival_s": "time to arrival (s)",
    "mean_return": "return",
}
DECIMALS = {"mean_length_steps": 1, "mean_rank": 2}


def title(metric: str) -> str:
    return TITLES.get(metric, metric.replace("_", " "))


def fmt(metric: str, value: float | None) -> str:
    """A metric's value as the tables print it (rates with 3 decimals, lengths with 1)."""
    if value is None or not math.isfinite(value):
        return "–"
    decimals = DECIMALS.get(metric, 3)
    return f"{0.0 if round(value, decimals) == 0 else value:.{decimals}f}"  # never "-0.000"


def headline_metrics(keys: Iterable[str], *, rank: bool = False) -> list[str]:
    """The headline metrics of the domain whose results these are (its `metrics.headline`:
    success or win rate, collision rate, episode length); with `rank`, the domain's ranked
    metric (racing's mean rank) in place of the length, where it has one."""
    spec = domain_for_metrics(keys).metrics
    primary, collision, length = spec.headline
    return [primary, collision, spec.ranked if rank and spec.ranked else length]


def grid_metrics(keys: Iterable[str]) -> list[str]:
    """The headline metrics, then the domain's ranked metric where it has one."""
    spec = domain_for_metrics(keys).metrics
    return [*spec.headline, *([spec.ranked] if spec.ranked else [])]


def summary_row(summary: dict) -> dict[str, Any]:
    """Every scalar metric of a summary.json; an interval `k_ci95` becomes `k_ci95_lo/_hi`.
    A null (how the file holds a figure with no value, e.g. the mean arrival time of a run
    with no arrival) is NaN here, as in the summary that was written."""
    row: dict[str, Any] = {}
    for key, value in summary.items():
        if key in SKIP_KEYS:
            continue
        if key.endswith("_ci95"):
            row[f"{key}_lo"], row[f"{key}_hi"] = number(value[0]), number(value[1])
        elif value is None:
            row[key] = math.nan
        elif isinstance(value, bool | int | float):
            row[key] = value
    return row


def number(value: float | None) -> float:
    """A figure read from a results file: a missing one (null) is NaN."""
    return math.nan if value is None else float(value)


def _cell_text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    """Rows with the union of their keys (first-seen order) as columns, written atomically."""
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell_text(row.get(c)) for c in columns])
    outputs.write_text(path, buf.getvalue())
    return path


def read_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of a CSV written by write_csv, with numbers parsed back to float."""
    with open(path) as fh:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _parse(text: str) -> Any:
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        return text


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """Lines of a markdown table; columns after the first are right-aligned."""
    lines = ["| " + " | ".join(header) + " |", "|---" + "|---:" * (len(header) - 1) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def ordered(rows: Iterable[dict], key: str) -> list[Any]:
    """The distinct values of `key` in first-seen order."""
    return list(dict.fromkeys(r[key] for r in rows))


def _values(rows: list[dict], metric: str) -> np.ndarray:
    return np.array([np.nan if r.get(metric) is None else float(r[metric]) for r in rows])


def family_stats(rows: list[dict], metric: str) -> tuple[float, float, float]:
    """(mean, min, max) over a family's gammas, ignoring undefined values."""
    v = _values(rows, metric)
    v = v[np.isfinite(v)]
    if not v.size:
        return (float("nan"),) * 3
    return float(v.mean()), float(v.min()), float(v.max())
