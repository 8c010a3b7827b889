"""Worker processes that do not outlive their parent (trainer rollouts, grid and eval pools)."""

from __future__ import annotations

import ctypes
import os
import signal
import sys


def die_with_parent(parent_pid: int) -> None:
    """Linux: SIGTERM this process when its parent dies, so a `kill` (or `kill -9`) of the
    parent leaves no orphan burning CPU on work nobody will collect. Call it first thing in
    a child, with the parent's pid taken before the child started."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no prctl
        return
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
