"""The numbers we publish reproduce: every policy card row and every docs/results grid and sweep
cell, rerun from its recorded command, gives the recorded metrics (asrl_cli.evaluation.drift).

CI reruns the cheapest row of each recorded table (fewest simulated steps); `-m slow` reruns
all of them (about an hour on 2 cores)."""

from __future__ import annotations

from pathlib import Path

import pytest

from asrl_cli.evaluation.cells import Cell, run_cell
from asrl_cli.evaluation.drift import RecordedRow, check_row, recorded_metrics, recorded_rows

ROOT = Path(__file__).resolve().parents[1]
ROWS = recorded_rows(ROOT)


def _cost(row: RecordedRow) -> float:
    return row.cell.episodes * row.recorded.get("mean_length_steps", 1e9)


def _cheapest_per_table(rows: list[RecordedRow]) -> list[RecordedRow]:
    best: dict[Path, RecordedRow] = {}
    for row in rows:
        if row.source not in best or _cost(row) < _cost(best[row.source]):
            best[row.source] = row
    return list(best.values())


def _ids(rows: list[RecordedRow]) -> list[str]:
    return [f"{r.source.parent.name}/{r.source.name}:{r.label}" for r in rows]


def _assert_reproduces(row: RecordedRow) -> None:
    drift = check_row(row, ROOT)
    lines = [f"{k}: recorded {a!r}, rerun {b!r}" for k, (a, b) in drift.changed.items()]
    assert not drift.changed, f"{row.name} drifted:\n" + "\n".join(lines)


def test_every_card_and_results_table_has_rows():
    sources = {r.source.relative_to(ROOT).parts[0] for r in ROWS}
    assert sources == {"policies", "docs"}
    assert all(r.recorded for r in ROWS)


CHEAP = _cheapest_per_table(ROWS)


@pytest.mark.parametrize("row", CHEAP, ids=_ids(CHEAP))
def test_recorded_row_reproduces(row):
    _assert_reproduces(row)


@pytest.mark.slow
@pytest.mark.parametrize("row", ROWS, ids=_ids(ROWS))
def test_every_recorded_row_reproduces(row):
    _assert_reproduces(row)


def test_a_changed_number_is_reported_as_drift():
    """The checker itself: the numbers a cell has pass, a return it does not have is caught."""
    cell = Cell("navigation", {"kind": "fixed", "gamma": 0.5}, 2, 0, ["world.timeout_steps=30"])
    claimed = recorded_metrics(run_cell(cell)[1])
    assert check_row(RecordedRow(Path("x"), "probe", cell, claimed), ROOT).changed == {}
    tampered = {**claimed, "mean_return": claimed["mean_return"] + 1e-6}
    changed = check_row(RecordedRow(Path("x"), "probe", cell, tampered), ROOT).changed
    assert set(changed) == {"mean_return"}
