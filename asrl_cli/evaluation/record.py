"""Recordings for people: one seeded episode written as a GIF (or MP4) with a gamma strip.

Each frame is the env's own ``render()`` picture; with ``gamma_trace=True`` a strip of the same
height is drawn beside it (matplotlib Agg, no screen): the class-K coefficient gamma of every
gamma group for the steps so far, the smallest active barrier value ``h_min`` below it, and the
episode's events (collision, success) marked where they happen.

Memory stays bounded: at most ``max_frames`` frames are held (plus the final one). When an
episode is longer, every second kept frame is dropped and the frame stride doubles, so the file
still covers the whole episode in real time, at a lower frame rate.

The file is written to a temporary name in the target directory and moved into place with
``os.replace``: an interrupted recording never leaves a half-written GIF behind.

``record_episodes`` writes several episodes of an evaluation as ``episode_<i>.gif`` (``asrl eval
--record``, grid and sweep cells). It replays the evaluated seeds on a rendering env rather
than rendering during the evaluation, so the numbers never depend on whether videos were asked
for; each replay is checked against the evaluated episode's length and return.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from asrl_cli import outputs
from asrl_cli.envs.contract import safe_env
from asrl_cli.evaluation.runner import Controller

VIDEOS = "videos"  # the videos' directory in an eval's OUT and in a cell's directory
VIDEO_BYTES = 8 << 20
"""Disk asked per video before a command starts: about 16 KB a frame (measured: 0.16 MB for an
11-step navigation GIF, 1.35 MB for an 86-step racing one), so about 500 frames."""
STRIP_WIDTH_PX = 320  # keeps a 480 px scene's frame width a multiple of 16 (video codecs)
FALLBACK_FPS = 10.0  # when the env tells neither its step duration nor a render_fps
_DPI = 100
_FORMATS = (".gif", ".mp4")
_EVENT_STYLE = {  # event -> (marker, colour)
    "collision": ("X", "tab:red"),
    "success": ("*", "tab:green"),
}


def ffmpeg_available() -> bool:
    """Whether imageio can write MP4 here (it needs the ``imageio-ffmpeg`` package)."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def step_seconds(env: gym.Env) -> float | None:
    """Simulated seconds covered by one ``env.step``, or None if the env does not tell.

    An asrl env describes it (`SafeEnv.describe`); another env may set
    ``env.unwrapped.step_duration_s``.

    :param env: the env (wrappers allowed).
    """
    asrl_env = safe_env(env)
    if asrl_env is not None:
        return asrl_env.describe().step_seconds
    explicit = getattr(env.unwrapped, "step_duration_s", None)
    return float(explicit) if explicit else None


def default_fps(env: gym.Env) -> float:
    """Real-time frame rate of an env: one frame per ``env.step``.

    :param env: the env (wrappers allowed).
    :return: frames per second; the env's ``metadata["render_fps"]`` (or 10) if the step
        duration is unknown.
    """
    seconds = step_seconds(env)
    if seconds:
        return 1.0 / seconds
    return float(env.metadata.get("render_fps") or FALLBACK_FPS)


def _horizon_steps(env: gym.Env) -> int | None:
    """Most steps an episode can take (for a steady strip axis), or None if unknown."""
    spec = getattr(env, "spec", None)
    if spec is not None and spec.max_episode_steps:
        return int(spec.max_episode_steps)
    asrl_env = safe_env(env)
    return None if asrl_env is None else asrl_env.describe().horizon_steps


def _gamma_names(env: gym.Env) -> list[str] | None:
    """Names of the env's gamma groups, if it declares them."""
    asrl_env = safe_env(env)
    return None if asrl_env is None else asrl_env.describe().gamma_groups


