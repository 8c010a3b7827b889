"""Gamma grids, sweeps and reports from the command line: results independent of the worker
count, resumable cells, tables that agree with the CSV, figures on disk, and --vary refused
clearly when malformed."""

from __future__ import annotations

import csv
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.evaluation.vary import parse_vary, settings

POLICY = Path(__file__).resolve().parents[1] / "policies" / "navigation.pt"
# 2 gammas x 2 settings x (S-CBF, OD-CBF, adaptive) x 2 short episodes: 10 cells.
GRID = [
    "grid",
    "navigation",
    "--gammas",
    "2",
    "--vary",
    "world.n_agents=3,5",
    "--episodes",
    "2",
    "--set",
    "world.timeout_steps=60",
    "--policy",
    str(POLICY),
]
runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def grids(tmp_path_factory) -> dict[int, Path]:
    """The same grid run with 1 and with 2 worker processes."""
    out = {}
    for workers in (1, 2):
        target = tmp_path_factory.mktemp(f"grid_w{workers}")
        result = run(*GRID, "--workers", str(workers), "--out", str(target))
        assert result.exit_code == 0, result.output
        out[workers] = target
    return out


def test_worker_count_does_not_change_results(grids):
    one, two = (sorted((g / "cells").iterdir()) for g in (grids[1], grids[2]))
    assert [d.name for d in one] == [d.name for d in two]
    assert len(one) == 10
    for a, b in zip(one, two, strict=True):
        assert (a / "episodes.csv").read_bytes() == (b / "episodes.csv").read_bytes(), a.name
        assert (a / "summary.json").read_bytes() == (b / "summary.json").read_bytes(), a.name
    assert (grids[1] / "results.csv").read_bytes() == (grids[2] / "results.csv").read_bytes()


def test_every_cell_runs_the_same_episode_seeds(grids):
    seeds = {
        tuple(r["seed"] for r in read_rows(d / "episodes.csv"))
        for d in (grids[1] / "cells").iterdir()
    }
    assert len(seeds) == 1


def test_interrupted_grid_reruns_only_missing_cells(grids, tmp_path):
    out = tmp_path / "grid"
    shutil.copytree(grids[1], out)
    cells = sorted((out / "cells").iterdir())
    victim = cells[3]
    (victim / "episodes.csv").unlink()  # as if killed between the two files
    (cells[5] / "summary.json").unlink()
    shutil.rmtree(cells[7])  # or before the directory appeared
    before = {
        d.name: (d / "episodes.csv").stat().st_mtime_ns
        for d in cells
        if (d / "episodes.csv").is_file()
    }
    result = run(*GRID, "--workers", "1", "--out", str(out))
    assert result.exit_code == 0, result.output
    assert "3 run, 7 reused" in result.output
    rerun = {cells[3].name, cells[5].name, cells[7].name}
    for d in cells:
        mtime = (d / "episodes.csv").stat().st_mtime_ns
        if d.name in rerun:
            assert d.name not in before or mtime != before[d.name]
        else:
            assert mtime == before[d.name], f"{d.name} was run again"
    for name in rerun:
        original = grids[1] / "cells" / name / "episodes.csv"
        assert (out / "cells" / name / "episodes.csv").read_bytes() == original.read_bytes()
    assert (out / "results.csv").read_bytes() == (grids[1] / "results.csv").read_bytes()


