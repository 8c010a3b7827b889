"""`--backend ray`: the cells of a grid (and the chunks of an eval) run as Ray tasks and write
the local backend's files byte for byte; without Ray the CLI refuses in one line (exit 2); the
base install never imports Ray. CI installs the `ray` extra (scripts/setup.sh), so the Ray tests
run there; they skip only where Ray is not installed."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from asrl_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "navigation.pt"
# 2 gammas x (S-CBF, OD-CBF) + the adaptive policy, 2 short episodes each: 5 cells.
GRID = [
    "grid",
    "navigation",
    "--gammas",
    "2",
    "--episodes",
    "2",
    "--set",
    "world.timeout_steps=60",
    "--policy",
    str(POLICY),
]
runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture
def ray(monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # a private local instance, 2 CPUs
    assert not ray.is_initialized()
    return ray


def timed(*args: str) -> float:
    start = time.perf_counter()
    result = run(*args)
    assert result.exit_code == 0, result.output
    return time.perf_counter() - start


def test_ray_grid_writes_the_local_files(ray, tmp_path):
    local, remote = tmp_path / "local", tmp_path / "ray"
    t_local = timed(*GRID, "--out", local)  # in this process: the reference, and quick
    t_ray = timed(*GRID, "--workers", "2", "--backend", "ray", "--out", remote)
    print(f"grid of 5 cells: local, 1 worker {t_local:.1f} s; ray, 2 CPUs {t_ray:.1f} s")
    assert not ray.is_initialized()  # the instance it started is shut down
    assert (local / "results.csv").read_bytes() == (remote / "results.csv").read_bytes()
    cells = sorted(d.name for d in (local / "cells").iterdir())
    assert len(cells) == 5
    assert sorted(d.name for d in (remote / "cells").iterdir()) == cells
    for name in cells:
        for file in ("episodes.csv", "summary.json"):
            a, b = local / "cells" / name / file, remote / "cells" / name / file
            assert a.read_bytes() == b.read_bytes(), f"{name}/{file}"


def test_ray_eval_writes_the_local_files(ray, tmp_path):
    """Ray's chunks over 2 CPUs against one local worker running every episode in one env."""
    args = ["eval", "--scenario", "navigation", "--od-cbf", "0.5", "--episodes", "4"]
    args += ["--seed", "3"]
    local, remote = tmp_path / "local", tmp_path / "ray"
    timed(*args, "--workers", "1", "--out", local)
    timed(*args, "--workers", "2", "--backend", "ray", "--out", remote)
    for file in ("episodes.csv", "summary.json"):
        assert (local / file).read_bytes() == (remote / file).read_bytes(), file


@pytest.mark.parametrize(
    "command",
    [
        ["grid", "navigation", "--episodes", "1"],
        ["sweep", "--policy", str(POLICY), "--scenario", "navigation"]
        + ["--vary", "world.n_agents=3", "--episodes", "1"],
        ["eval", "--scenario", "navigation", "--gamma", "0.5", "--episodes", "1"],
    ],
    ids=["grid", "sweep", "eval"],
)
def test_without_ray_the_backend_is_refused_in_one_line(command, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    result = run(*command, "--backend", "ray", "--out", tmp_path / "out")
    assert result.exit_code == 2, result.output
    assert result.output.strip().splitlines() == [
        "error: --backend ray needs Ray, which is not installed: pip install 'asrl[ray]'"
    ]
    assert not (tmp_path / "out").exists()  # refused before anything ran


def test_bad_backend_is_refused(tmp_path):
    result = runner.invoke(app, ["grid", "navigation", "--backend", "foo", "--out", str(tmp_path)])
    assert result.exit_code == 2
    text = " ".join(result.output.replace("│", " ").split())  # the error box wraps
    assert "Invalid value for '--backend'" in text and "'foo' is not one of 'local', 'ray'" in text
    assert not (tmp_path / "cells").exists()


def test_base_install_does_not_import_ray():
    code = (
        "import sys\n"
        "import asrl_cli.cli\n"
        "from asrl_cli.evaluation import backends, cells, grid, parallel, sweep\n"
        "assert 'ray' not in sys.modules, 'ray imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