def _fit(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Crop or pad (white) an RGB image to exactly ``height x width``."""
    out = np.full((height, width, 3), 255, dtype=np.uint8)
    h, w = min(height, image.shape[0]), min(width, image.shape[1])
    out[:h, :w] = image[:h, :w, :3]
    return out


@dataclass
class Trace:
    """What the strip shows: per-step gamma and h_min, and the events so far."""

    gamma: list[np.ndarray] = field(default_factory=list)
    h_min: list[float] = field(default_factory=list)
    events: list[tuple[int, str]] = field(default_factory=list)  # (step, "collision"|"success")

    def add(self, info: dict[str, Any], gamma_fallback: np.ndarray | None) -> None:
        """Append one env step's diagnostics.

        :param info: the step's info dict (``gamma``, ``h_min``, ``collision``, ``success``).
        :param gamma_fallback: gamma to use if the info has none (the filter's last gamma).
        """
        gamma = info.get("gamma", gamma_fallback)
        self.gamma.append(np.atleast_1d(np.asarray(gamma if gamma is not None else np.nan, float)))
        h = float(info.get("h_min", np.nan))
        self.h_min.append(h if np.isfinite(h) else np.nan)
        step = len(self.gamma)
        for kind in _EVENT_STYLE:
            if info.get(kind):
                self.events.append((step, kind))


class GammaStrip:
    """The side panel, drawn on one reused Agg figure of a fixed pixel size."""

    def __init__(
        self, height_px: int, width_px: int, names: Sequence[str] | None, horizon: int | None
    ) -> None:
        """Lay the panel out once (fixed axes rectangles: no jitter between frames).

        :param height_px: strip height (the scene's height).
        :param width_px: strip width.
        :param names: gamma group names, one line each (None: ``gamma[i]``, as many as the
            first step reports).
        :param horizon: x-axis length in steps (None: grows with the episode).
        """
        self.height, self.width, self.horizon = height_px, width_px, horizon
        self.names = None if names is None else list(names)
        self.fig = Figure(figsize=(width_px / _DPI, height_px / _DPI), dpi=_DPI)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax_g = self.fig.add_axes((0.2, 0.44, 0.74, 0.46))
        self.ax_h = self.fig.add_axes((0.2, 0.09, 0.74, 0.24), sharex=self.ax_g)
        self.lines: list[Any] = []
        if self.names:
            self._add_lines(self.names)
        self.ax_g.set_ylabel("gamma", fontsize=8)
        self.ax_g.set_title("CBF class-K gamma", fontsize=9)
        (self.h_line,) = self.ax_h.plot([], [], color="0.25", lw=1.2)
        self.ax_h.axhline(0.0, color="tab:red", lw=0.8, ls="--")
        self.ax_h.set_ylabel("h_min", fontsize=8)
        self.ax_h.set_xlabel("step", fontsize=8)
        for ax in (self.ax_g, self.ax_h):
            ax.tick_params(labelsize=7)
            ax.grid(True, lw=0.3, alpha=0.5)
        self.ax_g.tick_params(labelbottom=False)
        self.status = self.fig.text(0.03, 0.975, "", va="top", fontsize=8, family="monospace")
        self._drawn_events = 0

    def _add_lines(self, names: Sequence[str]) -> None:
        self.lines = [self.ax_g.plot([], [], lw=1.6, label=name)[0] for name in names]
        self.ax_g.legend(loc="upper right", fontsize=7, framealpha=0.7)

    def draw(self, trace: Trace) -> np.ndarray:
        """The strip for the steps recorded so far.

        :param trace: gamma, h_min and events up to the current step.
        :return: (height, width, 3) uint8 image.
        """
        n = len(trace.gamma)
        steps = np.arange(1, n + 1)
        gammas = np.vstack(trace.gamma) if n else np.zeros((0, len(self.lines)))
        if not self.lines and n:
            self._add_lines([f"gamma[{i}]" for i in range(gammas.shape[1])])
        for k, line in enumerate(self.lines):
            line.set_data(steps, gammas[:, k] if k < gammas.shape[1] else np.full(n, np.nan))
        self.h_line.set_data(steps, trace.h_min)
        for step, kind in trace.events[self._drawn_events :]:
            marker, colour = _EVENT_STYLE[kind]
            for ax in (self.ax_g, self.ax_h):
                ax.axvline(step, color=colour, lw=1.2, alpha=0.8)
            y = float(np.nanmax(gammas[step - 1])) if np.isfinite(gammas[step - 1]).any() else 0
            self.ax_g.plot(step, y, marker=marker, ms=11, color=colour, zorder=5)
            self.ax_g.annotate(
                kind, (step, 0.0), xycoords=("data", "axes fraction"), xytext=(-3, 3),
                textcoords="offset points", ha="right", va="bottom", fontsize=8, color=colour,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
            )  # fmt: skip
        self._drawn_events = len(trace.events)
        span = self.horizon if self.horizon and self.horizon >= n else max(10, n)
        self.ax_g.set_xlim(0, span)
        top = float(np.nanmax(gammas)) if n and np.isfinite(gammas).any() else 1.0
        self.ax_g.set_ylim(0.0, 1.05 * max(1.0, top))
        finite_h = np.asarray(trace.h_min)[np.isfinite(trace.h_min)]
        lo, hi = (min(0.0, finite_h.min()), max(0.0, finite_h.max())) if finite_h.size else (0, 1)
        pad = 0.08 * max(hi - lo, 1e-3)
        self.ax_h.set_ylim(lo - pad, hi + pad)
        text = f"step {n:3d}"
        if n:
            text += "  gamma = " + ", ".join(f"{g:.2f}" for g in gammas[-1])
        if trace.events:
            text += "  " + trace.events[-1][1]
        self.status.set_text(text)
        self.canvas.draw()
        return _fit(np.asarray(self.canvas.buffer_rgba()), self.height, self.width)


def _scene(env: gym.Env) -> np.ndarray:
    frame = env.render()
    if frame is None:
        raise ValueError("env.render() returned None: make the env with render_mode='rgb_array'")
    return np.asarray(frame, dtype=np.uint8)


def _write_atomic(out: Path, frames: list[np.ndarray], fps: float, stride: int) -> None:
    """Write frames to a temporary file beside ``out``, then move it into place."""
    # A hidden sibling with the same suffix (imageio picks the writer by it); opened normally,
    # so the final file gets the usual umask permissions.
    with outputs.replacing(out) as tmp:
        if out.suffix == ".mp4":
            iio.imwrite(tmp, frames, plugin="FFMPEG", fps=fps / stride, macro_block_size=1)
        else:  # GIF frame durations are in milliseconds
            iio.imwrite(tmp, frames, duration=1000.0 * stride / fps, loop=0)


def record_episode(
    env: gym.Env,
    controller: Controller,
    seed: int,
    out_path: str | Path,
    *,
    fps: float | None = None,
    max_frames: int = 2000,
    options: dict | None = None,
    gamma_trace: bool = True,
) -> dict[str, Any]:
    """Run one seeded episode and write it as an animation, one frame per env step (+ reset).

    :param env: env made with ``render_mode="rgb_array"`` (wrappers allowed).
    :param controller: anything with ``reset()`` and ``act(obs)`` (see ``runner.py``).
    :param seed: the episode's reset seed.
    :param out_path: ``.gif``, or ``.mp4`` (needs imageio-ffmpeg).
    :param fps: frames per second of the file (default: real time, see :func:`default_fps`).
    :param max_frames: most frames held in memory (each is height x width x 3 bytes); longer
        episodes keep every 2nd, 4th, ... frame, and the final one.
    :param options: passed to ``env.reset``.
    :param gamma_trace: draw the gamma / h_min strip beside each frame.
    :return: summary with ``path``, ``frames``, ``steps``, ``frame_stride``, ``fps``,
        ``size_px`` (height, width), ``return``, ``cost``, ``success``, ``collision``,
        ``timeout``, ``seed``.
    :raises ValueError: unknown suffix, ``max_frames < 2`` or an env that does not render.
    :raises RuntimeError: ``.mp4`` requested but no ffmpeg writer is installed.
    """
    out = Path(out_path)
    suffix = out.suffix.lower()
    if suffix not in _FORMATS:
        raise ValueError(f"{out}: unsupported recording format {out.suffix!r} (use .gif or .mp4)")
    if suffix == ".mp4" and not ffmpeg_available():
        raise RuntimeError(
            "MP4 needs ffmpeg: install imageio-ffmpeg (pip install imageio-ffmpeg); "
            "write a .gif instead"
        )
    if max_frames < 2:
        raise ValueError(f"max_frames must be >= 2, got {max_frames}")
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("record_episode needs an env made with render_mode='rgb_array'")
    fps = float(fps) if fps else default_fps(env)
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")

    obs, _ = env.reset(seed=seed, options=options)
    controller.reset(seed)
    scene = _scene(env)
    height, width = scene.shape[:2]
    trace = Trace()
    strip = (
        GammaStrip(height, STRIP_WIDTH_PX, _gamma_names(env), _horizon_steps(env))
        if gamma_trace
        else None
    )

    def compose(scene: np.ndarray) -> np.ndarray:
        scene = _fit(scene, height, width)
        return np.concatenate([scene, strip.draw(trace)], axis=1) if strip else scene

    frames = [compose(scene)]
    stride, steps, total_r, total_c = 1, 0, 0.0, 0.0
    info: dict[str, Any] = {}
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(controller.act(obs))
        steps += 1
        total_r += float(reward)
        total_c += float(info.get("cost", 0.0))
        if strip is not None:
            trace.add(info, None)  # an asrl env's info carries the gamma (StepInfo)
        final = terminated or truncated
        if steps % stride and not final:
            continue
        if len(frames) >= max_frames and not final:
            frames, stride = frames[::2], 2 * stride  # thin out: every 2nd frame, double stride
            if steps % stride:
                continue
        frames.append(compose(_scene(env)))

    _write_atomic(out, frames, fps, stride)
    return {
        "path": str(out),
        "frames": len(frames),
        "steps": steps,
        "frame_stride": stride,
        "fps": fps,
        "size_px": tuple(int(v) for v in frames[0].shape[:2]),
        "return": total_r,
        "cost": total_c,
        "success": bool(info.get("success", False)),
        "collision": bool(info.get("collision", False)),
        "timeout": bool(truncated),
        "seed": seed,
    }


class ReplayMismatch(RuntimeError):
    """An episode replayed for its video is not the episode that was evaluated."""


def video_file(directory: str | Path, index: int) -> Path:
    """Where episode ``index`` (0-based, the ``episode`` column of episodes.csv) is stored."""
    return Path(directory) / f"episode_{index}.gif"


def record_episodes(
    env: gym.Env,
    controller: Controller,
    episodes: Sequence[tuple[int, int]],
    directory: str | Path,
    *,
    expected: Mapping[int, tuple[int, float]] | None = None,
    options: dict | None = None,
    on_video: Callable[[Path], None] | None = None,
) -> list[dict[str, Any]]:
    """Record evaluated episodes again, as ``directory/episode_<index>.gif`` each.

    :param env: env made with ``render_mode="rgb_array"`` from the evaluation's scenario.
    :param controller: the evaluation's controller, built afresh (a stochastic policy seeded as
        the evaluation's was replays the same samples when the episodes are the first ones, in
        order).
    :param episodes: ``(index, seed)`` pairs, in the order to record them.
    :param directory: where the GIFs go (created).
    :param expected: per index, the ``(length_steps, episode_return)`` of the evaluated
        episode. A replay that differs is deleted and raises: its video would show another
        episode than the one counted.
    :param options: passed to ``env.reset``, as in the evaluation.
    :param on_video: called with each written path.
    :return: each recording's summary (see :func:`record_episode`) with its ``index``.
    :raises ReplayMismatch: a replay does not match its evaluated episode.
    """
    summaries = []
    for index, seed in episodes:
        path = video_file(directory, index)
        summary = record_episode(env, controller, seed, path, options=options)
        if expected is not None and index in expected:
            steps, ret = expected[index]
            if summary["steps"] != steps or not math.isclose(
                summary["return"], ret, rel_tol=1e-9, abs_tol=1e-9
            ):
                path.unlink(missing_ok=True)
                raise ReplayMismatch(
                    f"episode {index} (seed {seed}) replayed for its video took "
                    f"{summary['steps']} steps with return {summary['return']:.9g}, the "
                    f"evaluation {steps} steps with return {ret:.9g}: not reproducible, no video"
                )
        summaries.append({**summary, "index": index})
        if on_video is not None:
            on_video(path)
    return summaries


__all__ = [
    "VIDEOS",
    "GammaStrip",
    "ReplayMismatch",
    "Trace",
    "default_fps",
    "ffmpeg_available",
    "record_episode",
    "record_episodes",
    "step_seconds",
    "video_file",
]
