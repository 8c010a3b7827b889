"""The CLI as a user meets it: commands on shipped scenarios, and every malformed input refused
with exit code 2, the right line, and no traceback."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.scenario.registry import shipped_dir

BASE = (shipped_dir("scenarios") / "base" / "navigation.yaml").resolve()
runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_validate_every_shipped_scenario():
    files = sorted(str(p) for p in shipped_dir("scenarios").rglob("*.yaml"))
    result = run("validate", *files)
    assert result.exit_code == 0, result.output
    assert result.output.count("ok") == len(files)


def test_schema_is_json_schema():
    result = run("schema")
    schema = json.loads(result.stdout)
    assert schema["title"] == "Scenario"
    assert "world" in schema["properties"] and "safety" in schema["properties"]


def test_compile_prints_model_and_qp():
    result = run("compile", "navigation")
    assert result.exit_code == 0, result.output
    for text in ("p[2], v[2]", "collision", "affine", "safety QP", "variables"):
        assert text in result.output


def test_eval_writes_summary_and_episodes(tmp_path):
    out = tmp_path / "scbf"
    result = run(
        "eval",
        "--scenario",
        "navigation",
        "--gamma",
        "0.5",
        "--episodes",
        "3",
        "--seed",
        "0",
        "--out",
        str(out),
    )
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "episodes",
        "success_rate",
        "collision_rate",
        "timeout_rate",
        "mean_length_steps",
        "mean_time_to_arrival_s",
        "mean_min_distance_m",
        "qp_infeasible_rate",
        "mean_intervention_norm",
        "seed",
        "scenario_sha256",
    ):
        assert key in summary
    assert summary["episodes"] == 3
    rows = (out / "episodes.csv").read_text().strip().splitlines()
    assert len(rows) == 4
    assert summary["success_rate"] + summary["collision_rate"] + summary[
        "timeout_rate"
    ] == pytest.approx(1.0)


def test_eval_is_reproducible_and_od_cbf_runs(tmp_path):
    a, b, od = tmp_path / "a", tmp_path / "b", tmp_path / "od"
    for out in (a, b):
        assert (
            run(
                "eval",
                "--scenario",
                "navigation_n5",
                "--gamma",
                "0.3",
                "--episodes",
                "2",
                "--seed",
                "5",
                "--out",
                str(out),
            ).exit_code
            == 0
        )
    assert (a / "episodes.csv").read_text() == (b / "episodes.csv").read_text()
    result = run(
        "eval", "--scenario", "navigation", "--od-cbf", "0.5", "--episodes", "2", "--out", str(od)
    )
    assert result.exit_code == 0, result.output
    assert "OD-CBF" in json.loads((od / "summary.json").read_text())["controller"]


def test_eval_refuses_adaptive_without_gamma():
    result = runner.invoke(app, ["eval", "--scenario", "navigation", "--episodes", "1"])
    assert result.exit_code == 2
    assert "adaptive" in result.output


def test_unknown_scenario_name_lists_shipped():
    result = runner.invoke(app, ["validate", "no_such_scenario"])
    assert result.exit_code == 2
    assert "navigation_e2e" in result.output


@pytest.mark.parametrize("mode", ["fixed", "optimal_decay"])
def test_bench_json_figures(mode):
    args = ["bench", "navigation", "--agents", "3,5", "--steps", "10", "--json"]
    result = run(*args, *(["--od-cbf"] if mode == "optimal_decay" else []))
    assert result.exit_code == 0, result.output
    figures = json.loads(result.stdout)
    assert figures["class_k"] == mode
    for key in (
        "rl_step_ms_median",
        "env_step_ms_median",
        "qp_solve_us_median",
        "qp_solve_us_p95",
        "n_agents",
    ):
        assert figures[key] > 0
    assert [r["n_agents"] for r in figures["per_agent_count"]] == [3, 5]


# ------------------------------------------------------------------ malformed input corpus

HEADER = f"asrl: 1\nextends: {BASE}\nname: broken\n"

CORPUS = {
    "bad_yaml": ("asrl: 1\nname: x\nworld: {kind: navigation\n", 4, None, ""),
    "unknown_key": (
        HEADER + "world:\n  kind: navigation\n  n_agent: 5\n",
        6,
        3,
        "unknown key 'n_agent'",
    ),
    "wrong_type": (HEADER + "world:\n  kind: navigation\n  dt_s: fast\n", 6, 9, "dt_s"),
    "unknown_name": (
        HEADER + "safety:\n  barriers:\n    - name: collision\n      for_each: other\n"
        '      h: "norm(ego.p - other.p) - D_z"\n      params: {D_s: 5.0}\n      gamma: agents\n',
        8,
        35,
        "unknown name 'D_z'",
    ),
    "python_code": (
        HEADER + "safety:\n  barriers:\n    - name: collision\n      for_each: other\n"
        "      h: \"__import__('os').system('touch pwned')\"\n      gamma: agents\n",
        8,
        None,
        "",
    ),
    "missing_extends": ("asrl: 1\nextends: nowhere/base.yaml\nname: x\n", 2, None, "not found"),
    "residual_without_waypoint": (
        HEADER + "agents:\n  ego:\n    nominal: {waypoint_residual: true}\n",
        6,
        None,
        "needs target: waypoint",
    ),
}


@pytest.mark.parametrize("case", sorted(CORPUS))
def test_malformed_input_is_refused_with_its_line(case, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text, line, col, fragment = CORPUS[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(text)
    result = runner.invoke(app, ["validate", str(path)])
    output = result.output
    assert result.exit_code == 2, output
    assert "Traceback" not in output
    col_pattern = str(col) if col else r"\d+"
    assert re.search(rf"{re.escape(path.name)}:{line}:{col_pattern}:", output), output
    assert fragment in output
    assert not (tmp_path / "pwned").exists()


def test_cyclic_extends_is_refused(tmp_path):
    (tmp_path / "a.yaml").write_text("asrl: 1\nextends: b.yaml\nname: a\n")
    (tmp_path / "b.yaml").write_text("asrl: 1\nextends: a.yaml\nname: b\n")
    result = runner.invoke(app, ["validate", str(tmp_path / "a.yaml")])
    assert result.exit_code == 2
    assert "cyclic" in result.output and "Traceback" not in result.output


def test_all_problems_reported_at_once(tmp_path):
    path = tmp_path / "many.yaml"
    path.write_text(HEADER + "world:\n  kind: navigation\n  n_agent: 5\n  dt_s: fast\n")
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    assert "n_agent" in result.output and "dt_s" in result.output


def test_set_override_errors_are_refused(tmp_path):
    result = runner.invoke(app, ["validate", "navigation", "--set", "world.dt_s"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    result = runner.invoke(app, ["validate", "navigation_n5", "--set", "world.n_agents=9"])
    assert result.exit_code == 2 and "max_agents" in result.output
    result = run("validate", "navigation", "--set", "world.n_agents=4")
    assert result.exit_code == 0


def test_shipped_scenario_found_by_name_or_file_name():
    for name in ("navigation_e2e", "navigation_e2e.yaml", str(Path("x") / "navigation_e2e.yaml")):
        result = run("validate", name)
        assert result.exit_code == 0, result.output


def test_eval_workers_give_the_same_episodes(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    for out, workers in ((one, "1"), (two, "2")):
        result = run(
            "eval",
            "--scenario",
            "navigation",
            "--od-cbf",
            "0.5",
            "--episodes",
            "5",
            "--seed",
            "4",
            "--workers",
            workers,
            "--out",
            str(out),
        )
        assert result.exit_code == 0, result.output
    assert (one / "episodes.csv").read_text() == (two / "episodes.csv").read_text()
    assert json.loads((one / "summary.json").read_text()) == json.loads(
        (two / "summary.json").read_text()
    )
