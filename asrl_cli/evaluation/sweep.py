"""Generalisation sweeps: a trained policy (and optionally fixed-gamma S-CBF baselines) over the
values of one scenario parameter, every cell on the same episode seeds.

Outputs in OUT: `sweep.csv` (one row per cell: key, value, controller, every summary metric
with its 95 % interval), `sweep.md` (per metric: mean [95 % CI] per value and controller) and
`generalization.png` (metric against value with confidence bands and the training range).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.progress import Progress

from asrl_cli import outputs
from asrl_cli.evaluation.backends import Backend
from asrl_cli.evaluation.cells import Cell, CellResult, command_line, run_cells
from asrl_cli.evaluation.figures import TrainingRange, generalization_figure
from asrl_cli.evaluation.tables import (
    fmt,
    headline_metrics,
    markdown_table,
    ordered,
    summary_row,
    title,
    write_csv,
)
from asrl_cli.evaluation.vary import Vary, as_number
from asrl_cli.provenance import provenance, provenance_columns

ADAPTIVE = "adaptive"


@dataclass
class SweepEntry:
    """A sweep cell with its varied value and its controller's label."""

    value: str
    label: str  # "adaptive" or "S-CBF γ=0.5"
    gamma: float | None
    cell: Cell


@dataclass(frozen=True)
class SweepRequest:
    """What `asrl sweep` is asked; its cells follow from it (`plan_sweep`)."""

    policy: Path
    scenario: str
    vary: str  # KEY=V1,V2,... | KEY=A..B | KEY=A..B:STEP
    episodes: int = 100
    seed: int = 0
    gammas: tuple[float, ...] = ()  # fixed-gamma S-CBF baselines beside the policy
    nominal: str | None = None
    overrides: tuple[str, ...] = ()

    def command(self, out: Path) -> str:
        """The command line that reproduces the sweep into `out`."""
        return command_line(
            "sweep",
            ("--policy", self.policy),
            ("--scenario", self.scenario),
            ("--vary", self.vary),
            ("--episodes", self.episodes),
            ("--seed", self.seed),
            ("--gamma", list(self.gammas)),
            ("--nominal", self.nominal),
            ("--set", list(self.overrides)),
            ("--out", out),
        )


@dataclass
class SweepPlan:
    """A request's varied key and cells (every scenario and the policy already loaded)."""

    request: SweepRequest
    varied: Vary
    entries: list[SweepEntry]

    @property
    def cells(self) -> list[Cell]:
        return [e.cell for e in self.entries]


def check_gammas(gammas: tuple[float, ...]) -> None:
    """A fixed gamma is in (0, 1]; raises ValueError naming the first that is not."""
    for g in gammas:
        if not 0 < g <= 1:
            raise ValueError(f"--gamma {g}: a fixed gamma must be in (0, 1]")


def plan_sweep(request: SweepRequest) -> SweepPlan:
    """The cells of a request; raises ValueError / ScenarioError on a bad request."""
    from asrl_cli.evaluation.vary import parse_vary

    r = request
    varied = parse_vary(r.vary)
    check_gammas(r.gammas)
    entries = build_sweep(
        r.policy, r.scenario, varied, r.episodes, r.seed, list(r.gammas), r.nominal,
        list(r.overrides),
    )  # fmt: skip
    return SweepPlan(request, varied, entries)


def finish_sweep(
    out: Path, plan: SweepPlan, results: list[CellResult]
) -> tuple[list[dict], dict[str, Path]]:
    """The sweep's rows and its pages in OUT (sweep.csv, sweep.md, generalization.png, .json)."""
    r = plan.request
    meta = {
        "scenario": r.scenario,
        "key": plan.varied.key,
        "values": list(plan.varied.values),
        "episodes": r.episodes,
        "seed": r.seed,
        "policy": str(r.policy),
        "gammas": list(r.gammas),
        "nominal": r.nominal,
        "overrides": list(r.overrides),
        "command": r.command(out),
    }
    rows = result_rows(plan.entries, results, plan.varied.key)
    return rows, write_outputs(out, rows, meta, r.policy)


def build_sweep(
    policy: Path,
    scenario: str,
    vary: Vary,
    episodes: int,
    seed: int = 0,
    gammas: list[float] | None = None,
    nominal: str | None = None,
    overrides: list[str] | None = None,
) -> list[SweepEntry]:
    """The policy, then each fixed gamma, at every value of the varied key."""
    controllers: list[tuple[str, float | None, dict[str, Any]]] = [
        (ADAPTIVE, None, {"kind": "policy", "path": str(policy)})
    ]
    controllers += [(f"S-CBF γ={g:g}", g, {"kind": "fixed", "gamma": g}) for g in gammas or []]
    entries = []
    for value in vary.values:
        cell_overrides = [*(overrides or []), f"{vary.key}={value}"]
        for label, gamma, controller in controllers:
            cell = Cell(scenario, controller, episodes, seed, list(cell_overrides), nominal)
            entries.append(SweepEntry(value, label, gamma, cell))
    return entries


