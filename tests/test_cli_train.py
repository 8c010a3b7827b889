"""`asrl train`, `asrl eval --policy`, `--resume` and `asrl plot` as a user runs them, with a
tiny budget; and a policy file that would run code is refused."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.scenario.registry import load_scenario

ROOT = Path(__file__).resolve().parents[1]

runner = CliRunner()
TINY = [
    "--set",
    "training.num_envs=1",
    "--set",
    "training.algorithm.steps_per_env=128",
    "--set",
    "training.algorithm.minibatches=4",
    "--set",
    "training.algorithm.epochs=2",
    "--set",
    "training.eval_every_updates=1",
    "--set",
    "training.eval_episodes=2",
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    result = runner.invoke(
        app,
        [
            "train",
            "navigation",
            "--steps",
            "256",
            "--seed",
            "3",
            "--runs",
            str(runs),
            "--no-progress",
            *TINY,
        ],
    )
    assert result.exit_code == 0, result.output
    (run,) = runs.iterdir()
    return run


def test_train_writes_a_run_directory(trained):
    assert trained.name.startswith("navigation-") and trained.name.endswith("-s3")
    for name in (
        "scenario.yaml",
        "config.json",
        "progress.csv",
        "checkpoints/last.pt",
        "checkpoints/best.pt",
        "checkpoints/resume.pt",
    ):
        assert (trained / name).is_file(), name
    rows = (trained / "progress.csv").read_text().strip().splitlines()
    header = rows[0].split(",")
    for col in (
        "update",
        "steps",
        "wall_s",
        "sps",
        "return_mean",
        "cost_mean",
        "episode_length_mean",
        "lambda",
        "gamma_mean",
    ):
        assert col in header
    assert len(rows) == 3  # two updates of 128 steps
    config = json.loads((trained / "config.json").read_text())
    assert config["seed"] == 3 and config["frame_stack"] == 1  # the ablation scenario's block


def test_eval_policy_same_keys_as_builtin(trained, tmp_path):
    out = tmp_path / "pol"
    result = runner.invoke(
        app,
        [
            "eval",
            "--policy",
            str(trained / "checkpoints/last.pt"),
            "--scenario",
            "navigation",
            "--episodes",
            "2",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    builtin = tmp_path / "fixed"
    runner.invoke(
        app,
        [
            "eval",
            "--scenario",
            "navigation",
            "--gamma",
            "0.5",
            "--episodes",
            "2",
            "--out",
            str(builtin),
        ],
    )
    assert set(summary) == set(json.loads((builtin / "summary.json").read_text()))
    again = tmp_path / "again"
    runner.invoke(
        app,
        [
            "eval",
            "--policy",
            str(trained / "checkpoints/last.pt"),
            "--scenario",
            "navigation",
            "--episodes",
            "2",
            "--out",
            str(again),
        ],
    )
    assert (again / "episodes.csv").read_text() == (out / "episodes.csv").read_text()


def test_eval_policy_refuses_mismatched_scenario(trained):
    result = runner.invoke(
        app,
        [
            "eval",
            "--policy",
            str(trained / "checkpoints/last.pt"),
            "--scenario",
            "navigation_e2e",
            "--episodes",
            "1",
        ],
    )
    assert result.exit_code == 2
    assert "Traceback" not in result.output and "action" in result.output


def test_resume_continues_the_run(trained):
    result = runner.invoke(
        app, ["train", "--resume", str(trained), "--steps", "384", "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    updates = [
        r.split(",")[0] for r in (trained / "progress.csv").read_text().strip().splitlines()[1:]
    ]
    assert updates == ["1", "2", "3"]


def test_plot_curves(trained, tmp_path):
    out = tmp_path / "curves.png"
    result = runner.invoke(app, ["plot", str(trained), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 10_000


class _Payload:
    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


# torch notes the crafted file's pickle protocol before refusing it: expected here.
@pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")
def test_malicious_policy_file_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    payload = _Payload()
    payload.marker = marker
    bad = tmp_path / "evil.pt"
    bad.write_bytes(pickle.dumps(payload))
    result = runner.invoke(
        app, ["eval", "--policy", str(bad), "--scenario", "navigation", "--episodes", "1"]
    )
    assert result.exit_code == 2
    assert not marker.exists()
    assert "Traceback" not in result.output


def test_a_scenario_with_nothing_to_learn_is_refused_before_any_run_directory(tmp_path):
    """plaza_fixed: a fixed gamma and the built-in MPC leave a policy no head; training it is
    refused with what to change, and no half-written run is left behind."""
    runs = tmp_path / "runs"
    result = runner.invoke(app, ["train", "plaza_fixed", "--steps", "64", "--runs", str(runs)])
    assert result.exit_code == 2
    assert "nothing for a policy to learn" in result.output
    assert "asrl eval --scenario plaza_fixed" in result.output
    assert "Traceback" not in result.output and not runs.exists()


def test_a_run_of_a_scenario_with_relative_paths_resumes_from_anywhere(tmp_path):
    # A user's scenario names its track relative to itself. The run's scenario.yaml is a copy
    # in another folder: it records the original's folder, so training, resume and a moved run
    # all read the same track file.
    (tmp_path / "tracks").mkdir()
    (tmp_path / "tracks" / "loop.yaml").write_bytes((ROOT / "tracks" / "oval.yaml").read_bytes())
    (tmp_path / "exp").mkdir()
    scenario = tmp_path / "exp" / "my_race.yaml"
    base = ROOT / "scenarios" / "racing_2opp.yaml"
    scenario.write_text(
        f"asrl: 1\nextends: {base}\nname: my_race\nworld:\n  track: ../tracks/loop.yaml\n"
    )
    runs = tmp_path / "runs"
    args = ["train", str(scenario), "--steps", "128", "--runs", str(runs), "--no-progress"]
    result = runner.invoke(app, [*args, *TINY])
    assert result.exit_code == 0, result.output
    (run,) = runs.iterdir()
    copy = load_scenario(run / "scenario.yaml")
    assert copy.base_dir == scenario.parent.resolve()
    assert copy.episode_sha256 == load_scenario(scenario).episode_sha256  # the same episodes
    moved = tmp_path / "elsewhere" / run.name
    moved.parent.mkdir()
    run.rename(moved)
    result = runner.invoke(
        app, ["train", "--resume", str(moved), "--steps", "256", "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    assert len((moved / "progress.csv").read_text().strip().splitlines()) == 3
