"""The racing env: reproducibility, lap-aware progress, the wall barrier's guarantee, the
opponent count override, the racing summary keys, and refused track files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import asrl_cli
from asrl_cli.cli import app

FIXED = {"safety.class_k.gamma": "fixed", "safety.class_k.value": "0.5"}


def _rollout(seed: int, steps: int = 20) -> np.ndarray:
    env = asrl_cli.make("racing_2opp")
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for t in range(steps):
        obs, r, term, trunc, info = env.step(np.array([np.sin(t), 0.5, 0.0, 0.3], np.float32))
        out.append(np.concatenate([obs, [r, info["cost"]], info["h"]]))
        if term or trunc:
            break
    return np.concatenate(out)


def test_same_seed_same_race():
    np.testing.assert_array_equal(_rollout(2), _rollout(2))
    assert not np.array_equal(_rollout(2)[:38], _rollout(3)[:38])


def test_ego_starts_behind_and_progress_is_lap_aware():
    env = asrl_cli.make("racing_2opp", **FIXED)
    env.reset(seed=0)
    inner = env.unwrapped
    p = inner._progress()
    assert p[0] < p[1:].min()  # the ego starts at the back (paper)
    assert inner._rank() == 3
    gaps = np.sort(p)[1:] - np.sort(p)[:-1]
    assert np.all((gaps >= 3.0 - 1e-9) & (gaps <= 4.0 + 1e-9))


def _wall_steps(episodes: int, seed0: int = 0) -> tuple[int, int]:
    """Nominal input: full left slip at speed. Counts feasible steps and wall contacts."""
    env = asrl_cli.make("racing_2opp", **FIXED, **{"agents.opponents.count": 0})
    inner = env.unwrapped
    inner._ego_nominal = lambda: np.array([3.0, 0.22])  # accelerate, steer hard into the wall
    feasible = contacts = 0
    for ep in range(episodes):
        env.reset(seed=seed0 + ep)
        for _ in range(40):
            _, _, term, trunc, info = env.step(np.zeros(2, np.float32))
            if info["qp_infeasible"] == 0:
                feasible += 1
                contacts += int(info["wall_collision"])
            if term or trunc:
                break
    return feasible, contacts


def test_filtered_car_steered_at_the_wall_never_touches_it():
    feasible, contacts = _wall_steps(episodes=6)
    assert feasible > 150
    assert contacts == 0


def test_filtered_car_never_touches_the_wall_over_50_episodes():
    """The 500-episode property below at CI size: its last 50 seeds (about 2 s)."""
    feasible, contacts = _wall_steps(episodes=50, seed0=450)
    assert feasible > 1000
    assert contacts == 0, (feasible, contacts)


@pytest.mark.slow
def test_filtered_car_never_touches_the_wall_over_500_episodes():
    feasible, contacts = _wall_steps(episodes=500)
    assert contacts == 0, (feasible, contacts)


def test_opponent_count_override_and_padding():
    env = asrl_cli.make("racing_nopp", **FIXED, **{"observation.neighbours": 10})
    obs, info = env.reset(seed=1, options={"n_opponents": 5})
    assert info["n_opponents"] == 5
    rows = obs[26:].reshape(10, 6)
    assert np.all(rows[:5, 0] == 1.0) and np.all(rows[5:] == 0.0)
    with pytest.raises(ValueError):
        env.reset(options={"n_opponents": 11})


def test_nearest_opponents_are_observed_so_a_2_opponent_policy_fits():
    """racing_nopp observes the 2 nearest of up to 10 opponents: the observation space is
    racing_2opp's, and the rows are the two smallest |track distance| among all opponents."""
    two = asrl_cli.make("racing_2opp", **FIXED)
    many = asrl_cli.make("racing_nopp", **FIXED)
    assert many.observation_space == two.observation_space
    obs, _ = many.reset(seed=3, options={"n_opponents": 8})
    inner = many.unwrapped
    for _ in range(5):
        obs, *_ = many.step(np.zeros(many.action_space.shape, np.float32))
    p = inner._progress()
    nearest = np.sort(np.abs(p[1:] - p[0]))[:2]
    rows = obs[26:].reshape(2, 6)
    assert np.all(rows[:, 0] == 1.0)
    np.testing.assert_allclose(np.abs(rows[:, 1]), nearest, rtol=1e-5)
    # The barriers still cover all eight: one active QP row per opponent, plus the two walls.
    assert int(inner._active.sum()) == 2 + 8


def test_racing_eval_summary_keys(tmp_path):
    out = tmp_path / "race"
    result = CliRunner().invoke(
        app,
        [
            "eval",
            "--scenario",
            "racing_2opp",
            "--gamma",
            "0.5",
            "--episodes",
            "2",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "mean_rank",
        "win_rate",
        "won_rate",
        "finished_not_first_rate",
        "crashed_car_rate",
        "crashed_wall_rate",
        "crashed_rate",
        "timed_out_rate",
        "wall_collision_rate",
        "opponent_collision_rate",
        "lap_completion_rate",
        "mean_lap_time_s",
        "overtakes_per_episode",
    ):
        assert key in summary
    assert 1.0 <= summary["mean_rank"] <= 3.0
    header = (out / "episodes.csv").read_text().splitlines()[0]
    assert "rank" in header and "overtakes" in header


def test_unusable_track_is_refused_with_its_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "asrl_track: 1\nname: bad\nwidth_m: {left: 1.0, right: 1.0}\n"
        "points: [[0, 0], [1, 0], [1, 1]]\n"
    )
    scenario = tmp_path / "s.yaml"
    from asrl_cli.scenario.registry import shipped_dir

    base = (shipped_dir("scenarios") / "racing_2opp.yaml").resolve()
    scenario.write_text(f"asrl: 1\nextends: {base}\nname: s\nworld: {{track: bad.yaml}}\n")
    result = CliRunner().invoke(app, ["validate", str(scenario)])
    assert result.exit_code == 2
    # The track file is blamed first; the scenario line that names it follows.
    assert result.output.startswith(f"{bad}: a closed track needs at least 4")
    assert f"world.track at {scenario}:4:" in result.output
    assert "Traceback" not in result.output
    result = CliRunner().invoke(app, ["validate", "racing_2opp", "--set", f"world.track={bad}"])
    assert result.exit_code == 2 and result.output.startswith(f"{bad}: ")


