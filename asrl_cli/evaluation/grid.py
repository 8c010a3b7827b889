"""The gamma grid of the paper's ablation: S-CBF and OD-CBF at evenly spaced gammas, crossed
with the varied scenario settings, next to the adaptive policy, all on the same episode seeds.

Outputs in OUT: `results.csv` (one row per cell: setting, family, gamma, every summary metric),
`summary.md` (per setting: each fixed-gamma family as mean [min, max] over its gammas, the
adaptive policy, the best fixed gamma) and `ablation.png`; the cells under `OUT/cells/`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import Progress

from asrl_cli import outputs
from asrl_cli.evaluation.backends import Backend
from asrl_cli.evaluation.cells import Cell, CellResult, command_line, run_cells
from asrl_cli.evaluation.tables import (
    family_stats,
    fmt,
    headline_metrics,
    markdown_table,
    ordered,
    summary_row,
    title,
    write_csv,
)
from asrl_cli.evaluation.tables import grid_metrics as tables_grid_metrics
from asrl_cli.evaluation.vary import Setting, Vary, settings
from asrl_cli.provenance import provenance, provenance_columns

FAMILIES = {"fixed": "S-CBF", "od_cbf": "OD-CBF", "policy": "adaptive"}
FIXED_FAMILIES = ("S-CBF", "OD-CBF")
GAMMA_DECIMALS = 6  # gammas are rounded so labels and cell ids do not hang on the last bit


@dataclass
class GridEntry:
    """A grid cell with its place in the grid."""

    setting: Setting
    family: str  # S-CBF | OD-CBF | adaptive
    gamma: float | None  # None for the adaptive policy
    cell: Cell


@dataclass(frozen=True)
class GridRequest:
    """What `asrl grid` is asked; its cells follow from it (`plan_grid`)."""

    scenario: str
    gammas: int
    gamma_range: str | None = None  # "LOW,HIGH"; None: the scenario's class_k.range
    vary: tuple[str, ...] = ()
    episodes: int = 100
    seed: int = 0
    policy: Path | None = None
    nominal: str | None = None
    overrides: tuple[str, ...] = ()

    def command(self, out: Path) -> str:
        """The command line that reproduces the grid into `out`."""
        return command_line(
            "grid",
            ("", self.scenario),
            ("--gammas", self.gammas),
            ("--range", self.gamma_range),
            ("--vary", list(self.vary)),
            ("--episodes", self.episodes),
            ("--seed", self.seed),
            ("--policy", self.policy),
            ("--nominal", self.nominal),
            ("--set", list(self.overrides)),
            ("--out", out),
        )


@dataclass
class GridPlan:
    """A request's gammas, settings and cells (every scenario and policy already loaded)."""

    request: GridRequest
    gamma_values: list[float]
    varies: list[Vary]
    entries: list[GridEntry]

    @property
    def cells(self) -> list[Cell]:
        return [e.cell for e in self.entries]


def plan_grid(request: GridRequest) -> GridPlan:
    """The cells of a request; raises ValueError / ScenarioError on a bad request."""
    from asrl_cli.evaluation.vary import parse_varies

    r, overrides = request, list(request.overrides)
    varies = parse_varies(list(r.vary))
    span = parse_range(r.gamma_range) if r.gamma_range else None
    values = gamma_values(r.scenario, r.gammas, span, overrides)
    entries = build_grid(
        r.scenario, values, varies, r.episodes, r.seed, r.policy, r.nominal, overrides
    )
    return GridPlan(request, values, varies, entries)


def finish_grid(
    out: Path, plan: GridPlan, results: list[CellResult]
) -> tuple[list[dict], dict[str, Path]]:
    """The grid's rows and its pages in OUT (results.csv, summary.md, ablation.png, grid.json)."""
    r = plan.request
    meta = {
        "scenario": r.scenario,
        "gammas": plan.gamma_values,
        "vary": [v.key for v in plan.varies],
        "episodes": r.episodes,
        "seed": r.seed,
        "policy": str(r.policy) if r.policy else None,
        "nominal": r.nominal,
        "overrides": list(r.overrides),
        "command": r.command(out),
    }
    rows = result_rows(plan.entries, results)
    return rows, write_outputs(out, rows, meta)


