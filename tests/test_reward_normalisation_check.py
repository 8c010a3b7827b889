"""scripts/reward_normalisation_check.py: what a per-step standardiser with clip 5 leaves of a
reward paid only at the episode's end, against a hand computation."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "reward_normalisation_check.py"
spec = importlib.util.spec_from_file_location("reward_normalisation_check", SCRIPT)
check = importlib.util.module_from_spec(spec)
spec.loader.exec_module(check)


def _run(tmp_path: Path, kind: str, returns: list[float], length: int) -> Path:
    (tmp_path / "scenario.yaml").write_text(f"name: x\nreward:\n  kind: {kind}\n")
    rows = "".join(f"{(i + 1) * length},{r},0,{length}\n" for i, r in enumerate(returns))
    (tmp_path / "training_episodes.csv").write_text("steps,return,cost,length\n" + rows)
    return tmp_path


def test_bad_results_are_clipped_and_survival_is_paid(tmp_path):
    # Episodes of 100 steps ending at -2 or -0.1 in turn: per step, mean -0.0105 and std 0.1412,
    # so -2 is seen as -14 (clipped at -5), -0.1 as -0.63, and each zero reward as +0.074.
    run = _run(tmp_path, "relative_progress", [-2.0, -0.1] * 300, 100)
    figures = check.replay(run)
    assert figures["episodes"] == 600
    assert figures["final_reward_clipped (last 500)"] == pytest.approx(0.5)
    assert figures["zero_reward_seen_as (last 500)"] == pytest.approx(0.0105 / 0.1412, rel=0.01)


def test_a_dense_reward_is_refused(tmp_path):
    run = _run(tmp_path, "progress", [0.5] * 10, 20)
    with pytest.raises(SystemExit, match="not paid at the end only"):
        check.replay(run)
