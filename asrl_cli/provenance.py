"""What software made a result: asrl's version, the git commit of the checkout it ran from
(and whether that tree had uncommitted changes), and the versions of the libraries that decide
the numbers.

``provenance()`` is the one record of it: every policy card (``card["versions"]``), every
``summary.json`` (``"versions"``) and every row of a grid's ``results.csv`` or a sweep's
``sweep.csv`` (``provenance_columns``) carries it. A result made from an installed wheel has no
commit (``git_commit`` and ``git_dirty`` are None); a checkout that git cannot read (no git,
not a repository) likewise.
"""

from __future__ import annotations

import functools
import importlib.metadata
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

# The libraries whose versions decide the numbers: module name -> distribution name.
LIBRARIES = {
    "torch": "torch",
    "numpy": "numpy",
    "casadi": "casadi",
    "osqp": "osqp",
    "gymnasium": "gymnasium",
}
KEYS = ("asrl", "git_commit", "git_dirty", "python", *LIBRARIES)
GIT_TIMEOUT_S = 5.0


def _library_version(module: str, distribution: str) -> str:
    """The imported module's own version if it is loaded (what computed the numbers), else the
    installed distribution's (importing torch just to read its version would cost seconds)."""
    loaded = sys.modules.get(module)
    version = getattr(loaded, "__version__", None) if loaded is not None else None
    if version is not None:
        return str(version)  # torch's is a TorchVersion (a str subclass): plain str for cards
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _git(root: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(root), *args],
            capture_output=True,
            text=True,
            timeout=GIT_TIMEOUT_S,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def _checkout() -> tuple[str | None, bool | None]:
    """(commit, dirty) of the git checkout whose top level holds this package, else
    (None, None). A wheel installed into a virtualenv that lives inside some repository is not
    that repository's code, hence the top-level test."""
    root = Path(__file__).resolve().parents[1]
    top = _git(root, "rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != root:
        return None, None
    commit = _git(root, "rev-parse", "HEAD")
    if not commit:
        return None, None
    # Untracked files (run directories, outputs) do not change the code that ran.
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return commit, None if status is None else bool(status)


@functools.cache
def _record() -> tuple[tuple[str, Any], ...]:
    from asrl_cli import __version__

    commit, dirty = _checkout()
    items: list[tuple[str, Any]] = [
        ("asrl", __version__),
        ("git_commit", commit),
        ("git_dirty", dirty),
        ("python", platform.python_version()),
    ]
    items += [(module, _library_version(module, dist)) for module, dist in LIBRARIES.items()]
    return tuple(items)


def provenance() -> dict[str, Any]:
    """``{"asrl", "git_commit", "git_dirty", "python", "torch", "numpy", "casadi", "osqp",
    "gymnasium"}`` of this process: strings, with ``git_commit`` a str or None and ``git_dirty``
    a bool or None (plain types, so a policy file stays loadable with ``weights_only=True``).
    Computed once per process."""
    return dict(_record())


def provenance_columns(record: dict[str, Any] | None) -> dict[str, Any]:
    """A provenance record as flat CSV columns (``asrl_version``, ``git_commit``,
    ``git_dirty``, ``python_version``, ``torch_version``, ...); every column is present, empty
    (None) where the record is missing or lacks the key (results made before asrl recorded
    it)."""
    record = record or {}
    columns = {}
    for key in KEYS:
        name = key if key.startswith("git_") else f"{key}_version"
        columns[name] = record.get(key)
    return columns


def describe(record: dict[str, Any] | None) -> str:
    """A provenance record in one line, for cards: ``asrl 0.1.0 (git 1a2b3c4d5e6f, dirty),
    python 3.11.7, torch ..., ...``; keys the record lacks are left out."""
    record = record or {}
    head = f"asrl {record.get('asrl', 'unknown')}"
    commit = record.get("git_commit")
    if commit:
        state = {True: ", dirty", False: ""}.get(record.get("git_dirty"), ", state unknown")
        head += f" (git {str(commit)[:12]}{state})"
    else:
        head += " (no git commit recorded)"
    parts = [f"{key} {record[key]}" for key in ("python", *LIBRARIES) if record.get(key)]
    return ", ".join([head, *parts])


_record()  # at import, i.e. when a command starts: the code as it was loaded, not as it is later
