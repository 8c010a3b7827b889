"""Worker processes that do not outlive their parent (trainer rollouts, grid and eval pools),
and pools that stop at once when their parent is interrupted."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor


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


def init_pool_worker(parent_pid: int | None) -> None:
    """A pool worker's start: die with the parent, and leave Ctrl-C to it (the parent stops the
    pool, see `stop_pool`; a worker that half-handled an interrupt would print a traceback
    and take the next task)."""
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel a pool's queued tasks and end its running ones at once (``shutdown(wait=True)``
    would wait for every task to finish)."""
    if hasattr(pool, "terminate_workers"):  # Python >= 3.14
        pool.terminate_workers()
        return
    # Before 3.14 there is no public way; shutdown() forgets the processes, so take them first.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=5)
