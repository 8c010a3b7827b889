"""Recorded results against the code that claims them: every row of a policy card and of the
grids and sweeps under docs/results, rerun from its recorded command and compared metric by
metric. A number that no longer reproduces is a defect (the racing card once kept an S-CBF row
from before later filter commits).

A recorded row becomes the `Cell` that the grid, sweep or ship that wrote it ran: the same
scenario, overrides, controller, episode count and seed, hence the same episodes."""

from __future__ import annotations

import json
import math
import re
import shlex
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from asrl_cli.evaluation.cells import Cell, run_cell
from asrl_cli.evaluation.tables import read_csv, summary_row

# Metrics compared: the ones the tables print, and the filter's own counts.
COMPARED = (
    "success_rate",
    "win_rate",
    "collision_rate",
    "timeout_rate",
    "mean_return",
    "mean_length_steps",
    "mean_rank",
    "mean_gamma",
    "qp_infeasible_rate",
    "mean_intervention_norm",
)
REL_TOL = 1e-9  # the same episodes give the same sums; this only absorbs float formatting


@dataclass
class RecordedRow:
    """One recorded result: where it is written, how it is named there, the cell that
    reproduces it and the numbers it claims."""

    source: Path
    label: str
    cell: Cell
    recorded: dict[str, float]
    stale: str | None = None  # why the table is known not to reproduce (its STALE.md)

    @property
    def name(self) -> str:
        return f"{self.source}: {self.label}"


@dataclass
class Drift:
    row: RecordedRow
    changed: dict[str, tuple[float, float]]  # metric -> (recorded, rerun)


# --------------------------------------------------------------------- recorded commands


def _command_options(command: str) -> tuple[list[str], dict[str, list[str]]]:
    """(positional arguments, option -> values) of a recorded `asrl <cmd> ...` line."""
    tokens = shlex.split(command)
    if tokens[:1] != ["asrl"]:
        raise ValueError(f"not an asrl command: {command!r}")
    positional, options = [], {}
    i = 2
    while i < len(tokens):
        token = tokens[i]
        if token.startswith("--"):
            key, _, inline = token.partition("=")
            if inline:
                options.setdefault(key, []).append(inline)
            elif i + 1 < len(tokens) and not tokens[i + 1].startswith("--"):
                options.setdefault(key, []).append(tokens[i + 1])
                i += 1
            else:
                options.setdefault(key, []).append("")
        else:
            positional.append(token)
        i += 1
    return positional, options


def _one(options: dict[str, list[str]], key: str, default: str | None = None) -> str | None:
    values = options.get(key)
    return values[-1] if values else default


def _indented_command(markdown: str, command: str) -> str:
    """The recorded `    asrl <command> ...` line of a grid or sweep summary."""
    match = re.search(rf"^    (asrl {command} .*)$", markdown, re.MULTILINE)
    if match is None:
        raise ValueError(f"no recorded `asrl {command}` command")
    return match.group(1)


def recorded_metrics(summary: dict) -> dict[str, float]:
    row = summary_row(summary)
    return {k: float(row[k]) for k in COMPARED if row.get(k) is not None}


# ----------------------------------------------------------------------------- sources


def card_rows(policies: Path) -> list[RecordedRow]:
    """The rows of every policy card (`<name>_eval.json`, scenario and seeds from the card's
    Reproduce line)."""
    rows = []
    for results in sorted(policies.glob("*_eval.json")):
        name = results.name.removesuffix("_eval.json")
        card = (policies / f"{name}.md").read_text()
        match = re.search(r"Reproduce: `(asrl eval [^`]+)`", card)
        if match is None:
            raise ValueError(f"{policies / name}.md has no Reproduce line")
        _, options = _command_options(match.group(1))
        scenario = _one(options, "--scenario")
        episodes, seed = int(_one(options, "--episodes")), int(_one(options, "--seed", "0"))
        nominal = _one(options, "--nominal")
        for label, summary in json.loads(results.read_text()).items():
            fixed = re.fullmatch(r"S-CBF gamma=([0-9.]+)", label)
            if fixed:
                controller = {"kind": "fixed", "gamma": float(fixed.group(1))}
            else:
                controller = {"kind": "policy", "path": str(policies / f"{name}.pt")}
            cell = Cell(scenario, controller, episodes, seed, [], nominal)
            stale = stale_note(policies / f"{name}.STALE.md")
            rows.append(RecordedRow(results, label, cell, recorded_metrics(summary), stale))
    return rows


