"""Running statistics for observation normalisation and (optional) reward scaling.

The trainer owns both; no env wrapper normalises anything, so nothing can be normalised twice
(the authors' racing runs scaled rewards once in the env and again in the trainer, reference
notes 8.12). The observation statistics are frozen for evaluation and saved in every policy
file; the reward scaler only shapes the learning signal (logged returns are always raw).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


class RunningMeanStd:
    """Mean and variance of a stream of vectors, merged batch by batch (Chan et al. parallel
    form of Welford's algorithm), in float64.

    The sufficient statistics are ``(count, mean, var)`` (``var * count`` is Welford's M2);
    ``merge`` combines two streams, so statistics gathered in several processes can be joined.
    With ``track_delta()`` every later ``update`` is also merged into ``delta``, the
    statistics of the new samples alone (what a rollout worker sends back).

    :param shape: shape of one sample.
    :param epsilon: initial pseudo-count (keeps the first variance finite).
    """

    def __init__(self, shape: tuple[int, ...] = (), epsilon: float = 1e-4) -> None:
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = float(epsilon)
        self.delta: RunningMeanStd | None = None

    def update(self, batch: np.ndarray) -> None:
        """Merge a batch of samples, shape (B, *shape)."""
        batch = np.asarray(batch, dtype=np.float64)
        b_count = batch.shape[0]
        if b_count == 0:
            return
        b_mean, b_var = batch.mean(axis=0), batch.var(axis=0)
        self.merge(b_count, b_mean, b_var)
        if self.delta is not None:
            self.delta.merge(b_count, b_mean, b_var)

    def merge(self, b_count: float, b_mean: np.ndarray, b_var: np.ndarray) -> None:
        """Merge the statistics ``(count, mean, var)`` of another stream into this one."""
        if b_count == 0:
            return
        delta = b_mean - self.mean
        total = self.count + b_count
        m2 = self.var * self.count + b_var * b_count + delta**2 * (self.count * b_count / total)
        # np.asarray: with shape () numpy would hand back scalars instead of 0-d arrays
        self.mean = np.asarray(self.mean + delta * (b_count / total), dtype=np.float64)
        self.var = np.asarray(m2 / total, dtype=np.float64)
        self.count = float(total)

    def moments(self) -> tuple[float, np.ndarray, np.ndarray]:
        """``(count, mean, var)``, copies (picklable, for another process)."""
        return self.count, self.mean.copy(), self.var.copy()

    def set_moments(self, moments: tuple[float, np.ndarray, np.ndarray]) -> None:
        """Replace the statistics with ``moments()`` output."""
        count, mean, var = moments
        self.count = float(count)
        self.mean = np.array(mean, dtype=np.float64).reshape(self.mean.shape)
        self.var = np.array(var, dtype=np.float64).reshape(self.var.shape)

    def track_delta(self) -> None:
        """Start collecting the statistics of the samples merged from now on in ``delta``."""
        self.delta = RunningMeanStd(self.mean.shape, epsilon=0.0)

    def state_dict(self) -> dict[str, Any]:
        """Tensors only (float64), as stored in checkpoints."""
        return {
            "mean": torch.from_numpy(self.mean.copy()),
            "var": torch.from_numpy(self.var.copy()),
            "count": torch.tensor(self.count, dtype=torch.float64),
        }

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """Restore from ``state_dict`` output."""
        mean = np.array(torch.as_tensor(data["mean"], dtype=torch.float64).numpy())
        var = np.array(torch.as_tensor(data["var"], dtype=torch.float64).numpy())
        if mean.shape != self.mean.shape or var.shape != self.var.shape:
            raise ValueError(
                f"normaliser shape mismatch: stored {mean.shape}, expected {self.mean.shape}"
            )
        self.mean, self.var = mean, var
        self.count = float(torch.as_tensor(data["count"]).item())


class ObsNormalizer:
    """``clip((obs - mean) / sqrt(var + eps), -clip, clip)`` with running statistics.

    :param obs_dim: size of the (frame-stacked) observation vector.
    :param clip: symmetric clip of the normalised observation.
    :param eps: added to the variance.
    :param raw_tail: the last ``raw_tail`` features pass through unnormalised (PPO-Saute's
        budget, which OmniSafe appends after its observation normaliser).
    :param frozen: identity map that never learns statistics (the off-policy baselines,
        whose observations OmniSafe does not normalise).
    """

    def __init__(
        self,
        obs_dim: int,
        clip: float = 10.0,
        eps: float = 1e-8,
        raw_tail: int = 0,
        frozen: bool = False,
    ) -> None:
        self.rms = RunningMeanStd((obs_dim,))
        self.clip = float(clip)
        self.eps = float(eps)
        self.raw_tail = int(raw_tail)
        self.frozen = bool(frozen)

    def __call__(self, obs: np.ndarray, update: bool = False) -> np.ndarray:
        """Normalise a batch (B, obs_dim) to float32; ``update=True`` first merges it into the
        statistics (training rollouts only; evaluation and inference keep them frozen)."""
        if self.frozen:
            return np.asarray(obs, dtype=np.float32)
        obs = np.asarray(obs, dtype=np.float64)
        if update:
            self.rms.update(obs.reshape(-1, self.rms.mean.shape[0]))
        out = (obs - self.rms.mean) / np.sqrt(self.rms.var + self.eps)
        out = np.clip(out, -self.clip, self.clip).astype(np.float32)
        if self.raw_tail:
            out[..., -self.raw_tail :] = obs[..., -self.raw_tail :]
        return out

    def state_dict(self) -> dict[str, Any]:
        """``{"mean", "var", "count"}`` float64 tensors plus the clip/eps used (and, when
        set, ``raw_tail`` / ``frozen``)."""
        out: dict[str, Any] = {**self.rms.state_dict(), "clip": self.clip, "eps": self.eps}
        if self.raw_tail:
            out["raw_tail"] = self.raw_tail
        if self.frozen:
            out["frozen"] = True
        return out

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """Restore from ``state_dict`` output."""
        self.rms.load_state_dict(data)
        self.clip = float(data.get("clip", self.clip))
        self.eps = float(data.get("eps", self.eps))
        self.raw_tail = int(data.get("raw_tail", self.raw_tail))
        self.frozen = bool(data.get("frozen", self.frozen))


class StepNormalizer:
    """OmniSafe's running ``Normalizer`` for per-step rewards or costs (its RewardNormalize /
    CostNormalize wrappers): each vector-env step's values are merged into the statistics,
    then returned as ``clip((x - mean) / max(std, 0.01), -clip, clip)`` with the unbiased std;
    the very first sample is returned as it is.

    :param clip: symmetric clip (OmniSafe's wrappers: 5).
    """

    def __init__(self, clip: float = 5.0) -> None:
        self.clip = float(clip)
        self.count = 0
        self.mean = 0.0
        self.sumsq = 0.0

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """Merge one step's values (N,) and return them normalised (float64)."""
        x = np.asarray(values, dtype=np.float64).reshape(-1)
        n = x.shape[0]
        if n == 0:
            return x
        batch_mean = float(x.mean())
        batch_sumsq = float(((x - batch_mean) ** 2).sum())
        if self.count == 0:
            self.mean, self.sumsq, self.count = batch_mean, batch_sumsq, n
        else:
            total = self.count + n
            delta = batch_mean - self.mean
            self.mean += delta * n / total
            self.sumsq += batch_sumsq + delta**2 * self.count * n / total
            self.count = total
        if self.count <= 1:
            return x
        std = max(float(np.sqrt(self.sumsq / (self.count - 1))), 1e-2)
        return np.clip((x - self.mean) / std, -self.clip, self.clip)

    def normalize_rows(self, rows: np.ndarray) -> np.ndarray:
        """A rollout ``(T, N)`` normalised step by step, in time order (what the wrapper would
        have returned during the rollout: the values do not influence the actions)."""
        rows = np.asarray(rows, dtype=np.float64)
        return np.stack([self(row) for row in rows]) if rows.shape[0] else rows.copy()

    def state_dict(self) -> dict[str, Any]:
        return {"count": self.count, "mean": self.mean, "sumsq": self.sumsq, "clip": self.clip}

    def load_state_dict(self, data: dict[str, Any]) -> None:
        self.count, self.mean = int(data["count"]), float(data["mean"])
        self.sumsq, self.clip = float(data["sumsq"]), float(data["clip"])


class RewardScaler:
    """Divide rewards by the running std of the discounted return (per env, reset at episode
    end), as in gymnasium's ``NormalizeReward``; used only if ``reward_scaling`` is on.

    :param num_envs: number of parallel envs.
    :param gamma: discount of the tracked return.
    :param eps: added to the variance.
    """

    def __init__(self, num_envs: int, gamma: float, eps: float = 1e-8) -> None:
        self.rms = RunningMeanStd(())
        self.returns = np.zeros(num_envs, dtype=np.float64)
        self.gamma = float(gamma)
        self.eps = float(eps)

    def __call__(self, rewards: np.ndarray, ended: np.ndarray) -> np.ndarray:
        """Scale one step of rewards (N,); ``ended`` (N,) marks episodes that just ended."""
        self.returns = self.returns * self.gamma + rewards
        self.rms.update(self.returns)
        scaled = rewards / np.sqrt(self.rms.var + self.eps)
        self.returns[ended] = 0.0
        return scaled

    def share(self, a: int, b: int) -> RewardScaler:
        """A copy for envs ``a..b-1`` only (a rollout share): same statistics, their returns."""
        out = RewardScaler(b - a, self.gamma, self.eps)
        out.rms.set_moments(self.rms.moments())
        out.returns = self.returns[a:b].copy()
        return out

    def state_dict(self) -> dict[str, Any]:
        """Statistics and per-env discounted returns as float64 tensors."""
        return {**self.rms.state_dict(), "returns": torch.from_numpy(self.returns.copy())}

    def load_state_dict(self, data: dict[str, Any]) -> None:
        """Restore from ``state_dict`` output (per-env returns restart at 0 if N changed)."""
        self.rms.load_state_dict(data)
        returns = torch.as_tensor(data["returns"], dtype=torch.float64).numpy()
        if returns.shape == self.returns.shape:
            self.returns = returns.copy()