def _md_sections(text: str) -> dict[str, dict[str, list[str]]]:
    """summary.md -> {setting: {method: [cell text per metric]}}."""
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for line in text.splitlines():
        if line.startswith("## "):
            current = sections.setdefault(line[3:], {})
        elif current is not None and line.startswith("| ") and not line.startswith("| method"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            current[cells[0]] = cells[1:]
    return sections


def test_summary_table_equals_csv_aggregates(grids):
    rows = read_rows(grids[1] / "results.csv")
    sections = _md_sections((grids[1] / "summary.md").read_text())
    metrics = [("success_rate", 3), ("collision_rate", 3), ("mean_length_steps", 1)]
    assert set(sections) == {"world.n_agents=3", "world.n_agents=5"}
    for setting, table in sections.items():
        here = [r for r in rows if r["setting"] == setting]
        for family in ("S-CBF", "OD-CBF"):
            members = [r for r in here if r["family"] == family]
            assert len(members) == 2
            shown = table[f"{family} (2 γ)"]
            for (metric, decimals), text in zip(metrics, shown, strict=True):
                values = np.array([float(r[metric]) for r in members])
                m, lo, hi = map(float, re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", text).groups())
                tol = 0.5 * 10**-decimals + 1e-12
                assert abs(m - values.mean()) <= tol
                assert abs(lo - values.min()) <= tol and abs(hi - values.max()) <= tol
        adaptive = next(r for r in here if r["family"] == "adaptive")
        for (metric, decimals), text in zip(metrics, table["adaptive"], strict=True):
            assert abs(float(text) - float(adaptive[metric])) <= 0.5 * 10**-decimals + 1e-12
        best = next(k for k in table if k.startswith("best fixed γ"))
        fixed = [r for r in here if r["family"] != "adaptive"]
        top = max(float(r["success_rate"]) for r in fixed)
        assert abs(float(table[best][0]) - top) < 1e-3


def test_grid_figure_and_report(grids, tmp_path):
    png = grids[1] / "ablation.png"
    assert png.is_file() and png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    run_dir = tmp_path / "navigation-20261212-0000-s0"
    run_dir.mkdir()
    (run_dir / "progress.csv").write_text(
        "steps,return_mean,cost_mean,lambda,gamma_mean,gamma_std\n"
        "1000,0.1,0.5,0.0,0.4,0.1\n2000,0.3,0.3,0.2,0.5,0.1\n3000,0.5,0.2,0.3,0.6,0.1\n"
    )
    out = tmp_path / "report"
    result = run("report", str(grids[1]), str(run_dir), "--out", str(out))
    assert result.exit_code == 0, result.output
    index = (out / "index.md").read_text()
    assert "\n## world.n_agents=3" not in index and "\n### world.n_agents=3" in index
    for link in re.findall(r"\]\(([^)]+)\)", index):
        assert (out / link).is_file() and (out / link).stat().st_size > 0, link
    assert "learning_curves.png" in index and f"{grids[1].name}/ablation.png" in index


def test_sweep_writes_table_and_generalization_figure(tmp_path):
    out = tmp_path / "sweep"
    result = run(
        "sweep",
        "--policy",
        str(POLICY),
        "--scenario",
        "navigation",
        "--vary",
        "world.n_agents=3..4",
        "--gamma",
        "0.5",
        "--episodes",
        "2",
        "--set",
        "world.timeout_steps=30",
        "--workers",
        "2",
        "--out",
        str(out),
    )
    assert result.exit_code == 0, result.output
    rows = read_rows(out / "sweep.csv")
    assert [(r["value"], r["controller"]) for r in rows] == [
        ("3", "adaptive"),
        ("3", "S-CBF γ=0.5"),
        ("4", "adaptive"),
        ("4", "S-CBF γ=0.5"),
    ]
    text = (out / "sweep.md").read_text()
    assert "uniform_int [3, 7]" in text  # the policy's training distribution of n_agents
    first = rows[0]
    cell = f"{float(first['success_rate']):.3f} [{float(first['success_rate_ci95_lo']):.3f}, "
    assert f"| 3 | {cell}" in text
    png = out / "generalization.png"
    assert png.is_file() and png.stat().st_size > 10_000
    report = run("report", str(out), "--out", str(tmp_path / "report"))
    assert report.exit_code == 0, report.output
    assert (tmp_path / "report" / "sweep" / "generalization.png").is_file()


def test_vary_values_and_ranges():
    assert parse_vary("world.n_agents=3,5,7").values == ("3", "5", "7")
    assert parse_vary("agents.opponents.count=1..4").values == ("1", "2", "3", "4")
    assert parse_vary("a.speed=0.5..0.8:0.1").values == ("0.5", "0.6", "0.7", "0.8")
    assert parse_vary("world.n_agents=[3, 4],5").values == ("[3, 4]", "5")
    combos = settings([parse_vary("a=1,2"), parse_vary("b=x,y")])
    assert [s.label for s in combos] == ["a=1; b=x", "a=1; b=y", "a=2; b=x", "a=2; b=y"]
    assert combos[1].overrides == ["a=1", "b=y"]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("n_agents", "expected KEY=V1,V2"),
        ("world.n_agents=", "no values"),
        ("world.n_agents=3,,5", "empty value"),
        ("world.n_agents=5..1", "range is empty"),
        ("world.n_agents=1..x", "'x' is not a number"),
        ("world.n_agents=0.5..2", "integer range"),
        ("world n=3", "not a dotted scenario key"),
        ("world.n_agents=3,3", "listed twice"),
        ("world.n_agentz=3,5", "n_agentz"),  # not a key of the schema
    ],
)
def test_bad_vary_is_refused_with_exit_2(spec, message, tmp_path):
    result = run("grid", "navigation", "--vary", spec, "--episodes", "1", "--out", str(tmp_path))
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "cells").exists()


def test_failed_cell_is_a_message_and_exit_1(tmp_path):
    # navigation_e2e's policy would also choose the action: this policy does not fit it.
    result = run(
        "sweep",
        "--policy",
        str(POLICY),
        "--scenario",
        "navigation_e2e",
        "--vary",
        "world.n_agents=3",
        "--episodes",
        "1",
        "--out",
        str(tmp_path),
    )
    assert result.exit_code == 1, result.output
    assert "1 cell(s) failed" in result.output and "space mismatch" in result.output
    assert "Traceback" not in result.output
    assert list((tmp_path / "cells").glob("*.error.txt"))


