"""A vector env of worker processes that share memory: what `training.async_envs` uses.

W workers (one per core) each own N/W envs; actions and observations travel through shared
arrays, and the pipe carries only the few per-env numbers the trainer reads: reward,
termination, truncation, `info["cost"]` and `info["gamma"]`, plus the final observation of an
episode that ended. Autoreset is gymnasium's SAME_STEP, and the info layout is gymnasium's,
so `asrl_cli.rl.vec.info_values` reads both alike, and results equal SyncVectorEnv's.

Measured on this 2-vCPU VM (navigation, 4 envs): 1,500 env steps/s, the same as in-process
(1,520) and as gymnasium's AsyncVectorEnv. A pipe round trip costs 21 us, but each step's
hand-off makes the waiting vCPU halt: a worker that steps one env per message spends 0.87 ms
in env.step (0.55 ms in the parent) and 1.42 ms per round trip. Stepping in workers pays only
when workers run many steps per message, i.e. when they also run the policy (next step).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

FORWARDED = ("cost", "gamma")  # the info keys the trainer reads


def _worker(pipe, env_fns, obs_shm, act_shm, obs_shape, act_shape, first: int) -> None:
    envs = [fn() for fn in env_fns]
    obs = np.frombuffer(obs_shm, dtype=np.float32).reshape(obs_shape)
    act = np.frombuffer(act_shm, dtype=np.float32).reshape(act_shape)
    mine = range(first, first + len(envs))
    while True:
        cmd, arg = pipe.recv()
        if cmd == "step":
            out = []
            for k, i in enumerate(mine):
                o, r, term, trunc, info = envs[k].step(act[i])
                extras = {key: info[key] for key in FORWARDED if key in info}
                final = None
                if term or trunc:
                    final = np.asarray(o, dtype=np.float32)
                    o, _ = envs[k].reset()
                obs[i] = o
                out.append((float(r), bool(term), bool(trunc), extras, final))
            pipe.send(out)
        elif cmd == "reset":
            for k, i in enumerate(mine):
                o, _ = envs[k].reset(seed=None if arg is None else arg[k])
                obs[i] = o
            pipe.send(None)
        elif cmd == "close":
            for env in envs:
                env.close()
            pipe.send(None)
            return


class ProcessVectorEnv:
    """`num_envs` envs stepped by one worker process per core, with shared-memory arrays.

    :param env_fns: one zero-argument factory per env (called inside the worker).
    :param workers: worker processes (default: the CPU count, at most one per env).
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], workers: int | None = None):
        probe = env_fns[0]()
        self.single_observation_space = probe.observation_space
        self.single_action_space = probe.action_space
        probe.close()
        self.num_envs = n = len(env_fns)
        obs_dim = int(np.prod(self.single_observation_space.shape))
        act_dim = int(np.prod(self.single_action_space.shape))
        ctx = mp.get_context("fork")  # factories are closures: inherit them, do not pickle
        self._obs_shm = ctx.RawArray("f", n * obs_dim)
        self._act_shm = ctx.RawArray("f", max(n * act_dim, 1))
        self._obs = np.frombuffer(self._obs_shm, dtype=np.float32).reshape(n, obs_dim)
        self._act = np.frombuffer(self._act_shm, dtype=np.float32)[: n * act_dim].reshape(
            n, act_dim
        )
        w = max(1, min(workers or os.cpu_count() or 1, n))
        bounds = np.linspace(0, n, w + 1).astype(int)
        self._slices = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        self._pipes, self._procs = [], []
        for a, b in self._slices:
            parent, child = ctx.Pipe()
            proc = ctx.Process(
                target=_worker,
                args=(
                    child,
                    list(env_fns[a:b]),
                    self._obs_shm,
                    self._act_shm,
                    (n, obs_dim),
                    (n, act_dim),
                    a,
                ),
                daemon=True,
            )
            proc.start()
            child.close()
            self._pipes.append(parent)
            self._procs.append(proc)

    def reset(self, *, seed: Sequence[int] | int | None = None, options=None):
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else seed
        for pipe, (a, b) in zip(self._pipes, self._slices, strict=True):
            pipe.send(("reset", None if seeds is None else list(seeds[a:b])))
        for pipe in self._pipes:
            pipe.recv()
        return self._obs.copy(), {}

    def step(self, actions: np.ndarray):
        self._act[:] = np.asarray(actions, dtype=np.float32).reshape(self._act.shape)
        for pipe in self._pipes:
            pipe.send(("step", None))
        results = [r for pipe in self._pipes for r in pipe.recv()]
        n = self.num_envs
        reward = np.array([r[0] for r in results])
        terminated = np.array([r[1] for r in results])
        truncated = np.array([r[2] for r in results])
        ended = terminated | truncated
        info: dict = {}
        for key in FORWARDED:
            present = np.array([key in r[3] for r in results])
            if present.any():
                sample = next(r[3][key] for r in results if key in r[3])
                values = np.zeros((n, *np.shape(sample)))
                for i, r in enumerate(results):
                    if key in r[3]:
                        values[i] = r[3][key]
                info[key], info[f"_{key}"] = values, present
        if ended.any():
            finals = np.empty(n, dtype=object)
            for i, r in enumerate(results):
                finals[i] = r[4]
            info["final_obs"], info["_final_obs"] = finals, ended
            # The ended step's own values: the same arrays, masked to the ended envs.
            info["final_info"] = {k: v for k, v in info.items() if not k.startswith("final")}
            info["_final_info"] = ended
        return self._obs.copy(), reward, terminated, truncated, info

    def close(self) -> None:
        for pipe in self._pipes:
            try:
                pipe.send(("close", None))
                pipe.recv()
            except (BrokenPipeError, EOFError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
