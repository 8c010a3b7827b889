"""Tests of episode recording: GIF frames, the gamma strip, MP4 refusal, atomic writes."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

import asrl_cli
from asrl_cli.evaluation import record
from asrl_cli.evaluation.record import STRIP_WIDTH_PX, record_episode
from asrl_cli.evaluation.runner import BuiltinController

FIXED_GAMMA = {"safety.class_k.gamma": "fixed", "safety.class_k.value": 0.5}


@pytest.fixture(scope="module")
def env():
    env = asrl_cli.make("navigation", render_mode="rgb_array", **FIXED_GAMMA)
    yield env
    env.close()


def count_steps(env, seed: int) -> tuple[int, tuple[int, ...]]:
    """Env steps of the seeded episode under the built-in controller, and the scene size."""
    controller = BuiltinController(env)
    obs, _ = env.reset(seed=seed)
    shape = env.render().shape
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, _ = env.step(controller.act(obs))
        steps, done = steps + 1, terminated or truncated
    return steps, shape


def test_gif_has_one_frame_per_step_and_gamma_strip(env, tmp_path: Path) -> None:
    steps, scene_shape = count_steps(env, seed=1)
    out = tmp_path / "gifs" / "episode.gif"
    summary = record_episode(env, BuiltinController(env), 1, out)
    assert out.is_file()
    frames = iio.imread(out)
    assert frames.ndim == 4
    assert len(frames) == steps + 1 == summary["frames"]
    assert summary["steps"] == steps and summary["frame_stride"] == 1
    height, width = frames.shape[1:3]
    assert (height, width) == summary["size_px"]
    assert height == scene_shape[0]
    assert width == scene_shape[1] + STRIP_WIDTH_PX > scene_shape[1]
    # The strip changes as the gamma trace grows (not a blank pad).
    strip = frames[:, :, scene_shape[1] :].astype(int)
    assert np.abs(strip[-1] - strip[0]).max() > 0
    assert summary["path"] == str(out)
    assert summary["collision"] or summary["success"] or summary["timeout"]
    assert summary["cost"] == (1.0 if summary["collision"] else 0.0)
    assert list(tmp_path.rglob(".*")) == []  # no temporary file left behind


def test_without_trace_and_with_max_frames(env, tmp_path: Path) -> None:
    steps, scene_shape = count_steps(env, seed=1)
    plain = record_episode(
        env, BuiltinController(env), 1, tmp_path / "plain.gif", gamma_trace=False
    )
    assert plain["size_px"] == scene_shape[:2]
    thin = record_episode(env, BuiltinController(env), 1, tmp_path / "thin.gif", max_frames=4)
    assert thin["steps"] == steps and thin["frame_stride"] > 1
    assert 2 <= thin["frames"] <= 5
    assert len(iio.imread(tmp_path / "thin.gif")) == thin["frames"]


def test_mp4_without_ffmpeg_is_a_clear_error(env, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(record, "ffmpeg_available", lambda: False)
    with pytest.raises(RuntimeError, match=r"MP4 needs ffmpeg: .*write a \.gif instead"):
        record_episode(env, BuiltinController(env), 1, tmp_path / "episode.mp4")
    with pytest.raises(ValueError, match="unsupported"):
        record_episode(env, BuiltinController(env), 1, tmp_path / "episode.avi")
    assert list(tmp_path.iterdir()) == []


def test_interrupted_write_leaves_nothing(env, tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "episode.gif"
    out.write_bytes(b"old")

    def broken_write(path, frames, **kwargs) -> None:
        Path(path).write_bytes(b"half a gif")
        raise KeyboardInterrupt

    monkeypatch.setattr(record.iio, "imwrite", broken_write)
    with pytest.raises(KeyboardInterrupt):
        record_episode(env, BuiltinController(env), 1, out)
    assert out.read_bytes() == b"old"  # the previous file is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["episode.gif"]


def test_env_without_rgb_rendering_is_refused(tmp_path: Path) -> None:
    env = asrl_cli.make("navigation", **FIXED_GAMMA)
    with pytest.raises(ValueError, match="rgb_array"):
        record_episode(env, BuiltinController(env), 1, tmp_path / "x.gif")
