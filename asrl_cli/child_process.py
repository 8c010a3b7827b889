"""Worker processes that do not outlive their parent (trainer rollouts, grid and eval pools)."""

from __future__ import annotations

import ctypes
import os
import signal
import sys


def die_with_parent(parent_pid: int | None) -> None:
    """Linux: SIGTERM this process when its parent dies, so a `kill` (or `kill -9`) of the
    parent leaves no orphan burning CPU on work nobody will collect. Call it first thing in
    a child, with the parent's pid taken before the child started (None where the parent is
    not that process, e.g. a forkserver: then a parent that died before this call is missed)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no prctl
        return
    if parent_pid is not None and os.getppid() != parent_pid:  # died before prctl took effect
        os._exit(1)
