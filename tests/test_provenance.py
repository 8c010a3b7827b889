"""Every policy card, summary.json and results.csv/sweep.csv records the software that made it:
asrl's version, the git commit and whether the tree was dirty, and the versions of python,
torch, numpy, casadi, osqp and gymnasium -- all from `provenance()`."""

from __future__ import annotations

import csv
import json
import platform
import shutil
import subprocess
from pathlib import Path

import casadi
import gymnasium
import numpy as np
import osqp
import pytest
import torch
from typer.testing import CliRunner

import asrl_cli
from asrl_cli import provenance as provenance_module
from asrl_cli.cli import app
from asrl_cli.provenance import KEYS, provenance, provenance_columns

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def run(*args: str):
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result


def test_provenance_names_the_code_and_the_libraries():
    record = provenance()
    assert tuple(record) == KEYS
    assert record["asrl"] == asrl_cli.__version__
    assert record["python"] == platform.python_version()
    for module in (torch, np, casadi, osqp, gymnasium):
        assert record[module.__name__] == str(module.__version__), module.__name__
    if shutil.which("git") and (ROOT / ".git").exists():
        head = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
        assert record["git_commit"] == head
        assert isinstance(record["git_dirty"], bool)


def test_a_checkout_that_is_not_ours_records_no_commit(monkeypatch):
    """A wheel installed in a virtualenv inside some other repository is not that commit."""
    monkeypatch.setattr(
        provenance_module,
        "_git",
        lambda root, *args: "/elsewhere" if "--show-toplevel" in args else "x",
    )
    assert provenance_module._checkout() == (None, None)
    monkeypatch.setattr(provenance_module, "_git", lambda root, *args: None)  # no git at all
    assert provenance_module._checkout() == (None, None)


def test_policy_card_records_provenance(tmp_path):
    from asrl_cli.rl.checkpoint import load_policy_file

    runs = tmp_path / "runs"
    run(
        "train",
        "navigation",
        "--steps",
        "64",
        "--runs",
        runs,
        "--no-progress",
        *("--set", "training.num_envs=1", "--set", "training.rollout_workers=0"),
        *(
            "--set",
            "training.algorithm.steps_per_env=64",
            "--set",
            "training.algorithm.minibatches=1",
        ),
        *("--set", "training.algorithm.epochs=1", "--set", "training.eval_episodes=1"),
    )
    (run_dir,) = runs.iterdir()
    card = load_policy_file(run_dir / "checkpoints" / "last.pt")["card"]
    assert card["versions"] == provenance()


def test_summary_json_records_provenance(tmp_path):
    out = tmp_path / "eval"
    run("eval", "--scenario", "navigation", "--gamma", "0.5", "--episodes", "1", "--out", out)
    assert json.loads((out / "summary.json").read_text())["versions"] == provenance()


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _as_csv(columns: dict) -> dict[str, str]:
    return {k: "" if v is None else str(v) for k, v in columns.items()}


@pytest.mark.parametrize("kind", ["grid", "sweep"])
def test_results_csv_records_provenance(kind, tmp_path):
    out = tmp_path / kind
    if kind == "grid":
        run("grid", "navigation", "--gammas", "1", "--episodes", "1", "--out", out)
        name, grid_json = "results.csv", "grid.json"
    else:
        policy = ROOT / "policies" / "navigation.pt"
        run(
            "sweep",
            "--policy",
            policy,
            "--scenario",
            "navigation",
            "--vary",
            "world.n_agents=3",
            "--episodes",
            "1",
            "--out",
            out,
        )
        name, grid_json = "sweep.csv", "sweep.json"
    expected = _as_csv(provenance_columns(provenance()))
    rows = _csv_rows(out / name)
    assert rows
    for row in rows:
        assert {k: row[k] for k in expected} == expected
    assert json.loads((out / grid_json).read_text())["versions"] == provenance()


def test_cells_from_before_provenance_leave_the_columns_empty():
    columns = provenance_columns(None)
    assert set(columns) == {
        "asrl_version",
        "git_commit",
        "git_dirty",
        "python_version",
        "torch_version",
        "numpy_version",
        "casadi_version",
        "osqp_version",
        "gymnasium_version",
    }
    assert all(v is None for v in columns.values())
