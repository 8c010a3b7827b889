"""`plot_runs` on hand-written progress logs: what each panel shows, without training."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from asrl_cli.evaluation import plots

COLUMNS = ["update", "steps", "return_mean", "cost_mean", "lambda", "gamma_mean", "gamma_std"]


def _run(root: Path, name: str, lam: str, gamma: str) -> Path:
    run = root / name
    run.mkdir(parents=True)
    with open(run / "progress.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        for update in range(1, 6):
            writer.writerow(
                [update, 2048 * update, 0.1 * update, 0.2, lam, gamma, "0.1" if gamma else ""]
            )
    return run


@pytest.fixture
def captured(monkeypatch):
    """The figure plot_runs saves, with its texts and lines still readable."""
    figures = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, out, **_: figures.append(fig) or out)
    return figures


def _panel_texts(fig) -> list[list[str]]:
    return [[t.get_text() for t in ax.texts] for ax in fig.axes]


def test_runs_without_multiplier_or_gamma_say_so(tmp_path, captured):
    plots.plot_runs([_run(tmp_path, "cpo", "", "")], tmp_path / "c.png")
    texts = _panel_texts(captured[0])
    assert texts[0] == [] and texts[1] == []  # return and cost are plotted as usual
    assert texts[2] == [plots.NOT_LOGGED["lambda"]]
    assert texts[3] == [plots.NOT_LOGGED["gamma_mean"]]


def test_one_run_with_gamma_fills_the_panel(tmp_path, captured):
    runs = [_run(tmp_path, "asrl", "1.0", "0.5"), _run(tmp_path, "ppo_lag", "0.7", "")]
    plots.plot_runs(runs, tmp_path / "c.png")
    fig = captured[0]
    assert all(texts == [] for texts in _panel_texts(fig))
    gamma_lines = [line.get_ydata() for line in fig.axes[3].lines]
    assert np.allclose(gamma_lines[0], 0.5) and np.isnan(gamma_lines[1]).all()


def test_runs_trained_with_other_settings_are_separate_curves(tmp_path, captured):
    """Seeds of one scenario share a curve; a run of it trained with a ``--set`` gets its own,
    named by the setting that differs."""
    from asrl_cli.scenario.registry import load_scenario

    runs = []
    for seed, extra in ((0, ()), (1, ()), (2, ("training.algorithm.lr=0.001",))):
        run = _run(tmp_path / "navigation_e2e" / "asrl", f"s{seed}", "1.0", "0.5")
        text = load_scenario("navigation_e2e", (f"training.seed={seed}", *extra)).standalone_text()
        (run / "scenario.yaml").write_text(text)
        runs.append(run)
    plots.plot_runs(runs, tmp_path / "c.png")
    labels = sorted(line.get_label() for line in captured[0].axes[0].lines)
    assert labels == [
        "navigation_e2e asrl [lr=0.0003] (2 runs)",
        "navigation_e2e asrl [lr=0.001] (1 run)",
    ]
