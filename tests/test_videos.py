"""`--record N`: GIFs of the first N episodes of each cell (of the run, for `asrl eval`), replayed
from the evaluated seeds, so that recording changes no number; complete cells rerun with
--record only get their missing videos; a replay that differs from its episode is refused."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import imageio.v3 as iio
import pytest
from typer.testing import CliRunner

import asrl_cli
from asrl_cli.cli import app
from asrl_cli.evaluation.record import ReplayMismatch, record_episodes, video_file
from asrl_cli.evaluation.runner import BuiltinController, episode_seeds, run_episode

POLICY = Path(__file__).resolve().parents[1] / "policies" / "navigation.pt"
# S-CBF and OD-CBF at one gamma, 2 episodes of at most 10 decisions each: 2 cells.
GRID = ["grid", "navigation", "--gammas", "1", "--episodes", "2"]
GRID += ["--set", "world.timeout_steps=30"]
FIXED_GAMMA = {"safety.class_k.gamma": "fixed", "safety.class_k.value": 0.5}
runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def said(result) -> str:
    """The command's output with rich's line wrapping undone."""
    return " ".join(result.output.split())


def episodes(directory: Path) -> list[dict[str, str]]:
    with open(directory / "episodes.csv") as fh:
        return list(csv.DictReader(fh))


def check_gifs(directory: Path, count: int) -> None:
    """videos/ holds episode_0..count-1.gif, each the whole evaluated episode (reset frame and
    one frame per step)."""
    videos = directory / "videos"
    assert sorted(p.name for p in videos.iterdir()) == [f"episode_{i}.gif" for i in range(count)]
    rows = episodes(directory)
    for i in range(count):
        path = video_file(videos, i)
        assert path.read_bytes()[:6] == b"GIF89a"
        frames = iio.imread(path)
        assert frames.ndim == 4 and len(frames) > 1
        assert len(frames) == int(rows[i]["length_steps"]) + 1, path


@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> Path:
    """The grid without videos."""
    out = tmp_path_factory.mktemp("plain")
    result = run(*GRID, "--out", out)
    assert result.exit_code == 0, result.output
    return out


def cells(out: Path) -> list[Path]:
    return sorted(d for d in (out / "cells").iterdir() if d.is_dir())


def test_grid_record_in_workers_keeps_the_numbers(plain, tmp_path):
    out = tmp_path / "recorded"
    result = run(*GRID, "--workers", "2", "--record", "2", "--out", out)
    assert result.exit_code == 0, result.output
    assert "2 run, 0 reused" in said(result) and "4 videos" in said(result)
    assert (out / "results.csv").read_bytes() == (plain / "results.csv").read_bytes()
    assert [d.name for d in cells(out)] == [d.name for d in cells(plain)]
    for recorded, bare in zip(cells(out), cells(plain), strict=True):
        for file in ("episodes.csv", "summary.json"):
            assert (recorded / file).read_bytes() == (bare / file).read_bytes(), recorded.name
        check_gifs(recorded, 2)
    assert not list(out.rglob(".*")), "temporary files left behind"


def test_complete_cells_rerun_with_record_only_get_videos(plain, tmp_path):
    out = tmp_path / "grid"
    shutil.copytree(plain, out)
    stamp = {d.name: (d / "episodes.csv").stat().st_mtime_ns for d in cells(out)}
    result = run(*GRID, "--record", "1", "--out", out)
    assert result.exit_code == 0, result.output
    assert "0 run, 2 reused" in said(result)
    for d in cells(out):
        assert (d / "episodes.csv").stat().st_mtime_ns == stamp[d.name], "cell was run again"
        check_gifs(d, 1)
    first = {d.name: video_file(d / "videos", 0).stat().st_mtime_ns for d in cells(out)}
    result = run(*GRID, "--workers", "2", "--record", "5", "--out", out)  # > the 2 episodes
    assert result.exit_code == 0, result.output
    for d in cells(out):
        check_gifs(d, 2)
        assert video_file(d / "videos", 0).stat().st_mtime_ns == first[d.name], "re-recorded"


def test_eval_record_keeps_the_numbers(tmp_path):
    args = ["eval", "--scenario", "navigation", "--gamma", "0.3", "--episodes", "3"]
    args += ["--set", "world.timeout_steps=30"]
    bare, recorded = tmp_path / "bare", tmp_path / "recorded"
    assert run(*args, "--out", bare).exit_code == 0
    result = run(*args, "--workers", "2", "--record", "2", "--out", recorded)
    assert result.exit_code == 0, result.output
    for file in ("episodes.csv", "summary.json"):
        assert (bare / file).read_bytes() == (recorded / file).read_bytes(), file
    check_gifs(recorded, 2)


def test_stochastic_eval_samples_alike_in_any_worker_and_replays(tmp_path):
    """Sampled actions come from each episode's seed: 1 worker and 2 workers write the same
    bytes, the videos replay the sampled episodes, and the samples differ from the mean."""
    args = ["eval", "--scenario", "navigation", "--policy", str(POLICY), "--episodes", "3"]
    args += ["--set", "world.timeout_steps=40"]
    one, two, mean = tmp_path / "one", tmp_path / "two", tmp_path / "mean"
    assert run(*args, "--stochastic", "--out", one).exit_code == 0
    result = run(*args, "--stochastic", "--workers", "2", "--record", "2", "--out", two)
    assert result.exit_code == 0, result.output
    for file in ("episodes.csv", "summary.json"):
        assert (one / file).read_bytes() == (two / file).read_bytes(), file
    check_gifs(two, 2)
    assert run(*args, "--out", mean).exit_code == 0
    assert (mean / "episodes.csv").read_bytes() != (one / "episodes.csv").read_bytes()


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (["grid", "navigation", "--record", "-1"], "Invalid value for '--record'"),
        (
            ["sweep", "--policy", str(POLICY), "--scenario", "navigation"]
            + ["--vary", "world.n_agents=3", "--record", "-1"],
            "Invalid value for '--record'",
        ),
        (["eval", "--scenario", "navigation", "--gamma", "0.3", "--record", "-2"], "'--record'"),
        (["eval", "--scenario", "navigation", "--gamma", "0.3", "--record", "1"], "needs --out"),
    ],
    ids=["grid", "sweep", "eval", "eval-no-out"],
)
def test_bad_record_is_refused(command, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if command[0] != "eval":
        command = [*command, "--out", "out"]
    result = run(*command)
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    assert list(tmp_path.iterdir()) == []


def test_a_replay_that_differs_from_its_episode_is_refused(tmp_path):
    env = asrl_cli.make("navigation", render_mode="rgb_array", **FIXED_GAMMA)
    controller = BuiltinController(env)
    seed = episode_seeds(0, 1)[0]
    rec = run_episode(env, controller, seed, 0)
    done = record_episodes(
        env, controller, [(0, seed)], tmp_path, expected={0: (rec.length_steps, rec.episode_return)}
    )
    assert done[0]["steps"] == rec.length_steps and video_file(tmp_path, 0).is_file()
    with pytest.raises(ReplayMismatch, match="not reproducible"):
        record_episodes(
            env, controller, [(1, seed)], tmp_path, expected={1: (rec.length_steps + 1, 0.0)}
        )
    assert not video_file(tmp_path, 1).exists()
    env.close()
