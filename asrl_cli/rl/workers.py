"""Rollout workers: ``training.rollout_workers = W`` processes that each collect a share of
every rollout.

Worker ``w`` (spawned, ``torch.set_num_threads(1)``) owns envs ``a..b-1`` of the
``num_envs`` (``share_bounds``); per update it receives a CPU copy of the actor-critic (a
``RolloutPolicy``: the weights as numpy arrays) and a copy of the trainer's observation
normaliser. One message pair per update and worker:

* trainer -> worker: ``("collect", update, policy, normaliser, reward-scaler share)``;
* the worker runs ``EnvRunner.collect`` (the same loop as the in-process path) for
  ``steps_per_env`` steps of each of its envs, writing straight into its columns of a
  ``RolloutBuffer`` laid over shared memory;
* worker -> trainer: ``("done", ShareResult)`` (episode statistics, the normaliser's delta
  statistics, timings) or ``("error", traceback text)``.

The trainer then merges the results in worker order and runs GAE and the update on the shared
buffer, while the workers wait. ``asrl_cli/rl/rollout.py`` documents the normaliser rule and
the action noise (seeded from ``(seed, worker, update)``): a run is reproducible for a given
``(seed, W)``, and ``W = 1`` gives the same bytes as ``rollout_workers = 0``.

Why whole rollouts: the earlier ``async_envs`` stepped envs in workers one step per message,
and on this 2-vCPU VM every per-step hand-off made the waiting vCPU halt (navigation, 4 envs:
1,500 env steps/s, the same as in-process; a worker that steps one env per message spent
0.87 ms in env.step against 0.55 ms in the parent, and 1.42 ms per round trip). A worker that
runs thousands of steps per message keeps its vCPU busy: with 2 workers, navigation trains at
2,378 env steps/s (1,471 in-process) and racing_2opp at 943 (533), measured with
``benchmarks/bench_train_scenario.py`` (table in ``asrl_cli/rl/README.md``).

Failures: a worker's exception reaches the trainer as ``RolloutWorkerError`` carrying the
worker's traceback; every worker is then terminated (the checkpoints on disk are those of the
last completed update). Workers ignore SIGINT (Ctrl-C is the trainer's to handle: it
terminates them) and, on Linux, receive SIGTERM if the trainer process dies.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import signal
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from asrl_cli.child_process import die_with_parent
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.model import ActorCritic, RolloutPolicy
from asrl_cli.rl.normalize import ObsNormalizer, RewardScaler
from asrl_cli.rl.rollout import (
    EnvRunner,
    RolloutBuffer,
    RolloutStats,
    ShareResult,
    check_spaces,
    merge_shares,
    rollout_generator,
    share_bounds,
)

_CLOSE_TIMEOUT_S = 10.0


class RolloutWorkerError(RuntimeError):
    """A rollout worker failed; the message holds its traceback."""


def resolve_workers(requested: int | str, num_envs: int) -> int:
    """Worker processes for ``training.rollout_workers``: 0 = in-process; ``"auto"`` =
    ``min(num_envs, os.cpu_count())``; N = N (the config refuses N > ``num_envs``)."""
    if requested == "auto":
        return max(1, min(num_envs, os.cpu_count() or 1))
    if int(requested) > num_envs:
        raise ValueError(f"rollout_workers={requested} exceeds num_envs={num_envs}")
    return int(requested)


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread while a worker starts. The worker inherits the blocked mask
    through fork and exec and ignores SIGINT before unblocking it, so a Ctrl-C never reaches its
    start-up code. Only this thread is blocked: a Ctrl-C still reaches the trainer (through
    another thread, or when the block ends), it is never lost as with SIG_IGN."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class WorkerPool:
    """``W`` spawned worker processes with one pipe each, the part every kind of worker
    shares: start-up (SIGINT blocked, the parent's death followed), messages in worker order,
    failures as ``RolloutWorkerError`` with the worker's traceback, close and terminate.

    A worker runs ``serve(conn, index, parent_pid, build, *args)``: ``build(*args)`` returns a
    ``WorkerServer`` whose ``ready`` payload the pool collects at start; every later message but
    ``("close",)`` goes to its ``handle``, whose return value is sent back as ``("done", ...)``.

    :param build: module-level factory of the worker's server (runs in the worker).
    :param args: ``build``'s arguments per worker.
    :param bounds: each worker's env range ``[a, b)`` (for messages).
    """

    def __init__(
        self, build: Callable[..., Any], args: Sequence[tuple], bounds: Sequence[tuple[int, int]]
    ) -> None:
        self.bounds = list(bounds)
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        ctx = mp.get_context("spawn")
        try:
            for w, worker_args in enumerate(args):
                parent, child = ctx.Pipe()
                proc = ctx.Process(
                    target=serve,
                    args=(child, w, os.getpid(), build, *worker_args),
                    name=f"asrl-rollout-{w}",
                    daemon=True,
                )
                # Registered before it starts: a Ctrl-C handled in the middle of start()
                # must still find it in terminate().
                self._conns.append(parent)
                self._procs.append(proc)
                with _sigint_blocked():  # the worker inherits the mask (see _sigint_blocked)
                    proc.start()
                child.close()
            self.ready: list[Any] = self.gather("ready")
        except BaseException:
            self.terminate()
            raise

    def send(self, w: int, message: tuple) -> None:
        """Send to worker ``w``; a worker that died since its last reply raises."""
        try:
            self._conns[w].send(message)
        except OSError:  # BrokenPipeError
            a, b = self.bounds[w]
            self._procs[w].join(timeout=1.0)
            raise RolloutWorkerError(
                f"rollout worker {w} (envs {a}..{b - 1}) died between updates "
                f"(exit code {self._procs[w].exitcode})"
            ) from None

    def gather(self, kind: str) -> list[Any]:
        """Every worker's reply, in worker order; the first failure raises."""
        replies: list[Any] = [None] * len(self._conns)
        pending = {conn: w for w, conn in enumerate(self._conns)}
        while pending:
            for conn in wait(list(pending)):
                w = pending.pop(conn)  # type: ignore[call-overload]
                a, b = self.bounds[w]
                try:
                    got, payload = conn.recv()  # type: ignore[union-attr]
                except (EOFError, OSError):
                    self._procs[w].join(timeout=1.0)
                    raise RolloutWorkerError(
                        f"rollout worker {w} (envs {a}..{b - 1}) died without a message "
                        f"(exit code {self._procs[w].exitcode})"
                    ) from None
                if got == "error":
                    raise RolloutWorkerError(
                        f"rollout worker {w} (envs {a}..{b - 1}) failed:\n{payload}"
                    )
                if got != kind:  # pragma: no cover - protocol bug
                    raise RolloutWorkerError(f"rollout worker {w}: expected {kind!r}, got {got!r}")
                replies[w] = payload
        return replies

    def close(self) -> None:
        """Ask every worker to close its envs and exit; terminate those that do not."""
        for conn in self._conns:
            try:
                conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
        for conn, proc in zip(self._conns, self._procs, strict=True):
            try:
                if conn.poll(_CLOSE_TIMEOUT_S):
                    conn.recv()
            except (EOFError, OSError):
                pass
            proc.join(timeout=_CLOSE_TIMEOUT_S)
        self.terminate()

    def terminate(self) -> None:
        """Stop every worker now (SIGTERM, then SIGKILL) and release the pipes."""
        for proc in self._procs:
            if proc.is_alive():
                proc.terminate()
        for proc in self._procs:
            if proc.pid is None:  # interrupted before it started
                continue
            proc.join(timeout=5.0)
            if proc.is_alive():  # pragma: no cover - ignored SIGTERM
                proc.kill()
                proc.join(timeout=5.0)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []


class WorkerServer(Protocol):
    """What ``serve`` runs in a worker: the ``ready`` payload, one reply per message, close."""

    ready: Any

    def handle(self, message: tuple) -> Any: ...

    def close(self) -> None: ...


def serve(
    conn: Connection, index: int, parent_pid: int, build: Callable[..., WorkerServer], *args: Any
) -> None:
    """A worker process's main: build the server, then answer messages until ``close``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by the trainer
    die_with_parent(parent_pid)
    torch.set_num_threads(1)
    server: WorkerServer | None = None
    try:
        server = build(index, *args)
        conn.send(("ready", server.ready))
        while True:
            try:
                message = conn.recv()
            except EOFError:  # the trainer is gone
                return
            if message[0] == "close":
                server.close()
                server = None
                conn.send(("closed", None))
                return
            conn.send(("done", server.handle(message)))
    except Exception:
        try:
            conn.send(("error", traceback.format_exc()))
        except (BrokenPipeError, EOFError, OSError):
            pass
    finally:
        if server is not None:
            try:
                server.close()
            except Exception:  # already failing; the trainer reports the first error
                pass


@dataclass(frozen=True)
class EnvShare:
    """What a worker needs to build its envs: the trainer's ``make_env`` (picklable), its env
    range ``[a, b)`` and their first reset seeds, the run's config and the spaces every env
    must have."""

    make_env: Callable[[int], gym.Env]
    bounds: tuple[int, int]
    seeds: list[int]
    config: dict[str, Any]
    spaces: tuple[gym.Space, gym.Space]

    def build(self) -> tuple[TrainConfig, list[gym.Env]]:
        """In the worker: the run's config and the share's checked, frame-stacked envs."""
        from asrl_cli.rl.algorithms.base import training_env  # it imports this module

        cfg = TrainConfig.from_dict(self.config)
        a, b = self.bounds
        envs = [training_env(self.make_env, cfg, i) for i in range(a, b)]
        for k, env in enumerate(envs):
            check_spaces(env, a + k, self.spaces)
        return cfg, envs


def env_shares(
    make_env: Callable[[int], gym.Env],
    config: TrainConfig,
    workers: int,
    seeds: Sequence[int],
    spaces: tuple[gym.Space, gym.Space],
) -> list[EnvShare]:
    """The ``workers`` near-equal shares of the run's envs (``share_bounds``)."""
    n = config.num_envs
    try:
        pickle.dumps(make_env)
    except Exception as err:
        raise TypeError(
            f"training.rollout_workers needs a picklable make_env (a module-level function "
            f"or an object like asrl_cli.rl.session.ScenarioEnvs), got {make_env!r}: {err}"
        ) from None
    if not 1 <= workers <= n:
        raise ValueError(f"rollout workers must be in 1..num_envs={n}, got {workers}")
    return [
        EnvShare(make_env, (a, b), [int(s) for s in seeds[a:b]], config.to_dict(), tuple(spaces))
        for a, b in share_bounds(n, workers)
    ]


class _RolloutServer:
    """A rollout worker: its share's envs, serving ``collect`` into the shared buffer."""

    def __init__(
        self,
        index: int,
        share: EnvShare,
        dims: tuple[int, int, int, int, int],
        gamma_slice: slice,
        shared: Any,
    ) -> None:
        self.index = index
        self.cfg, envs = share.build()
        a, b = share.bounds
        self.runner = EnvRunner(envs, share.seeds, gamma_slice, first=a)
        flat = np.frombuffer(shared, dtype=np.float32)
        self.buf = RolloutBuffer.from_flat(flat, *dims).columns(a, b)
        self.ready = None

    def handle(self, message: tuple) -> ShareResult:
        _, update, policy, normalizer, reward_scaler = message
        rng = rollout_generator(self.cfg.seed, self.index, update)
        return self.runner.collect(policy, self.buf, normalizer, reward_scaler, rng)

    def close(self) -> None:
        self.runner.close()


class RolloutWorkers:
    """``W`` worker processes that together fill one ``RolloutBuffer`` (in shared memory) per
    update; the same interface as ``asrl_cli.rl.rollout.LocalRollout``.

    :param make_env: the trainer's ``make_env`` (must be picklable: a module-level function
        or an object such as ``asrl_cli.rl.session.ScenarioEnvs``); called in the workers.
    :param config: the run's config (frame stack, network, steps per env, seed).
    :param workers: number of processes (1..num_envs).
    :param seeds: first reset seed of every env.
    :param heads: ordered action heads.
    :param obs_dim: stacked observation size.
    :param act_dim: action size.
    :param gamma_slice: gamma head in the action vector.
    :param spaces: ``(observation_space, action_space)`` every env must have.
    """

    def __init__(
        self,
        make_env: Callable[[int], gym.Env],
        config: TrainConfig,
        workers: int,
        seeds: Sequence[int],
        heads: dict[str, int],
        obs_dim: int,
        act_dim: int,
        gamma_slice: slice,
        spaces: tuple[gym.Space, gym.Space],
    ) -> None:
        n = config.num_envs
        shares = env_shares(make_env, config, workers, seeds, spaces)
        self.seed = config.seed
        self.bounds = [share.bounds for share in shares]
        dims = (config.steps_per_env, n, obs_dim, act_dim, gamma_slice.stop - gamma_slice.start)
        self._shared = mp.get_context("spawn").RawArray("f", RolloutBuffer.size(*dims))
        self.buffer = RolloutBuffer.from_flat(np.frombuffer(self._shared, dtype=np.float32), *dims)
        args = [(share, dims, gamma_slice, self._shared) for share in shares]
        self.pool = WorkerPool(_RolloutServer, args, self.bounds)

    def collect(
        self,
        agent: ActorCritic,
        normalizer: ObsNormalizer,
        reward_scaler: RewardScaler | None,
        update: int,
    ) -> RolloutStats:
        """One rollout into ``self.buffer``; merges the statistics into the trainer's."""
        start = time.perf_counter()
        policy = RolloutPolicy(agent)
        try:
            for w, (a, b) in enumerate(self.bounds):
                share = None if reward_scaler is None else reward_scaler.share(a, b)
                self.pool.send(w, ("collect", update, policy, normalizer, share))
            results: list[ShareResult] = self.pool.gather("done")
        except BaseException:
            self.terminate()
            raise
        stats = merge_shares(results, self.bounds, self.buffer, normalizer, reward_scaler)
        stats.rollout_s = time.perf_counter() - start
        return stats

    def close(self) -> None:
        self.pool.close()

    def terminate(self) -> None:
        self.pool.terminate()


__all__ = [
    "RolloutWorkerError",
    "RolloutWorkers",
    "WorkerPool",
    "WorkerServer",
    "EnvShare",
    "env_shares",
    "resolve_workers",
    "serve",
]
