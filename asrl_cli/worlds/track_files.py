"""Where a scenario's track comes from: a file next to the scenario or a shipped track by
name, read by extension (authored YAML or a CSV centerline), and its raceline, built once per
process and setting."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

from asrl_cli.scenario.limits import MAX_TRACK_CHOICES
from asrl_cli.scenario.registry import shipped_dir
from asrl_cli.worlds import track_io
from asrl_cli.worlds.raceline import Raceline, raceline_for
from asrl_cli.worlds.track import Track, TrackError


def read_track(path: str | Path, **kwargs: Any) -> Track:
    """Load a track: ``.yaml``/``.yml`` authored format or ``.csv`` centerline.

    :param path: track file.
    :param kwargs: passed to the loader (:func:`asrl_cli.worlds.track_io.load_track_yaml`
        or :func:`asrl_cli.worlds.track_io.import_centerline`).
    :raises TrackError: unknown extension or invalid content.
    """
    suffix = Path(path).suffix.lower()
    if suffix in (".yaml", ".yml"):
        return track_io.load_track_yaml(path, **kwargs)
    if suffix == ".csv":
        return track_io.import_centerline(path, **kwargs)
    raise TrackError(f"{path}: unknown track file type {suffix!r} (expected .yaml or .csv)")


@lru_cache(maxsize=MAX_TRACK_CHOICES + 8)  # every track of a choice stays loaded
def load_track(path: str, margin_m: float, v_max: float, a_lat: float) -> tuple[Track, Raceline]:
    """Track and its raceline (the track file's own, else the minimum-curvature one), built
    once per process and setting."""
    track = read_track(path)
    raceline = raceline_for(track, margin_m, v_max=v_max, a_lat_max=a_lat)
    return track, raceline


def resolve_track(name: str, base_dir: Path) -> Path | None:
    """A path relative to the scenario, or a shipped track by file name or stem."""
    for candidate in (base_dir / name, Path(name)):
        if candidate.is_file():
            return candidate.resolve()
    folder = shipped_dir("tracks")
    for candidate in (folder / Path(name).name, folder / f"{Path(name).name}.yaml"):
        if candidate.is_file():
            return candidate
    return None


def shipped_tracks() -> list[str]:
    return sorted(p.stem for p in shipped_dir("tracks").glob("*.yaml"))