def run_sweep(
    entries: list[SweepEntry],
    out: Path,
    workers: int = 1,
    progress: Progress | None = None,
    record: int = 0,
    backend: Backend | str = Backend.local,
) -> list[CellResult]:
    """Run the sweep's missing cells (see `cells.run_cells`), with GIFs of each cell's first
    `record` episodes."""
    return run_cells(
        [e.cell for e in entries],
        workers,
        out,
        progress,
        description="sweep cells",
        record=record,
        backend=backend,
    )


def result_rows(
    entries: list[SweepEntry], results: list[CellResult], key: str
) -> list[dict[str, Any]]:
    rows = []
    for entry, result in zip(entries, results, strict=True):
        row: dict[str, Any] = {
            "key": key,
            "value": entry.value,
            "controller": entry.label,
            "gamma": entry.gamma,
            "cell_id": result.cell_id,
            "episodes": result.summary["episodes"],
            "seed": result.summary["seed"],
        }
        row.update(summary_row(result.summary))
        row.update(provenance_columns(result.summary.get("versions")))  # who computed the cell
        rows.append(row)
    return rows


def sweep_markdown(rows: list[dict], metrics: list[str], meta: dict[str, Any]) -> str:
    controllers = ordered(rows, "controller")
    lines = [
        f"# Sweep: {meta['key']} on {meta['scenario']}",
        "",
        f"Policy `{meta['policy']}`; {meta['episodes']} episodes per cell on the same seeds "
        f"(seed {meta['seed']}). Each entry: mean [95 % CI] over episodes.",
        "",
        f"    {meta['command']}",
        "",
    ]
    if meta.get("training"):
        lines += [f"Training distribution of `{meta['key']}`: {meta['training']}.", ""]
    for metric in metrics:
        table = []
        for value in ordered(rows, "value"):
            cells = [value]
            for controller in controllers:
                r = next(
                    (r for r in rows if r["value"] == value and r["controller"] == controller),
                    None,
                )
                if r is None:
                    cells.append("–")
                    continue
                lo, hi = r.get(f"{metric}_ci95_lo"), r.get(f"{metric}_ci95_hi")
                cells.append(f"{fmt(metric, r.get(metric))} [{fmt(metric, lo)}, {fmt(metric, hi)}]")
            table.append(cells)
        header = [meta["key"], *controllers]
        lines += [f"## {title(metric)}", "", *markdown_table(header, table), ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------ training range


def _lookup(data: Any, key: str) -> Any:
    for part in key.split("."):
        if not isinstance(data, dict) or part not in data:
            return None
        data = data[part]
    return data


def training_range(policy: Path, key: str) -> TrainingRange | None:
    """What the policy's training scenario (from its card) had at `key`, if it is numeric."""
    from ruamel.yaml.error import YAMLError

    from asrl_cli.rl.checkpoint import load_policy_file
    from asrl_cli.scenario.yaml_bounds import bounded_yaml

    text = load_policy_file(policy)["card"].get("scenario", {}).get("text", "")
    if not text:
        return None
    try:  # the card's copy of the scenario is read within the same limits as any scenario
        value = _lookup(bounded_yaml().load(text), key)
    except (YAMLError, RecursionError):
        return None
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return TrainingRange(f"training: {value:g}", points=(float(value),))
    if not isinstance(value, dict):
        number = as_number(str(value)) if value is not None else None
        return None if number is None else TrainingRange(f"training: {number:g}", points=(number,))
    if "uniform_int" in value or "uniform" in value:
        kind = "uniform_int" if "uniform_int" in value else "uniform"
        lo, hi = (float(v) for v in value[kind])
        return TrainingRange(f"training: {kind} [{lo:g}, {hi:g}]", lo, hi)
    if "normal" in value:
        mean, std = float(value["normal"]["mean"]), float(value["normal"]["std"])
        lo, hi = mean - 2 * std, mean + 2 * std
        if value.get("clip"):
            lo, hi = max(lo, float(value["clip"][0])), min(hi, float(value["clip"][1]))
        return TrainingRange(f"training: normal({mean:g}, {std:g}) ± 2σ", lo, hi, points=(mean,))
    if "choice" in value:
        numbers = [as_number(str(v)) for v in value["choice"]]
        if None in numbers:  # a choice of names (world.track: {choice: [...]}): no axis range
            return None
        points = tuple(sorted(set(numbers)))
        return TrainingRange(f"training: choice {list(points)}", points=points)
    return None


def write_outputs(
    out: Path, rows: list[dict], meta: dict[str, Any], policy: Path
) -> dict[str, Path]:
    """sweep.csv, sweep.md, generalization.png and sweep.json in OUT, each atomically."""
    training = training_range(policy, meta["key"])
    meta = {**meta, "training": training.label.removeprefix("training: ") if training else None}
    metrics = headline_metrics(rows[0], rank=True)
    paths = {"results": write_csv(out / "sweep.csv", rows)}
    paths["summary"] = outputs.write_text(out / "sweep.md", sweep_markdown(rows, metrics, meta))
    paths["figure"] = generalization_figure(
        rows, meta["key"], metrics, out / "generalization.png", meta["scenario"], training
    )
    record = {**meta, "kind": "sweep", "versions": provenance()}
    outputs.write_json(out / "sweep.json", record)
    return paths
