"""Circuits laid out as in the public track repositories: which files make up each one.

Understands the layouts of f1tenth/f1tenth_racetracks (``<T>/<T>_centerline.csv`` with an
optional ``<T>/<T>_raceline.csv``) and TUMFTM/racetrack-database (``tracks/<T>.csv`` with an
optional ``racelines/<T>.csv``), anywhere below a folder. Nothing here reads the data: tests,
benchmarks and scripts pass the files to :func:`~asrl_cli.worlds.track_io.import_centerline`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

TUM_RACING_SCALE = 0.2


@dataclass(frozen=True)
class Circuit:
    """One circuit: its centerline file and, if the repository has one, its raceline."""

    name: str
    layout: str  # "f1tenth" (1:10 scale, <T>_centerline.csv) or "tum" (full scale, tracks/)
    centerline: Path
    raceline: Path | None

    @property
    def racing_scale(self) -> float:
        """The scale at which F1TENTH cars race it: F1TENTH circuits as they are; full-scale
        TUM ones at 0.2, where their narrowest width (~2 m) is that of the F1TENTH circuits
        (2.2 m). At 0.1, the cars' scale, a 12 m track is 1.2 m wide and the walls' margins
        leave no room."""
        return 1.0 if self.layout == "f1tenth" else TUM_RACING_SCALE

    @property
    def label(self) -> str:
        """A unique, readable id: the folder it came from and its name."""
        return f"{self.centerline.parent.parent.name}/{self.name}"


def find_circuits(folder: str | Path) -> list[Circuit]:
    """Every circuit below ``folder``, sorted by label.

    :param folder: a checkout (or copy) of one or more track repositories.
    """
    root = Path(folder)
    found: list[Circuit] = []
    for centerline in sorted(root.rglob("*_centerline.csv")):
        name = centerline.name.removesuffix("_centerline.csv")
        raceline = centerline.with_name(f"{name}_raceline.csv")
        found.append(Circuit(name, "f1tenth", centerline, raceline if raceline.is_file() else None))
    for centerline in sorted(root.rglob("tracks/*.csv")):
        raceline = centerline.parent.parent / "racelines" / centerline.name
        found.append(
            Circuit(centerline.stem, "tum", centerline, raceline if raceline.is_file() else None)
        )
    return sorted(found, key=lambda c: c.label)


__all__ = ["Circuit", "find_circuits"]