def grid_rows(directory: Path) -> list[RecordedRow]:
    """The cells of a grid's results.csv, with the command of its summary.md."""
    command = _indented_command((directory / "summary.md").read_text(), "grid")
    (scenario,), options = _command_options(command)
    seed, nominal = int(_one(options, "--seed", "0")), _one(options, "--nominal")
    policy = _one(options, "--policy")
    rows = []
    for r in read_csv(directory / "results.csv"):
        setting = [] if r["setting"] == "default" else str(r["setting"]).split("; ")
        family = r["family"]
        if family == "adaptive":
            controller = {"kind": "policy", "path": policy}
        else:
            kind = "fixed" if family == "S-CBF" else "od_cbf"
            controller = {"kind": kind, "gamma": float(r["gamma"])}
        overrides = [*options.get("--set", []), *setting]
        cell = Cell(scenario, controller, int(r["episodes"]), seed, overrides, nominal)
        label = f"{r['setting']} {r['controller']}"
        rows.append(RecordedRow(directory / "results.csv", label, cell, recorded_metrics(r)))
    return rows


def sweep_rows(directory: Path) -> list[RecordedRow]:
    """The cells of a sweep's sweep.csv, with the command of its sweep.md."""
    command = _indented_command((directory / "sweep.md").read_text(), "sweep")
    _, options = _command_options(command)
    scenario, policy = _one(options, "--scenario"), _one(options, "--policy")
    seed, nominal = int(_one(options, "--seed", "0")), _one(options, "--nominal")
    rows = []
    for r in read_csv(directory / "sweep.csv"):
        if r["gamma"] is None:
            controller = {"kind": "policy", "path": policy}
        else:
            controller = {"kind": "fixed", "gamma": float(r["gamma"])}
        value = r["value"]
        value = f"{value:g}" if isinstance(value, float) else value
        overrides = [*options.get("--set", []), f"{r['key']}={value}"]
        cell = Cell(scenario, controller, int(r["episodes"]), seed, overrides, nominal)
        label = f"{r['key']}={value} {r['controller']}"
        rows.append(RecordedRow(directory / "sweep.csv", label, cell, recorded_metrics(r)))
    return rows


def stale_note(path: Path) -> str | None:
    """A table declared stale: `<dir>/STALE.md` for a grid or sweep, `<name>.STALE.md` beside a
    policy card. Its first line says why; the table then must be rerun, and the check reports
    it as stale instead of rerunning it."""
    note = path if path.name.endswith("STALE.md") else path / "STALE.md"
    if not note.is_file():
        return None
    return note.read_text().strip().splitlines()[0].lstrip("# ").strip()


def recorded_rows(root: Path) -> list[RecordedRow]:
    """Every recorded row of a checkout: policies/ cards, then docs/results grids and sweeps."""
    rows = card_rows(root / "policies")
    for directory in sorted((root / "docs" / "results").iterdir()):
        found = []
        if (directory / "results.csv").is_file():
            found = grid_rows(directory)
        elif (directory / "sweep.csv").is_file():
            found = sweep_rows(directory)
        for row in found:
            row.stale = stale_note(directory)
        rows += found
    return rows


# --------------------------------------------------------------------------- comparing


def _same(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=REL_TOL, abs_tol=1e-12)


def check_row(row: RecordedRow, root: Path) -> Drift:
    """Rerun the row's cell (paths relative to `root`, the checkout) and compare."""
    cell = row.cell
    if cell.controller["kind"] == "policy":
        path = Path(cell.controller["path"])
        if not path.is_absolute():
            cell = Cell(
                **{**cell.to_json(), "controller": {"kind": "policy", "path": str(root / path)}}
            )
    overrides = [_rooted_track(o, root) for o in cell.overrides]
    if overrides != cell.overrides:
        cell = Cell(**{**cell.to_json(), "overrides": overrides})
    _, summary = run_cell(cell)
    rerun = recorded_metrics(summary)
    changed = {
        k: (v, rerun.get(k, math.nan))
        for k, v in row.recorded.items()
        if not _same(v, rerun.get(k, math.nan))
    }
    return Drift(row, changed)


def _rooted_track(override: str, root: Path) -> str:
    """A `world.track=` override naming a track file by a path relative to the checkout (as
    docs/results/circuits does) made absolute, so the check does not hang on the directory it
    runs in."""
    key, _, value = override.partition("=")
    if key != "world.track" or Path(value).is_absolute() or not (root / value).is_file():
        return override
    return f"{key}={root / value}"


def check_rows(rows: Iterable[RecordedRow], root: Path) -> list[Drift]:
    return [check_row(r, root) for r in rows]
