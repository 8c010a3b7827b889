"""`asrl eval --workers N`: the episodes of one evaluation split over worker processes.

Each episode has its own seed and the env resets everything per episode (the safety filter
starts on a fresh osqp workspace), so an episode's record does not depend on which process
runs it or what ran before (tests/test_history_independence.py): chunks are run in separate
processes and put back in episode order, and the result equals a single-process run byte for
byte (tested). The chunks run as spawned processes or, with `--backend ray`, as Ray tasks."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

from asrl_cli.child_process import init_pool_worker, stop_pool
from asrl_cli.evaluation.backends import Backend
from asrl_cli.evaluation.runner import EpisodeRecord, run_episodes


@dataclass(frozen=True)
class EvalJob:
    """Everything a worker needs to rebuild the env and controller (picklable)."""

    scenario: str
    overrides: tuple[str, ...]
    gamma: float | None
    od_cbf: float | None
    policy: str | None
    stochastic: bool
    nominal: str | None
    options: dict | None


def _run_chunk(job: EvalJob, seeds: list[int], first: int) -> list[EpisodeRecord]:
    from pathlib import Path

    from asrl_cli.evaluation.controllers import setup_controller

    _, env, controller, _ = setup_controller(
        job.scenario,
        list(job.overrides),
        job.gamma,
        job.od_cbf,
        Path(job.policy) if job.policy else None,
        job.stochastic,
        job.nominal,
    )
    try:
        records = run_episodes(env, controller, seeds, job.options)
    finally:
        env.close()
    return [replace(r, episode=first + k) for k, r in enumerate(records)]


def run_parallel(
    job: EvalJob,
    seeds: list[int],
    workers: int,
    on_done=None,
    backend: Backend | str = Backend.local,
) -> list[EpisodeRecord]:
    """Run the episodes in `workers` contiguous chunks, in episode order.

    :param backend: "local": a process per chunk; "ray": a Ray task per chunk (see
        `backends.py`), the same function on the same chunks, hence the same records.
    :param on_done: called with the number of episodes of each finished chunk.
    """
    n = len(seeds)
    bounds = [round(i * n / workers) for i in range(workers + 1)]
    chunks = [(seeds[a:b], a) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
    if Backend(backend) is Backend.ray:
        return _run_ray(job, chunks, workers, on_done)
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding torch/casadi
    pool = ProcessPoolExecutor(
        max_workers=len(chunks),
        mp_context=ctx,
        initializer=init_pool_worker,  # a killed eval leaves no worker behind
        initargs=(os.getpid(),),
    )
    try:
        futures = [pool.submit(_run_chunk, job, part, first) for part, first in chunks]
        records: list[EpisodeRecord] = []
        for future in futures:
            part = future.result()
            records.extend(part)
            if on_done is not None:
                on_done(len(part))
    except BaseException:  # Ctrl-C above all: end the workers now, not after their chunks
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    return records


def _run_ray(job: EvalJob, chunks, workers: int, on_done) -> list[EpisodeRecord]:
    from asrl_cli.evaluation.backends import run_tasks

    parts: list[list[EpisodeRecord]] = [[] for _ in chunks]

    def done(index: int, part: list[EpisodeRecord] | None, error: BaseException | None) -> None:
        if error is not None:
            raise error  # cancels the other chunks
        parts[index] = part
        if on_done is not None:
            on_done(len(part))

    run_tasks(_run_chunk, [(job, part, first) for part, first in chunks], workers, done)
    return [record for part in parts for record in part]