def parse_range(text: str) -> tuple[float, float]:
    """`LOW,HIGH` -> (low, high) with 0 < low <= high <= 1."""
    parts = text.split(",")
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--range {text!r}: expected LOW,HIGH, e.g. 0.01,1.0") from None
    if not 0 < lo <= hi <= 1:
        raise ValueError(f"--range {text!r}: need 0 < LOW <= HIGH <= 1")
    return lo, hi


def gamma_values(
    scenario: str,
    count: int,
    gamma_range: tuple[float, float] | None = None,
    overrides: list[str] | None = None,
) -> list[float]:
    """`count` evenly spaced gammas over `gamma_range`, by default the scenario's class_k.range."""
    if count < 1:
        raise ValueError(f"--gammas must be at least 1, got {count}")
    if gamma_range is None:
        from asrl_cli.scenario.registry import load_scenario

        gamma_range = load_scenario(scenario, overrides or []).spec.safety.class_k.range
    lo, hi = gamma_range
    return [round(float(g), GAMMA_DECIMALS) for g in np.linspace(lo, hi, count)]


def build_grid(
    scenario: str,
    gammas: list[float],
    varies: list[Vary],
    episodes: int,
    seed: int = 0,
    policy: Path | None = None,
    nominal: str | None = None,
    overrides: list[str] | None = None,
) -> list[GridEntry]:
    """Every (setting, family, gamma) cell; all cells share the seed, hence the episode seeds."""
    controllers: list[tuple[str, float | None, dict[str, Any]]] = [
        (FAMILIES[kind], g, {"kind": kind, "gamma": g})
        for kind in ("fixed", "od_cbf")
        for g in gammas
    ]
    if policy is not None:
        controllers.append(("adaptive", None, {"kind": "policy", "path": str(policy)}))
    entries = []
    for setting in settings(varies):
        cell_overrides = [*(overrides or []), *setting.overrides]
        for family, gamma, controller in controllers:
            cell = Cell(scenario, controller, episodes, seed, list(cell_overrides), nominal)
            entries.append(GridEntry(setting, family, gamma, cell))
    return entries


def run_grid(
    entries: list[GridEntry],
    out: Path,
    workers: int = 1,
    progress: Progress | None = None,
    record: int = 0,
    backend: Backend | str = Backend.local,
) -> list[CellResult]:
    """Run the grid's missing cells (see `cells.run_cells`), with GIFs of each cell's first
    `record` episodes."""
    return run_cells(
        [e.cell for e in entries],
        workers,
        out,
        progress,
        description="grid cells",
        record=record,
        backend=backend,
    )


def result_rows(entries: list[GridEntry], results: list[CellResult]) -> list[dict[str, Any]]:
    """results.csv rows: the cell's place, every metric of its summary, then the software that
    computed the cell (its summary's `versions`; empty for cells from before asrl recorded it)."""
    rows = []
    for entry, result in zip(entries, results, strict=True):
        row: dict[str, Any] = {"setting": entry.setting.label}
        row.update(dict(entry.setting.values))
        row.update(
            family=entry.family,
            gamma=entry.gamma,
            controller=result.summary["controller"],
            cell_id=result.cell_id,
            episodes=result.summary["episodes"],
            seed=result.summary["seed"],
        )
        row.update(summary_row(result.summary))
        row.update(provenance_columns(result.summary.get("versions")))
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------ aggregates


