"""The worker-process vector env gives exactly what gymnasium's SyncVectorEnv gives."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import asrl_cli
from asrl_cli.rl.vec import final_observations, info_values
from asrl_cli.rl.workers import ProcessVectorEnv


def _fns(n):
    return [lambda: asrl_cli.make("navigation", **{"world.timeout_steps": 24}) for _ in range(n)]


def test_process_vector_env_matches_sync():
    n = 3
    sync = gym.vector.SyncVectorEnv(_fns(n), autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    proc = ProcessVectorEnv(_fns(n), workers=2)
    try:
        a, _ = sync.reset(seed=[1, 2, 3])
        b, _ = proc.reset(seed=[1, 2, 3])
        np.testing.assert_array_equal(a, b)
        ended = 0
        for t in range(40):
            act = np.full((n, 1), np.sin(t), dtype=np.float32)
            ra = sync.step(act)
            rb = proc.step(act)
            for x, y in zip(ra[:4], rb[:4], strict=True):
                np.testing.assert_array_equal(x, y)
            for key, shape in (("cost", ()), ("gamma", (1,))):
                np.testing.assert_array_equal(
                    info_values(ra[4], key, n, shape)[0], info_values(rb[4], key, n, shape)[0]
                )
            ia, fa = final_observations(ra[4], n)
            ib, fb = final_observations(rb[4], n)
            np.testing.assert_array_equal(ia, ib)
            for x, y in zip(fa, fb, strict=True):
                np.testing.assert_array_equal(x, y)
            ended += len(ia)
        assert ended >= 3  # episodes ended (timeouts after 8 decisions) and were reset
    finally:
        sync.close()
        proc.close()
