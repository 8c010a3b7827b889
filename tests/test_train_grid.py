"""`asrl train-grid`: cells of (scenario, algorithm, seed) that run once, resume when cut off,
and give the same runs on one worker and on two."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from asrl_cli import outputs
from asrl_cli.cli import app

TIMING = {"wall_s", "sps", "rollout_s", "env_s", "update_s"}
TINY = [
    "--set", "training.num_envs=1",
    "--set", "training.algorithm.steps_per_epoch=64",
    "--set", "training.algorithm.update_iters=2",
    "--set", "training.eval_episodes=1",
    "--set", "training.eval_every_updates=1",
]  # fmt: skip


def _grid(out: Path, workers: int) -> None:
    result = CliRunner().invoke(
        app,
        [
            "train-grid", "navigation_e2e_nofilter", "--algorithms", "ppo_lag", "--seeds", "0,1",
            "--steps", "128", "--workers", str(workers), "--out", str(out), *TINY,
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output


def _values(run: Path) -> list[dict[str, str]]:
    with open(run / "progress.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def test_train_grid_cells_run_once_resume_and_match_across_workers(tmp_path: Path) -> None:
    one, two = tmp_path / "one", tmp_path / "two"
    _grid(one, workers=1)
    runs = [one / "navigation_e2e_nofilter" / "ppo_lag" / f"s{s}" for s in (0, 1)]
    for run in runs:
        assert (run / "done.json").is_file() and (run / "checkpoints" / "best.pt").is_file()
        assert (run / "training_episodes.csv").is_file()
        config = json.loads((run / "config.json").read_text())
        assert config["algorithm"]["name"] == "ppo_lag" and config["rollout_workers"] == 0
    assert _values(runs[0]) != _values(runs[1])  # two seeds

    _grid(two, workers=2)
    for run in runs:
        twin = two / run.relative_to(one)
        assert _values(run) == _values(twin)  # the same run whichever pool ran it

    # a finished grid runs nothing again
    stamp = (runs[0] / "progress.csv").stat().st_mtime_ns
    _grid(one, workers=1)
    assert (runs[0] / "progress.csv").stat().st_mtime_ns == stamp
    # a call with some of the cells keeps the others in the manifest `asrl report` reads
    _grid_steps(one, 128)  # seed 0 only
    listed = json.loads((one / "train_grid.json").read_text())["cells"]
    assert [c["run_dir"] for c in listed] == [str(r.relative_to(one)) for r in runs]

    # another scenario text for the same cell directories is refused before anything runs
    result = CliRunner().invoke(
        app,
        [
            "train-grid", "navigation_e2e_nofilter", "--algorithms", "ppo_lag", "--seeds", "0",
            "--steps", "128", "--out", str(one), *TINY, "--set", "world.n_agents=3",
        ],
    )  # fmt: skip
    assert result.exit_code == 2 and "another scenario text" in result.output


@pytest.mark.slow
def test_a_killed_grid_resumes_its_cells(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    command = [
        sys.executable, "-m", "asrl_cli.cli", "train-grid", "navigation_e2e_nofilter",
        "--algorithms", "ppo_lag", "--seeds", "0", "--steps", "320", "--out", str(out), *TINY,
    ]  # fmt: skip
    run = out / "navigation_e2e_nofilter" / "ppo_lag" / "s0"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:
            if (run / "progress.csv").is_file() and len(_values(run)) >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the grid ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    with open(run / "progress.csv", newline="") as f:
        first_wall = next(csv.DictReader(f))["wall_s"]
    assert not (run / "done.json").exists()
    _grid_steps(out, 320)
    assert (run / "done.json").is_file()
    assert [r["update"] for r in _values(run)] == ["1", "2", "3", "4", "5"]
    with open(run / "progress.csv", newline="") as f:
        assert next(csv.DictReader(f))["wall_s"] == first_wall  # resumed, not started over


def _grid_steps(out: Path, steps: int) -> None:
    result = CliRunner().invoke(
        app,
        [
            "train-grid", "navigation_e2e_nofilter", "--algorithms", "ppo_lag", "--seeds", "0",
            "--steps", str(steps), "--out", str(out), *TINY,
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output


@pytest.mark.slow
def test_ray_backend_trains_the_same_cell(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    local, ray_out = tmp_path / "local", tmp_path / "ray"
    for out, extra in ((local, []), (ray_out, ["--backend", "ray"])):
        result = CliRunner().invoke(
            app,
            [
                "train-grid", "navigation_e2e_nofilter", "--algorithms", "ppo_lag", "--seeds",
                "0", "--steps", "64", "--out", str(out), *TINY, *extra,
            ],
        )  # fmt: skip
        assert result.exit_code == 0, result.output
    run = Path("navigation_e2e_nofilter") / "ppo_lag" / "s0"
    assert _values(local / run) == _values(ray_out / run)


def test_a_cell_copied_to_another_checkout_is_the_same_scenario(tmp_path: Path) -> None:
    # Cells are carried between checkouts (docs/results/baselines): the folder a cell's
    # scenario.yaml names for its files may differ, its scenario may not.
    from asrl_cli.rl.train_grid import _check_same_scenario
    from asrl_cli.scenario.registry import load_scenario

    loaded = load_scenario("navigation_e2e_nofilter")
    moved = loaded.standalone_text().replace(str(loaded.base_dir.resolve()), "/another/checkout")
    assert moved != loaded.standalone_text()
    (tmp_path / "scenario.yaml").write_text(moved)
    _check_same_scenario(tmp_path, loaded)
    (tmp_path / "scenario.yaml").write_text(
        moved.replace("name: navigation_e2e_nofilter", "name: other")
    )
    with pytest.raises(ValueError, match="another scenario text"):
        _check_same_scenario(tmp_path, load_scenario("navigation_e2e_nofilter"))


def _status(out: Path, seeds: str, *extra: str):
    return CliRunner().invoke(
        app,
        [
            "train-grid", "navigation_e2e_nofilter", "--algorithms", "ppo_lag", "--seeds", seeds,
            "--steps", "128", "--out", str(out), *TINY, *extra, "--status",
        ],
    )  # fmt: skip


def test_status_tells_each_cell_state_and_trains_nothing(tmp_path: Path, monkeypatch) -> None:
    from asrl_cli.commands._common import console

    monkeypatch.setattr(console, "width", 100)  # the table's, whatever terminal runs the tests
    out = tmp_path / "grid"
    _grid_steps(out, 128)  # seed 0 done
    cells = out / "navigation_e2e_nofilter" / "ppo_lag"
    # seed 1: resumable after its first update, seed 2: failed, seed 3: new
    (cells / "s1" / "checkpoints").mkdir(parents=True)
    (cells / "s1" / "checkpoints" / "resume.pt").write_bytes(b"")
    for name in ("scenario.yaml", "config.json"):
        text = (cells / "s0" / name).read_text()
        (cells / "s1" / name).write_text(text.replace("seed: 0", "seed: 1"))
    header, first_update = (cells / "s0" / "progress.csv").read_text().splitlines()[:2]
    (cells / "s1" / "progress.csv").write_text(f"{header}\n{first_update}\n")
    (cells / "s2").mkdir()
    (cells / "s2" / "error.txt").write_text("RuntimeError: solver exploded\n\ntraceback")
    before = sorted(p.relative_to(out) for p in out.rglob("*"))

    result = _status(out, "0,1,2,3")
    assert result.exit_code == 0, result.output
    table = [[c.strip() for c in line.split("│")[1:-1]] for line in result.output.splitlines()]
    rows = {row[0]: row[1:3] for row in table if row and "ppo_lag/s" in row[0]}
    prefix = "navigation_e2e_nofilter/ppo_lag/s"
    assert rows[f"{prefix}0"] == ["done", "128 / 128"]
    with open(cells / "s0" / "training_episodes.csv", newline="") as f:
        episodes = list(csv.DictReader(f))[-100:]
    mean_return = sum(float(e["return"]) for e in episodes) / len(episodes)
    violations = sum(float(e["cost"]) > 0 for e in episodes) / len(episodes)
    recent = {row[0]: row[4:6] for row in table if row and "ppo_lag/s" in row[0]}
    assert recent[f"{prefix}0"] == [f"{mean_return:.3f}", f"{violations:.2f}"]
    assert recent[f"{prefix}1"] == ["-", "-"]  # no training episode logged
    assert rows[f"{prefix}1"] == ["resumable", "64 / 128"]
    assert rows[f"{prefix}2"] == ["failed", "0 / 128"]
    assert rows[f"{prefix}3"] == ["new", "0 / 128"]
    text = " ".join(result.output.split())  # rich wraps long lines
    assert f"failed: {prefix}2: RuntimeError: solver exploded" in text
    assert "1 done, 1 resumable, 1 failed, 1 new; 320 env steps left" in text
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # nothing written

    # a cell directory of another scenario text is refused, as a run would refuse it
    refused = _status(out, "0", "--set", "world.n_agents=3")
    assert refused.exit_code == 2 and "another scenario text" in refused.output


def test_a_cell_trained_elsewhere_is_running_not_failed_and_is_left_alone(
    tmp_path: Path, monkeypatch
) -> None:
    # Two grids on one --out share a long grid's work: a cell the other one holds is neither
    # trained beside it nor marked failed, and --status names who trains it.
    from asrl_cli.commands._common import console

    monkeypatch.setattr(console, "width", 100)
    out = tmp_path / "grid"
    held = out / "navigation_e2e_nofilter" / "ppo_lag" / "s1"
    code = (
        "import time\nfrom asrl_cli import outputs\n"
        f"claim = outputs.claim_dir({str(held)!r}, command='asrl train-grid')\n"
        "claim.__enter__()\nprint('held', flush=True)\ntime.sleep(300)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    holder = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == b"held"
        result = _status(out, "0,1")
        assert result.exit_code == 0, result.output
        text = " ".join(result.output.split())
        states = [[c.strip() for c in line.split("│")[1:3]] for line in result.output.splitlines()]
        assert ["navigation_e2e_nofilter/ppo_lag/s1", "running"] in states
        assert "1 running, 1 new" in text
        assert f"asrl train-grid, pid {holder.pid}" in text

        result = CliRunner().invoke(
            app,
            [
                "train-grid", "navigation_e2e_nofilter", "--algorithms", "ppo_lag", "--seeds",
                "0,1", "--steps", "128", "--out", str(out), *TINY,
            ],
        )  # fmt: skip
        assert result.exit_code == 1, result.output
        skipped = f"skipped: cell {held} is being written by another asrl command"
        assert f"{skipped} (asrl train-grid, pid {holder.pid}" in " ".join(result.output.split())
        assert (out / "navigation_e2e_nofilter" / "ppo_lag" / "s0" / "done.json").is_file()
        assert "best return" in result.output  # the table of the cells it did train
        assert sorted(p.name for p in held.iterdir()) == [outputs.LOCK_NAME]  # untouched
    finally:
        holder.kill()  # SIGKILL: its lock file stays, the kernel drops its lock
        holder.wait()
    result = _status(out, "0,1")  # free again: its stale lock file holds nothing
    assert "1 done, 1 new" in " ".join(result.output.split()), result.output


@pytest.mark.slow
def test_a_cell_whose_process_dies_fails_alone(tmp_path: Path) -> None:
    # an OOM kill (here: SIGKILL by hand) of one cell's process leaves the other cell training
    out = tmp_path / "grid"
    command = [
        sys.executable, "-m", "asrl_cli.cli", "train-grid", "navigation_e2e_nofilter",
        "--algorithms", "ppo_lag", "--seeds", "0,1", "--steps", "640", "--workers", "2",
        "--out", str(out), *TINY,
    ]  # fmt: skip
    victim = out / "navigation_e2e_nofilter" / "ppo_lag" / "s1"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    grid = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and not (victim / "progress.csv").is_file():
            time.sleep(0.05)
        holder = json.loads((victim / outputs.LOCK_NAME).read_text())  # the cell's process
        os.kill(holder["pid"], signal.SIGKILL)
        output, _ = grid.communicate(timeout=300)
    finally:
        grid.kill()
        grid.wait()
    text = " ".join(output.decode().split())
    assert grid.returncode == 1, text
    assert "killed by signal SIGKILL" in (victim / "error.txt").read_text()
    assert "killed by signal SIGKILL" in text
    assert (out / "navigation_e2e_nofilter" / "ppo_lag" / "s0" / "done.json").is_file()
    assert not (victim / "done.json").exists() and (victim / "checkpoints").is_dir()