def test_forkserver_workers_give_the_same_cells(tmp_path):
    from asrl_cli.evaluation.cells import Cell, run_cells

    cells = [
        Cell("navigation", {"kind": "od_cbf", "gamma": 0.3}, 2, 1, ["world.timeout_steps=30"]),
        Cell("navigation", {"kind": "policy", "path": str(POLICY)}, 2, 1, ["world.n_agents=4"]),
    ]
    here = run_cells(cells, 1, tmp_path / "here")
    forked = run_cells(cells, 2, tmp_path / "forkserver", start_method="forkserver")
    for a, b in zip(here, forked, strict=True):
        assert a.cell_id == b.cell_id and a.ran and b.ran
        assert (a.directory / "episodes.csv").read_bytes() == (
            b.directory / "episodes.csv"
        ).read_bytes()


def test_cell_id_keys_on_the_episode_not_the_training_block(tmp_path):
    """Cached cells survive edits that cannot change an episode (training keys, comments) and
    not those that can (a world key)."""
    from asrl_cli.evaluation.cells import Cell, cell_id

    shipped = Path(__file__).resolve().parents[1] / "scenarios"
    base = (shipped / "navigation.yaml").read_text()
    shutil.copytree(shipped / "base", tmp_path / "base")

    def id_of(text: str) -> str:
        path = tmp_path / "navigation.yaml"
        path.write_text(text)
        return cell_id(Cell(str(path), {"kind": "fixed", "gamma": 0.5}, episodes=3))

    original = id_of(base)
    edited = base.replace("rpo_alpha: 0.5", "rpo_alpha: 0.25  # a training edit")
    assert edited != base and id_of(edited) == original
    assert id_of("# a comment\n" + base) == original
    assert id_of(base + "world: {timeout_steps: 77}\n") != original


def _spawned_children(pid: int) -> list[int]:
    """Live multiprocessing workers (spawn_main) whose parent is `pid`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z" and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs Linux /proc")
def test_a_killed_grid_leaves_no_worker_running(tmp_path):
    """kill -9 of `asrl grid` takes its pool workers with it (they would otherwise go on
    computing cells that nobody collects, and writing them)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    args = [sys.executable, "-m", "asrl_cli.cli", "grid", "navigation", "--gammas", "2"]
    args += ["--episodes", "400", "--workers", "2", "--out", str(tmp_path / "g")]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline, workers = time.monotonic() + 120, []
        while len(workers) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
            workers = _spawned_children(proc.pid)
        assert len(workers) == 2, "the grid did not start its workers"
        time.sleep(1.0)  # past the workers' start-up
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 15
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers)
    finally:
        proc.kill()
        for w in _spawned_children(1) + _spawned_children(proc.pid):
            if w in workers:
                os.kill(w, signal.SIGKILL)  # a failed test leaves no orphan either


def test_best_fixed_gamma_names_every_cell_of_a_tie():
    from asrl_cli.evaluation.grid import best_fixed, summary_tables

    def cell(family, gamma, success, collision, length):
        metrics = {"success_rate": success, "collision_rate": collision}
        return {"setting": "default", "family": family, "gamma": gamma, **metrics,
                "timeout_rate": 0.0, "mean_length_steps": length}  # fmt: skip

    rows = [
        cell("S-CBF", 0.3, 0.9, 0.1, 20.0),
        cell("S-CBF", 0.5, 0.8, 0.1, 20.0),
        cell("OD-CBF", 0.4, 0.9, 0.1, 20.0),  # ties S-CBF 0.3 on all three
        cell("OD-CBF", 0.6, 0.9, 0.1, 21.0),  # same success and collisions, longer episodes
    ]
    assert [(r["family"], r["gamma"]) for r in best_fixed(rows)] == [
        ("S-CBF", 0.3),
        ("OD-CBF", 0.4),
    ]
    (table,) = summary_tables(rows, ["success_rate", "collision_rate"]).values()
    assert table[-1][0] == "best fixed γ: S-CBF γ=0.3, OD-CBF γ=0.4 (2-way tie)"
    rows[2]["mean_length_steps"] = 19.0
    (table,) = summary_tables(rows, ["success_rate", "collision_rate"]).values()
    assert table[-1][0] == "best fixed γ: OD-CBF γ=0.4"


def test_a_grid_with_overrides_names_them_in_its_title() -> None:
    """Two grids of one scenario on different tracks (the racing ablation on `general` and on
    General1) must not read alike: the title carries the --set overrides."""
    from asrl_cli.evaluation.grid import summary_markdown

    meta = {"gammas": [0.5], "episodes": 1, "seed": 0, "command": "asrl grid s", "scenario": "s"}
    assert summary_markdown([], ["win_rate"], meta).splitlines()[0] == "# γ grid: s"
    with_track = {**meta, "overrides": ["world.track=General1.yaml"]}
    title = summary_markdown([], ["win_rate"], with_track).splitlines()[0]
    assert title == "# γ grid: s (world.track=General1.yaml)"
