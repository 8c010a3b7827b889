"""A racing scenario may draw its track per episode (`world.track: {choice: [...]}`): the draw is
a function of the episode's seed, covers the list by its weights, every track is built once
with the env, and an entry that names no track is refused at its position."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import asrl_cli
from asrl_cli.cli import app
from asrl_cli.envs.racing import OUTCOMES
from asrl_cli.evaluation.runner import BuiltinController, run_episodes
from asrl_cli.scenario.registry import shipped_dir

FIXED = {"safety.class_k.gamma": "fixed", "safety.class_k.value": "0.5"}
TWO_TRACKS = "{choice: [oval, general]}"


def _make(track: str, **more: str):
    return asrl_cli.make("racing_2opp", **{"world.track": track, **FIXED, **more})


def _scenario(tmp_path: Path, track_block: str) -> Path:
    base = (shipped_dir("scenarios") / "racing_2opp.yaml").resolve()
    path = tmp_path / "choice.yaml"
    path.write_text(f"asrl: 1\nextends: {base}\nname: choice\nworld:\n{track_block}")
    return path


def test_the_draw_is_a_function_of_the_episode_seed():
    first, second = _make(TWO_TRACKS), _make(TWO_TRACKS)
    for seed in range(12):
        obs_a, info_a = first.reset(seed=seed)
        obs_b, info_b = second.reset(seed=11 - seed)  # another history before this seed
        obs_b, info_b = second.reset(seed=seed)
        assert info_a["track"] == info_b["track"]
        np.testing.assert_array_equal(obs_a, obs_b)


def test_the_draw_covers_the_list_by_its_weights():
    env = _make("{choice: [oval, general], weights: [1, 3]}")
    drawn = [env.reset(seed=seed)[1]["track"] for seed in range(400)]
    assert set(drawn) == {"oval", "general"}
    assert drawn.count("general") / len(drawn) == pytest.approx(0.75, abs=0.07)
    equal = _make(TWO_TRACKS)
    drawn = [equal.reset(seed=seed)[1]["track"] for seed in range(400)]
    assert drawn.count("general") / len(drawn) == pytest.approx(0.5, abs=0.08)


def test_a_single_track_draws_nothing():
    """A plain world.track (or a choice of one) consumes no random draw: its episodes are the
    ones it had before choices existed."""
    plain, listed = _make("oval"), _make("{choice: [oval]}")
    for seed in (0, 5):
        (obs_p, info_p), (obs_l, info_l) = plain.reset(seed=seed), listed.reset(seed=seed)
        assert info_p == info_l and info_p["track"] == "oval"
        np.testing.assert_array_equal(obs_p, obs_l)


def test_every_track_is_built_with_the_env_not_per_reset(monkeypatch):
    env = _make(TWO_TRACKS)
    built = {id(world["track"]) for world in env.unwrapped._track_worlds}

    def refuse(*args, **kwargs):
        raise AssertionError("a track was loaded after the env was built")

    monkeypatch.setattr("asrl_cli.worlds.track_files.read_track", refuse)
    monkeypatch.setattr("asrl_cli.worlds.track_files.raceline_for", refuse)
    seen = set()
    for seed in range(10):
        obs, info = env.reset(seed=seed)
        assert id(env.unwrapped.track) in built
        assert obs.shape == env.observation_space.shape  # the same size on every track
        seen.add(info["track"])
    assert seen == {"oval", "general"}


def test_a_two_episode_race_on_a_two_track_choice():
    env = _make(TWO_TRACKS, **{"world.timeout_s": "6.0"})
    by_track = {}
    for seed in range(10):
        by_track.setdefault(env.reset(seed=seed)[1]["track"], seed)
    seeds = [by_track["oval"], by_track["general"]]  # one episode on each track
    records = run_episodes(env, BuiltinController(env), seeds)
    assert len(records) == 2
    for rec in records:
        assert rec.length_steps > 0
        assert sum(rec.extras[o] for o in OUTCOMES) == 1.0


def test_an_unknown_entry_is_refused_at_its_position(tmp_path):
    scenario = _scenario(tmp_path, "  track:\n    choice: [oval, nosuch]\n")
    result = CliRunner().invoke(app, ["validate", str(scenario)])
    assert result.exit_code == 2
    column = "    choice: [oval, nosuch]".index("nosuch") + 1
    assert f"{scenario}:6:{column}: world.track.choice[1]: no track 'nosuch'" in result.output
    assert "Traceback" not in result.output


def test_weights_must_match_the_tracks_and_be_positive(tmp_path):
    scenario = _scenario(tmp_path, "  track: {choice: [oval, general], weights: [1.0, 0]}\n")
    result = CliRunner().invoke(app, ["validate", str(scenario)])
    assert result.exit_code == 2
    column = "  track: {choice: [oval, general], weights: [1.0, 0]}".index("0]") + 1
    assert f"{scenario}:5:{column}: world.track.weights[1]: must be greater than 0" in (
        result.output
    )
    result = CliRunner().invoke(
        app, ["validate", "racing_2opp", "--set", "world.track={choice: [oval], weights: [1, 2]}"]
    )
    assert result.exit_code == 2 and "2 weights for 1 tracks" in result.output


def test_an_unusable_track_of_a_choice_blames_its_file_then_its_entry(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "asrl_track: 1\nname: bad\nwidth_m: {left: 1.0, right: 1.0}\n"
        "points: [[0, 0], [1, 0], [1, 1]]\n"
    )
    scenario = _scenario(tmp_path, "  track:\n    choice:\n      - oval\n      - bad.yaml\n")
    result = CliRunner().invoke(app, ["validate", str(scenario)])
    assert result.exit_code == 2
    assert result.output.startswith(f"{bad}: a closed track needs at least 4")
    assert f"world.track.choice[1] at {scenario}:8:9" in result.output


def test_a_policy_trained_on_a_track_choice_has_no_numeric_training_range(monkeypatch):
    """A sweep over world.track of a policy trained on a choice of tracks draws no training
    range (the choice is of names, not numbers) instead of failing on it."""
    from asrl_cli.evaluation import sweep

    card = {"card": {"scenario": {"text": "world:\n  track: {choice: [oval, general]}\n"}}}
    monkeypatch.setattr("asrl_cli.rl.checkpoint.load_policy_file", lambda path: card)
    assert sweep.training_range(Path("policy.pt"), "world.track") is None
    card["card"]["scenario"]["text"] = "world:\n  n: {choice: [3, 5]}\n"
    assert sweep.training_range(Path("policy.pt"), "world.n").points == (3.0, 5.0)