def best_fixed(rows: list[dict]) -> list[dict]:
    """The fixed-gamma cells with the highest success/win rate, then the fewest collisions,
    then the shortest episodes (navigation) or the best mean rank (racing): one cell, or every
    cell that ties with it on all three (a table then names them all, not an arbitrary one)."""
    fixed = [r for r in rows if r["family"] in FIXED_FAMILIES]
    if not fixed:
        return []
    primary, collision, length = headline_metrics(fixed[0], rank=True)

    def key(r: dict) -> tuple[float, ...]:
        out = []
        for sign, m in ((-1.0, primary), (1.0, collision), (1.0, length)):
            v = r.get(m)
            out.append(sign * float(v) if v is not None and np.isfinite(float(v)) else np.inf)
        return tuple(out)

    top = min(key(r) for r in fixed)
    return [r for r in fixed if key(r) == top]


def summary_tables(rows: list[dict], metrics: list[str]) -> dict[str, list[list[str]]]:
    """Per setting: rows of [method, value per metric] as summary.md prints them."""
    tables = {}
    for setting in ordered(rows, "setting"):
        here = [r for r in rows if r["setting"] == setting]
        lines = []
        for family in FIXED_FAMILIES:
            members = [r for r in here if r["family"] == family]
            if not members:
                continue
            cells = []
            for m in metrics:
                mean, lo, hi = family_stats(members, m)
                cells.append(f"{fmt(m, mean)} [{fmt(m, lo)}, {fmt(m, hi)}]")
            lines.append([f"{family} ({len(members)} γ)", *cells])
        for r in (r for r in here if r["family"] == "adaptive"):
            lines.append(["adaptive", *(fmt(m, r.get(m)) for m in metrics)])
        best = best_fixed(here)
        if best:
            names = ", ".join(f"{r['family']} γ={r['gamma']:g}" for r in best)
            label = f"best fixed γ: {names}" + (f" ({len(best)}-way tie)" if len(best) > 1 else "")
            lines.append([label, *(fmt(m, best[0].get(m)) for m in metrics)])
        tables[setting] = lines
    return tables


def summary_markdown(rows: list[dict], metrics: list[str], meta: dict[str, Any]) -> str:
    gammas = ", ".join(f"{g:g}" for g in meta["gammas"])
    policy = f" and the adaptive policy `{meta['policy']}`" if meta.get("policy") else ""
    # The --set overrides name what sets this grid apart from another of the same scenario
    # (the paper's ablation on `general` and on General1, say), so the title carries them.
    overrides = f" ({', '.join(meta['overrides'])})" if meta.get("overrides") else ""
    lines = [
        f"# γ grid: {meta['scenario']}{overrides}",
        "",
        f"S-CBF and OD-CBF at γ ∈ {{{gammas}}}{policy}; {meta['episodes']} episodes per cell, "
        f"the same episode seeds in every cell (seed {meta['seed']}).",
        "Fixed-γ families: mean over their γ values [min, max]; best fixed γ: the one cell with "
        "the highest success/win rate (then fewest collisions, then shortest episodes; in racing "
        "the best mean rank); cells that tie on all three are all named.",
        "",
        f"    {meta['command']}",
        "",
    ]
    header = ["method", *(title(m) for m in metrics)]
    for setting, table in summary_tables(rows, metrics).items():
        lines += [f"## {setting}", "", *markdown_table(header, table), ""]
    return "\n".join(lines)


def grid_metrics(rows: list[dict]) -> list[str]:
    """The domain's headline metrics, and its ranked metric where it has one (racing's rank)."""
    return tables_grid_metrics(rows[0])


def write_outputs(out: Path, rows: list[dict], meta: dict[str, Any]) -> dict[str, Path]:
    """results.csv, summary.md, ablation.png and grid.json (what was asked, and the software
    that assembled it) in OUT, each written atomically."""
    from asrl_cli.evaluation.figures import ablation_figure

    metrics = grid_metrics(rows)
    paths = {"results": write_csv(out / "results.csv", rows)}
    paths["summary"] = outputs.write_text(out / "summary.md", summary_markdown(rows, metrics, meta))
    paths["figure"] = ablation_figure(rows, metrics, out / "ablation.png", meta["scenario"])
    record = {**meta, "kind": "grid", "versions": provenance()}
    outputs.write_json(out / "grid.json", record)
    return paths
