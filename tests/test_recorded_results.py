"""The numbers we publish reproduce: every policy card row and every docs/results grid and sweep
cell, rerun from its recorded command, gives the recorded metrics (asrl_cli.evaluation.drift).

CI reruns a sample: each policy card's policy row, and the cheapest row (fewest simulated
steps, weighted by the controller's cost per step) of each grid and of the sweeps. `-m slow`
reruns all of them (about an hour on 2 cores)."""

from __future__ import annotations

from pathlib import Path

import pytest

from asrl_cli.evaluation.cells import Cell, run_cell
from asrl_cli.evaluation.drift import RecordedRow, check_row, recorded_metrics, recorded_rows

ROOT = Path(__file__).resolve().parents[1]
ROWS = recorded_rows(ROOT)


# Wall time per simulated car-step relative to a fixed-gamma row of the same table, from the
# `--durations` lines of CI logs: racing grid rows S-CBF 1.9 ms, OD-CBF 3.3 ms (it solves a
# larger problem); racing_2opp card S-CBF 1.0 ms, its policy 1.4 ms (a forward pass per step).
# Without the weights a short OD-CBF row passed for the cheap one and took 143 s.
STEP_COST = {"od_cbf": 1.8, "policy": 1.4}


def _cost(row: RecordedRow) -> float:
    """Simulated car-steps (episodes x steps x cars, 3 cars unless the row sets the count),
    weighted by the controller's cost per step."""
    cars = 3
    for override in row.cell.overrides:
        key, _, value = override.partition("=")
        if key in ("agents.opponents.count", "world.n_agents"):
            cars = int(value) + (key == "agents.opponents.count")
    steps = row.cell.episodes * row.recorded.get("mean_length_steps", 1e9) * cars
    return steps * STEP_COST.get(row.cell.controller["kind"], 1.0)


def _table(row: RecordedRow) -> str:
    """Cards and grids are sampled one row each; the generalisation sweeps share one sample."""
    return "sweeps" if row.source.name == "sweep.csv" else str(row.source)


def _is_card_policy_row(row: RecordedRow) -> bool:
    return row.source.parent.name == "policies" and row.cell.controller["kind"] == "policy"


def _ci_sample(rows: list[RecordedRow]) -> list[RecordedRow]:
    """The cheapest row of each table; for a policy card, its policy's own row (the shipped
    policy must reproduce its card; the fixed-gamma rows are sampled through the grids)."""
    cards_with_policy = {_table(r) for r in rows if _is_card_policy_row(r)}
    best: dict[str, RecordedRow] = {}
    for row in rows:
        table = _table(row)
        if table in cards_with_policy and not _is_card_policy_row(row):
            continue
        if table not in best or _cost(row) < _cost(best[table]):
            best[table] = row
    return list(best.values())


def _ids(rows: list[RecordedRow]) -> list[str]:
    return [f"{r.source.parent.name}/{r.source.name}:{r.label}" for r in rows]


def _assert_reproduces(row: RecordedRow) -> None:
    if row.stale:  # declared, with the reason and the rerun command, in its STALE.md
        pytest.skip(f"stale: {row.stale}")
    drift = check_row(row, ROOT)
    lines = [f"{k}: recorded {a!r}, rerun {b!r}" for k, (a, b) in drift.changed.items()]
    assert not drift.changed, f"{row.name} drifted:\n" + "\n".join(lines)


def test_a_stale_table_says_why_and_how_to_rerun_it():
    """A table may be declared stale only with its reason and the command that refreshes it."""
    for row in ROWS:
        if row.stale:
            note = row.source.parent / "STALE.md"
            if row.source.parent.name == "policies":
                note = row.source.with_name(row.source.name.replace("_eval.json", ".STALE.md"))
            text = note.read_text()
            assert "asrl " in text or "scripts/" in text, f"{note} names no rerun command"


def test_every_card_and_results_table_has_rows():
    sources = {r.source.relative_to(ROOT).parts[0] for r in ROWS}
    assert sources == {"policies", "docs"}
    assert all(r.recorded for r in ROWS)


CHEAP = _ci_sample(ROWS)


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


def test_a_track_file_named_relative_to_the_checkout_is_rerun_from_any_directory(
    tmp_path, monkeypatch
):
    """docs/results/circuits names its track files relative to the checkout: the check finds
    them wherever it runs."""
    checkout = tmp_path / "checkout"
    (checkout / "circuits").mkdir(parents=True)
    text = (ROOT / "tracks" / "oval.yaml").read_text().replace("name: oval", "name: mine")
    (checkout / "circuits" / "mine.yaml").write_text(text)
    over = ["world.track=circuits/mine.yaml", "world.timeout_s=1.0"]
    cell = Cell("racing_2opp", {"kind": "fixed", "gamma": 0.5}, 1, 0, over)
    monkeypatch.chdir(checkout)
    claimed = recorded_metrics(run_cell(cell)[1])
    monkeypatch.chdir(tmp_path)  # circuits/mine.yaml is not here
    assert check_row(RecordedRow(Path("x"), "probe", cell, claimed), checkout).changed == {}
