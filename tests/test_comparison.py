"""The end-to-end comparison figure and table: moving averages over training episodes, the
cumulative cost, runs grouped by domain and algorithm, and the report section."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from asrl_cli.evaluation.comparison import Run, curves, plot_comparison
from asrl_cli.evaluation.report import build_report
from asrl_cli.scenario.registry import load_scenario


def test_moving_average_and_cumulative_cost() -> None:
    run = Run(
        path=Path("."),
        domain="navigation",
        algorithm="ppo_lag",
        cost_limit=0.25,
        steps=np.array([10.0, 20.0, 30.0, 40.0]),
        returns=np.array([1.0, 2.0, 3.0, 4.0]),
        violations=np.array([1.0, 0.0, 0.0, 1.0]),
    )
    out = curves(run, np.array([5.0, 20.0, 35.0, 40.0]), window=2)
    assert np.isnan(out["return"][0]) and out["total"][0] == 0.0  # no episode yet
    np.testing.assert_allclose(out["return"][1:], [1.5, 2.5, 3.5])  # the last 2 episodes
    np.testing.assert_allclose(out["cost"][1:], [0.5, 0.0, 0.5])
    np.testing.assert_allclose(out["total"], [0.0, 1.0, 1.0, 2.0])


def _fake_run(
    root: Path, scenario: str, algorithm: str, seed: int, rate: float, overrides: tuple = ()
) -> Path:
    """A run directory as the trainer leaves it (config, resolved scenario, episodes)."""
    run = root / scenario / algorithm / f"s{seed}"
    run.mkdir(parents=True)
    seeded = (f"training.seed={seed}", *overrides)
    (run / "scenario.yaml").write_text(load_scenario(scenario, seeded).standalone_text())
    config = {"algorithm": {"name": algorithm}, "cost_limit": 0.25, "seed": seed}
    (run / "config.json").write_text(json.dumps(config))
    rng = np.random.default_rng(seed)
    lines = ["update,steps,return,cost,length"]
    for i in range(300):
        cost = float(rng.random() < rate)
        lines.append(f"{1 + i // 50},{(i + 1) * 40},{rng.normal(0.5, 0.1)!r},{cost!r},15")
    (run / "training_episodes.csv").write_text("\n".join(lines) + "\n")
    header = "update,steps,return_mean,cost_mean"
    (run / "progress.csv").write_text(header + "\n" + "\n".join(
        f"{u},{u * 2048},0.5,0.1" for u in range(1, 7)) + "\n")  # fmt: skip
    return run


def test_report_groups_runs_by_domain_and_algorithm(tmp_path: Path) -> None:
    grid = tmp_path / "grid"
    runs = [_fake_run(grid, "navigation_e2e_nofilter", "ppo_lag", s, rate=0.7) for s in (0, 1)] + [
        _fake_run(grid, "navigation_e2e", "asrl", 0, rate=0.2)
    ]
    cells = [{"run_dir": str(r.relative_to(grid))} for r in runs[:2]]
    (grid / "train_grid.json").write_text(json.dumps({"cells": cells}))
    figure, rows = plot_comparison(runs, tmp_path / "fig.png")
    assert figure.is_file()
    by_algo = {r["algorithm"]: r for r in rows}
    assert by_algo["PPO-Lag"]["seeds"] == 2 and by_algo["ASRL"]["seeds"] == 1
    assert by_algo["PPO-Lag"]["cost"] == pytest.approx(0.7, abs=0.15)  # last 100 episodes
    assert by_algo["ASRL"]["total_cost"] < by_algo["PPO-Lag"]["total_cost"]
    assert {r["domain"] for r in rows} == {"navigation"}

    index = build_report([grid, runs[2]], tmp_path / "report")
    text = index.read_text()
    assert "Safe-RL comparison" in text and "| navigation | PPO-Lag | 2 |" in text
    assert (tmp_path / "report" / "comparison.png").is_file()


def test_runs_of_two_scenarios_are_not_averaged_as_seeds(tmp_path: Path) -> None:
    runs = [
        _fake_run(tmp_path, "racing_2opp_nofilter", "ppo_lag", 0, rate=0.2),
        _fake_run(tmp_path, "racing_2opp_nofilter_centerline", "ppo_lag", 1, rate=0.6),
    ]
    with pytest.raises(ValueError, match="racing ppo_lag runs come from 2 scenarios") as err:
        plot_comparison(runs, tmp_path / "fig.png")
    assert "racing_2opp_nofilter_centerline: " in str(err.value)
    figure, rows = plot_comparison(runs[1:], tmp_path / "fig.png")  # one scenario: fine
    assert rows[0]["seeds"] == 1


def test_runs_with_other_settings_are_not_averaged_as_seeds(tmp_path: Path) -> None:
    """The same scenario trained with a ``--set`` is another experiment, not another seed;
    the seed, the budget and runtime knobs are not settings."""
    same = [
        _fake_run(tmp_path / "a", "navigation_e2e", "asrl", 0, rate=0.3),
        _fake_run(
            tmp_path / "a",
            "navigation_e2e",
            "asrl",
            1,
            rate=0.3,
            overrides=("training.total_steps=4096", "training.torch_threads=2"),
        ),  # fmt: skip
    ]
    _, rows = plot_comparison(same, tmp_path / "fig.png")
    assert rows[0]["seeds"] == 2
    other = _fake_run(tmp_path / "b", "navigation_e2e", "asrl", 2, rate=0.3, overrides=(
        "training.algorithm.steps_per_env=512",))  # fmt: skip
    with pytest.raises(ValueError, match="trained with different settings") as err:
        plot_comparison([*same, other], tmp_path / "fig.png")
    assert f"{other}: steps_per_env=512" in str(err.value)
    assert f"{same[0]}: steps_per_env=2048" in str(err.value)