def test_track_and_render_commands(tmp_path):
    runner = CliRunner()
    png = tmp_path / "track.png"
    result = runner.invoke(app, ["track", "show", "tracks/oval.yaml", "--out", str(png)])
    assert result.exit_code == 0, result.output
    assert png.stat().st_size > 10_000
    csv = tmp_path / "rl.csv"
    result = runner.invoke(app, ["track", "raceline", "tracks/oval.yaml", "--out", str(csv)])
    assert result.exit_code == 0, result.output
    assert len(csv.read_text().strip().splitlines()) > 100
    gif = tmp_path / "ep.gif"
    result = runner.invoke(
        app,
        [
            "render",
            "--scenario",
            "racing_2opp",
            "--gamma",
            "0.5",
            "--nominal",
            "lattice",
            "--seed",
            "3",
            "--out",
            str(gif),
            "--set",
            "world.timeout_s=1.0",
        ],
    )
    assert result.exit_code == 0, result.output
    assert gif.stat().st_size > 10_000
    result = runner.invoke(app, ["track", "show", "nowhere.yaml"])
    assert result.exit_code == 2 and "Traceback" not in result.output


def test_eval_ablation_with_more_opponents(tmp_path):
    out = tmp_path / "abl"
    result = CliRunner().invoke(
        app,
        [
            "eval",
            "--scenario",
            "racing_nopp",
            "--gamma",
            "0.5",
            "--nominal",
            "lattice",
            "--n-opponents",
            "4",
            "--episodes",
            "1",
            "--out",
            str(out),
            "--set",
            "world.timeout_s=2.0",
        ],
    )
    assert result.exit_code == 0, result.output
    rows = (out / "episodes.csv").read_text().splitlines()
    assert rows[1].split(",")[2] == "5"  # n_agents: the ego and 4 opponents


@pytest.mark.parametrize("track", ["general", "oval", "hairpins"])
def test_env_opponents_drive_without_wall_contact(track):
    """The env's pure-pursuit opponents (lookahead along the raceline by track s) stay off the
    walls on every shipped track."""
    env = asrl_cli.make(
        "racing_2opp_lattice", **FIXED, **{"world.track": track, "world.timeout_s": 8.0}
    )
    for seed in range(2):
        env.reset(seed=seed)
        done = False
        while not done:
            *_, term, trunc, _ = env.step(np.zeros(0, np.float32))
            done = term or trunc
        assert not env.unwrapped.race.crashed[1:].any()


OUTCOME_CASES = {
    # overrides -> the outcome they must produce (every episode gets exactly one)
    "timed_out": {"world.timeout_s": "1.0"},
    "finished_not_first": {  # the line 1-2 m ahead of the leader, the ego at the back
        "world.start.section": "[0.985, 0.99]",
        "world.timeout_s": "4.0",
    },
    "won": {  # alone, the line just ahead
        "world.start.section": "[0.985, 0.99]",
        "agents.opponents.count": "0",
    },
    "crashed_car": {  # no opponent barrier, opponents parked ahead on the main straight
        "agents.ego.safety.barriers": "[wall_left, wall_right]",
        "agents.opponents.behaviour.speed_scale": "0.0",
        "world.start.lateral_m": "0.0",
        "world.start.section": "[0.0, 0.01]",
    },
    "crashed_wall": {  # no wall barrier, steered into the wall (below)
        "agents.ego.safety.barriers": "[opponent]",
        "agents.opponents.count": "0",
    },
}


@pytest.mark.parametrize("expected", OUTCOME_CASES)
def test_racing_outcomes_are_exclusive_and_sum_to_one(expected):
    from asrl_cli.envs.racing import OUTCOMES
    from asrl_cli.evaluation.runner import BuiltinController, run_episodes, summarize

    env = asrl_cli.make("racing_2opp", **FIXED, **OUTCOME_CASES[expected])
    inner = env.unwrapped
    if expected == "crashed_wall":
        inner._ego_nominal = lambda: np.array([3.0, 0.22])  # accelerate, full slip left
    if expected == "crashed_car":
        inner._ego_nominal = lambda: np.array([3.0, 0.0])  # accelerate straight ahead
    records = run_episodes(env, BuiltinController(env), [0, 1, 2])
    for rec in records:
        flags = [rec.extras[o] for o in OUTCOMES]
        assert sorted(flags) == [0.0] * (len(OUTCOMES) - 1) + [1.0], rec.extras
        assert rec.extras[expected] == 1.0, rec.extras
        assert rec.success == (expected == "won") and rec.timeout == (expected == "timed_out")
        assert rec.collision == expected.startswith("crashed")
        assert rec.extras["win"] >= rec.extras["won"]  # the paper's win also counts timeouts
    summary = summarize(
        records,
        seed=0,
        scenario_sha256="",
        controller="S-CBF",
        domain_metrics=inner.metrics.summary,
    )
    assert sum(summary[f"{o}_rate"] for o in OUTCOMES) == pytest.approx(1.0)
    assert summary["crashed_rate"] == summary["crashed_car_rate"] + summary["crashed_wall_rate"]
    assert summary["success_rate"] == summary["won_rate"]
