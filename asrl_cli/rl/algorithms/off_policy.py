"""The off-policy Lagrangian baselines' shared machinery (DDPG-Lag, TD3-Lag), as OmniSafe runs
them (``../shared/baselines-notes.md`` 2.2):

* **collection**: every vector-env step (``update_iters`` gradient steps after each, the replay
  ratio of OmniSafe) acts with the deterministic actor plus Gaussian noise, clipped to [-1, 1];
  until ``start_learning_steps`` the actions are uniform and nothing is learned. With
  ``chunk_steps = K`` the actor stays frozen for K steps of every env and their gradient steps
  follow (K = 1 is OmniSafe's loop); ``training.rollout_workers = W`` steps the envs in W
  processes, one message per chunk (``asrl_cli/rl/off_policy_collect.py``). An "update" of the
  training loop is one epoch of ``steps_per_epoch`` env steps.
* **replay**: ``ReplayBuffer``, a ring per env; a transition's next observation is the next
  row's (the reset observation after an episode ended, which only a termination masks), except
  for truncations, whose final observation is kept aside: truncations bootstrap, terminations do
  not. Costs are standardised before they are stored (OmniSafe's CostNormalize) unless
  ``cost_normalize`` is off.
* **critics**: every Q network (the reward critic or TD3's two, and the cost critic) has the
  same shape, so they run as one batched MLP (``QEnsemble``: one ``baddbmm`` per layer for all
  of them), with one Adam over the stacked weights (the same as one Adam per critic: Adam is
  per parameter) and the gradient norm clipped per critic group, as OmniSafe clips each
  critic's optimiser.
* **actor loss**: ``(-Q_R(s, pi(s)) + lambda Q_C(s, pi(s))) / (1 + lambda)``; actor and target
  networks (Polyak ``polyak``) every ``policy_delay`` critic steps.
* **lambda**: OmniSafe's Lagrange rule (Adam on ``-lambda (J_C - d)``, clamped at 0) after the
  gradient steps of every vector-env step, once ``warmup_epochs + 1`` epochs have passed
  (OmniSafe's ``epoch > warmup_epochs`` with epochs from 0); J_C is the
  violation probability of the last ``cost_window`` training episodes.

Resume: the networks, optimisers, lambda and normaliser are saved in resume.pt; the replay
buffer (1M transitions are hundreds of MB) lives in ``checkpoints/replay/`` as memory-mapped
``.npy`` files, and resume.pt holds its counters. A resumed run samples what it had collected:
it differs from an uninterrupted one only by the envs' fresh episodes (as on-policy runs do)
and, once the ring has wrapped, by the one epoch of rows that the killed run may have written
over (see ``ReplayBuffer``).
A run trained in memory (no run directory) or whose replay files are gone resumes with an
empty buffer and learns again once it holds one batch.
"""

from __future__ import annotations

import copy
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from asrl_cli import outputs
from asrl_cli.rl.algorithms.base import Iteration, TrainContext, training_env
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.multipliers import CostWindow, GradientLagrangian
from asrl_cli.rl.normalize import ObsNormalizer, StepNormalizer
from asrl_cli.rl.off_policy_collect import LocalSteps, StepCollector, StepWorkers
from asrl_cli.rl.rollout import RolloutStats, check_spaces

_ACT = {"relu": nn.ReLU, "tanh": nn.Tanh}


# ============================================================================================
# networks
# ============================================================================================
class DeterministicActor(nn.Module):
    """OmniSafe's MLPActor: obs -> hidden -> tanh action in [-1, 1]; torch's default init.

    :param obs_dim: observation size.
    :param act_dim: action size.
    :param hidden: hidden widths.
    :param activation: ``relu`` or ``tanh``.
    :param noise: std of the exploration noise of ``sample``.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        activation: str = "relu",
        noise: float = 0.1,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), _ACT[activation]()]
            width = h
        layers += [nn.Linear(width, act_dim), nn.Tanh()]
        self.net = nn.Sequential(*layers)
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.noise = float(noise)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action (B, A)."""
        return self.net(obs)

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """The exploration action: ``clip(pi(s) + N(0, noise), -1, 1)``."""
        action = self.net(obs)
        eps = torch.randn(action.shape, dtype=action.dtype, generator=generator)
        return (action + self.noise * eps).clamp(-1.0, 1.0)


class QEnsemble(nn.Module):
    """``members`` Q networks ``[obs, act] -> hidden -> 1`` of one shape, evaluated together:
    weights stacked as (M, in, out), one batched matmul per layer. Initialised per member as
    ``nn.Linear`` is (uniform in +-1/sqrt(fan_in)), OmniSafe's kaiming_uniform mode.

    :param in_dim: obs_dim + act_dim.
    :param hidden: hidden widths.
    :param members: number of Q networks.
    :param activation: ``relu`` or ``tanh``.
    """

    def __init__(self, in_dim: int, hidden: tuple[int, ...], members: int, activation: str):
        super().__init__()
        sizes = [in_dim, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(members, fan_in, fan_out).uniform_(-bound, bound)
            b = torch.empty(members, 1, fan_out).uniform_(-bound, bound)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        self.members = int(members)
        self.tanh = activation == "tanh"

    def forward(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        members: list[int] | None = None,
        detach: bool = False,
    ) -> torch.Tensor:
        """Q values (M, B); ``obs`` (B, O) or (M, B, O), ``act`` (B, A) or (M, B, A).

        :param members: evaluate only these members (default all).
        :param detach: use the weights without recording gradients for them (the actor's loss
            differentiates through the critics only with respect to the action).
        """
        count = self.members if members is None else len(members)
        if obs.dim() == 2:
            obs = obs.unsqueeze(0).expand(count, -1, -1)
        if act.dim() == 2:
            act = act.unsqueeze(0).expand(count, -1, -1)
        x = torch.cat([obs, act], dim=-1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if members is not None:
                w, b = w[members], b[members]
            if detach:
                w, b = w.detach(), b.detach()
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.tanh(x) if self.tanh else torch.relu(x)
        return x.squeeze(-1)

    def member_grad_norms(self) -> torch.Tensor:
        """Squared gradient norm of each member (M,)."""
        total = torch.zeros(self.members)
        for p in [*self.weights, *self.biases]:
            if p.grad is not None:
                total += p.grad.pow(2).flatten(1).sum(1)
        return total


# ============================================================================================
# replay
# ============================================================================================
class ReplayBuffer:
    """A ring of transitions per env: ``rows = capacity // num_envs`` rows of ``num_envs``.

    Row ``r`` holds the observation a transition started from, its action, reward, cost and
    flags; its next observation is row ``r + 1``'s, which the next transition starts from (so
    it is stored once). The newest row always holds the current observations and is not
    sampled. Truncated transitions keep their own final observation aside (``finals``).

    With a ``directory`` the arrays are ``.npy`` files mapped into memory (the OS writes them
    back, so they outlive a ``kill -9``), and ``state`` (a ``state_dict()`` saved with the
    run's other state) reopens them: a resumed run samples the transitions it had collected.
    A killed run may have written up to ``unsaved_rows`` rows past the saved ``row`` before it
    died; their truncation finals died with it, and the last of them mixes a new observation
    with an old action. So the reopened ring leaves those rows (and the oldest transitions they
    overwrote) out of sampling until the resumed run writes them again: once the ring has
    wrapped, that is the one difference from an uninterrupted run besides the envs' fresh
    episodes.

    :param capacity: transitions in total.
    :param num_envs: envs stepped together.
    :param obs_dim: observation size.
    :param act_dim: action size.
    :param directory: where the arrays live; None: in memory.
    :param state: a saved ``state_dict()`` to reopen (needs ``directory``).
    :param unsaved_rows: how many rows a run can write between two saved states (the vector
        steps of an update).
    """

    _FIELDS: ClassVar[dict[str, tuple[str, type]]] = {
        # name: (shape after (rows, num_envs), dtype)
        "obs": ("obs", np.float32),
        "act": ("act", np.float32),
        "reward": ("", np.float32),
        "cost": ("", np.float32),
        "done": ("", np.float32),  # terminated (not truncated): no bootstrap
        "truncated": ("", np.bool_),
    }

    def __init__(
        self,
        capacity: int,
        num_envs: int,
        obs_dim: int,
        act_dim: int,
        directory: Path | None = None,
        state: dict[str, Any] | None = None,
        unsaved_rows: int = 0,
    ) -> None:
        self.rows = max(2, capacity // num_envs)
        self.num_envs = num_envs
        self.directory = directory
        tail = {"obs": (obs_dim,), "act": (act_dim,), "": ()}
        self._arrays: dict[str, np.ndarray] = {}
        reopened = state is not None and directory is not None and self._reopen(tail)
        if not reopened:
            self._create(tail)
        self.obs = torch.from_numpy(self._arrays["obs"])
        self.act = torch.from_numpy(self._arrays["act"])
        self.reward = torch.from_numpy(self._arrays["reward"])
        self.cost = torch.from_numpy(self._arrays["cost"])
        self.done = torch.from_numpy(self._arrays["done"])
        self.truncated = torch.from_numpy(self._arrays["truncated"])
        self.finals: dict[int, torch.Tensor] = {}  # row * n + env -> final obs of a truncation
        self.row = 0
        self.size = 0  # complete transitions
        self.restored = False
        if reopened:
            assert state is not None
            self._restore_counters(state, unsaved_rows)

    # --- storage ----------------------------------------------------------------------------
    def _shape(self, tail: dict[str, tuple[int, ...]], name: str) -> tuple[int, ...]:
        return (self.rows, self.num_envs, *tail[self._FIELDS[name][0]])

    def _create(self, tail: dict[str, tuple[int, ...]]) -> None:
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
        for name, (_, dtype) in self._FIELDS.items():
            shape = self._shape(tail, name)
            if self.directory is None:
                self._arrays[name] = np.zeros(shape, dtype)
            else:
                path = self.directory / f"{name}.npy"
                self._arrays[name] = np.lib.format.open_memmap(path, "w+", dtype, shape)
                _reserve(path)

    def _reopen(self, tail: dict[str, tuple[int, ...]]) -> bool:
        """Map the saved files again; False (and nothing mapped) if any is missing or differs
        from this buffer's shape and dtype."""
        assert self.directory is not None
        arrays = {}
        for name, (_, dtype) in self._FIELDS.items():
            path = self.directory / f"{name}.npy"
            try:  # .npy of plain dtypes only: an object array is refused, nothing is unpickled
                array = np.lib.format.open_memmap(path, "r+")
            except (OSError, ValueError):
                return False
            if array.shape != self._shape(tail, name) or array.dtype != np.dtype(dtype):
                return False
            arrays[name] = array
        self._arrays = arrays
        return True

    def _restore_counters(self, state: dict[str, Any], unsaved_rows: int) -> None:
        self.row, self.size = int(state["row"]), int(state["size"])
        keys, values = state["final_keys"], state["final_values"]
        self.finals = {int(k): v.clone() for k, v in zip(keys.tolist(), values, strict=True)}
        # rows row+1 .. row+unsaved_rows may hold what the killed run wrote after this state:
        # sample only the rows before them (they are written again before they count)
        n = self.num_envs
        self.size = max(0, min(self.size, self.rows - 1 - unsaved_rows))
        for r in range(self.row + 1, self.row + 1 + min(unsaved_rows, self.rows - 1)):
            for k in range(n):
                self.finals.pop((r % self.rows) * n + k, None)
        # the pending row's observations are about to be replaced by the resumed envs' fresh
        # episodes; the transitions that led to them keep them as their final observation
        if self.size > 0:
            prev = (self.row - 1) % self.rows
            for k in range(n):
                if not self.done[prev, k] and not self.truncated[prev, k]:
                    self.finals[prev * n + k] = self.obs[self.row, k].clone()
                    self.truncated[prev, k] = True
        self.restored = True

    def state_dict(self) -> dict[str, Any]:
        """The counters and truncation finals (the arrays stay in their files, flushed here);
        empty for an in-memory buffer, whose content a resume cannot get back."""
        if self.directory is None:
            return {}
        for array in self._arrays.values():
            array.flush()  # type: ignore[attr-defined]
        keys = sorted(self.finals)
        obs_dim = self.obs.shape[-1]
        values = torch.stack([self.finals[k] for k in keys]) if keys else torch.zeros(0, obs_dim)
        return {  # the ring's shape is the files' own, checked when they are reopened
            "row": self.row,
            "size": self.size,
            "final_keys": torch.tensor(keys, dtype=torch.int64),
            "final_values": values,
        }

    def start(self, obs: np.ndarray) -> None:
        """The first observations (after reset), or the current ones after a resume."""
        self.obs[self.row] = torch.as_tensor(obs)

    def add(
        self,
        act: np.ndarray,
        reward: np.ndarray,
        cost: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        next_obs: np.ndarray,
        finals: dict[int, np.ndarray],
    ) -> None:
        """One vector-env step from the current row; ``next_obs`` are the observations the
        next step starts from (reset ones where an episode ended), ``finals`` the final
        observations of the truncated envs."""
        r, n = self.row, self.num_envs
        self.act[r] = torch.as_tensor(act)
        self.reward[r] = torch.as_tensor(reward, dtype=torch.float32)
        self.cost[r] = torch.as_tensor(cost, dtype=torch.float32)
        term = torch.as_tensor(terminated, dtype=torch.bool)
        trunc = torch.as_tensor(truncated, dtype=torch.bool) & ~term
        self.done[r] = term.float()
        self.truncated[r] = trunc
        for k in range(n):
            self.finals.pop(r * n + k, None)
        for k, final in finals.items():
            self.finals[r * n + k] = torch.as_tensor(final)
        self.row = (r + 1) % self.rows
        self.obs[self.row] = torch.as_tensor(next_obs)
        for k in range(n):  # the pending row's old transition is gone with its observation
            self.finals.pop(self.row * n + k, None)
        self.size = min(self.size + 1, self.rows - 1)

    def __len__(self) -> int:
        return self.size * self.num_envs

    def sample(self, batch: int, generator: torch.Generator | None = None):
        """``(obs, act, reward, cost, done, next_obs)`` of ``batch`` uniform transitions."""
        k = torch.randint(self.size, (batch,), generator=generator)
        env = torch.randint(self.num_envs, (batch,), generator=generator)
        row = (self.row - 1 - k) % self.rows
        nxt = (row + 1) % self.rows
        next_obs = self.obs[nxt, env]
        cut = self.truncated[row, env]
        if bool(cut.any()):
            for i in torch.nonzero(cut).flatten().tolist():
                next_obs[i] = self.finals[int(row[i]) * self.num_envs + int(env[i])]
        return (
            self.obs[row, env],
            self.act[row, env],
            self.reward[row, env],
            self.cost[row, env],
            self.done[row, env],
            next_obs,
        )


def _reserve(path: Path) -> None:
    """Allocate a mapped file's blocks now: a full disk then fails here with a message,
    not later as a SIGBUS when the ring first writes a page."""
    if not hasattr(os, "posix_fallocate"):  # macOS: stays sparse
        return
    try:
        with open(path, "r+b") as f:
            os.posix_fallocate(f.fileno(), 0, os.fstat(f.fileno()).st_size)
    except OSError as exc:
        if outputs.is_no_space(exc):
            raise outputs.no_space(path, exc) from exc
        raise


# ============================================================================================
# the algorithm (collection: asrl_cli/rl/off_policy_collect.py)
# ============================================================================================
class OffPolicyLagrangian:
    """DDPG-Lag / TD3-Lag (see the module docstring); subclasses set the number of reward
    critics and the reward target."""

    name: ClassVar[str] = ""
    reward_critics: ClassVar[int] = 1

    def __init__(self, config: TrainConfig, context: TrainContext) -> None:
        if context.action_heads.get("gamma", 0):
            raise ValueError(
                f"{self.name} trains without the safety layer, but this scenario's filter has a "
                f"gamma head ({context.action_heads['gamma']} dims, adaptive gamma): train it on "
                "a scenario with agents.ego.safety.filter: false (e.g. navigation_e2e_nofilter)"
            )
        self.config, self.context = config, context
        algo = config.algorithm
        obs_dim, act_dim = context.obs_dim, context.act_dim
        self.actor = self.build_network(config, obs_dim, context.action_heads)
        self.critics = QEnsemble(
            obs_dim + act_dim, algo.critic_hidden, self.reward_critics + 1, algo.activation
        )
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(
            self.actor.parameters(), lr=algo.actor_lr, foreach=True
        )
        self.critic_optimizer = torch.optim.Adam(
            self.critics.parameters(), lr=algo.critic_lr, foreach=True
        )
        self.normalizer = self.make_normalizer(config, obs_dim)
        self.lagrange = GradientLagrangian(config.cost_limit, algo.lagrange_init, algo.lambda_lr)
        self.window = CostWindow(algo.cost_window)
        self.cost_norm = StepNormalizer() if algo.cost_normalize else None
        self.buffer: ReplayBuffer | None = None  # built by start(), after a resume's state
        self._replay_state: dict[str, Any] | None = None
        self.gradient_steps = 0  # OmniSafe's update_count (policy delay)
        self.collector: LocalSteps | StepWorkers | None = None

    # --- construction shared with LoadedPolicy ---------------------------------------------
    @classmethod
    def build_network(
        cls, config: TrainConfig, obs_dim: int, action_heads: dict[str, int]
    ) -> nn.Module:
        algo = config.algorithm
        act_dim = sum(action_heads.values())
        return DeterministicActor(
            obs_dim, act_dim, algo.actor_hidden, algo.activation, algo.exploration_noise
        )

    @classmethod
    def make_normalizer(cls, config: TrainConfig, obs_dim: int) -> ObsNormalizer:
        return ObsNormalizer(obs_dim, frozen=True)  # OmniSafe: obs_normalize false

    @classmethod
    def wrap_env(cls, env: gym.Env, config: TrainConfig, training: bool) -> gym.Env:
        return env

    # --- the loop's calls -------------------------------------------------------------------
    def start(self, seeds: list[int]) -> None:
        cfg, ctx = self.config, self.context
        spaces = (ctx.observation_space, ctx.action_space)
        # "auto" collects here: with OmniSafe's chunk of one step a message per vector step
        # would cost more than the env steps it moves (off_policy_collect)
        workers = 0 if cfg.rollout_workers == "auto" else int(cfg.rollout_workers)
        if workers == 0:
            envs = [training_env(ctx.make_env, cfg, i) for i in range(cfg.num_envs)]
            for i, env in enumerate(envs):
                check_spaces(env, i, spaces)
            noise = cfg.algorithm.exploration_noise
            self.collector = LocalSteps(StepCollector(envs, seeds), cfg.seed, noise, ctx.act_dim)
        else:
            self.collector = StepWorkers(
                ctx.make_env, cfg, workers, seeds, self.actor, ctx.act_dim, spaces
            )
        directory = None if ctx.state_dir is None else ctx.state_dir / "replay"
        self.buffer = ReplayBuffer(
            cfg.algorithm.buffer_size,
            cfg.num_envs,
            ctx.obs_dim,
            ctx.act_dim,
            directory=directory,
            state=self._replay_state,
            unsaved_rows=cfg.algorithm.env_steps_per_update(cfg.num_envs),
        )
        if self._replay_state and not self.buffer.restored:
            warnings.warn(
                f"{directory}: the replay files are missing or do not match the saved run; "
                "the resumed run starts with an empty buffer",
                stacklevel=2,
            )
        self.buffer.start(self.collector.obs)

    def iterate(self, update: int) -> Iteration:
        assert self.collector is not None and self.buffer is not None, "start() first"
        cfg, algo = self.config, self.config.algorithm
        n = cfg.num_envs
        per_env = cfg.steps_per_env
        stats = RolloutStats()
        t_start = time.perf_counter()
        learn_s = 0.0
        sums = {"loss_q": 0.0, "loss_qc": 0.0, "q_mean": 0.0, "qc_mean": 0.0, "loss_pi": 0.0}
        critic_steps = actor_steps = 0
        first_step = (update - 1) * cfg.batch_size  # env steps before this epoch
        warm = update - 1 > algo.warmup_epochs  # OmniSafe: 0-based epoch > warmup_epochs
        env_s = 0.0
        for chunk_start in range(0, per_env, algo.chunk_steps):
            # 1. collect chunk_steps vector steps with the actor frozen
            # (OmniSafe's step counter for the warm-up test: env steps before each one)
            samples = [
                first_step + t * n for t in range(chunk_start, chunk_start + algo.chunk_steps)
            ]
            chunk = self.collector.collect(
                self.actor, update, [step <= algo.start_learning_steps for step in samples]
            )
            for t in range(algo.chunk_steps):
                cost = chunk.cost[t]
                stored_cost = cost if self.cost_norm is None else self.cost_norm(cost)
                self.buffer.add(
                    chunk.actions[t], chunk.reward[t], stored_cost, chunk.terminated[t],
                    chunk.truncated[t], chunk.next_obs[t], chunk.finals[t],
                )  # fmt: skip
            for t, _, ep_return, ep_cost, length in chunk.episodes:
                stats.episode_returns.append(ep_return)
                stats.episode_costs.append(ep_cost)
                stats.episode_lengths.append(length)
                stats.episode_end_steps.append((chunk_start + t + 1) * n)
                self.window.extend([ep_cost])
            env_s += chunk.env_s
            # 2. their gradient steps, and lambda after each sample once warm
            t_learn = time.perf_counter()
            for step in samples:
                if step <= algo.start_learning_steps or len(self.buffer) < algo.batch_size:
                    continue
                for _ in range(algo.update_iters):
                    out = self.gradient_step()
                    critic_steps += 1
                    for key in ("loss_q", "loss_qc", "q_mean", "qc_mean"):
                        sums[key] += out[key]
                    if "loss_pi" in out:
                        sums["loss_pi"] += out["loss_pi"]
                        actor_steps += 1
                if warm:
                    self.lagrange.update(self.window.value())
            learn_s += time.perf_counter() - t_learn
        stats.rollout_s = time.perf_counter() - t_start - learn_s
        stats.env_s = env_s
        j_c = self.window.value()
        row = {
            "lambda": self.lagrange.lam,
            "cost_window": math.nan if j_c is None else j_c,
            "loss_pi": sums["loss_pi"] / actor_steps if actor_steps else math.nan,
            "gradient_steps": float(critic_steps),
            **{
                k: (sums[k] / critic_steps if critic_steps else math.nan)
                for k in ("loss_q", "loss_qc", "q_mean", "qc_mean")
            },
        }
        return Iteration(stats, row, learn_s)

    # --- one gradient step --------------------------------------------------------------------
    def next_values(self, next_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Q_R', Q_C')`` of the next observations (B,) each, from the target critics: the
        subclass's rule (which action, and how the reward critics combine)."""
        raise NotImplementedError

    def gradient_step(self) -> dict[str, float]:
        algo = self.config.algorithm
        assert self.buffer is not None, "start() first"
        obs, act, reward, cost, done, next_obs = self.buffer.sample(algo.batch_size)
        m = self.reward_critics
        with torch.no_grad():
            q_r_next, q_c_next = self.next_values(next_obs)
            y_r = reward + algo.gamma * (1.0 - done) * q_r_next
            y_c = cost + algo.gamma * (1.0 - done) * q_c_next
        q = self.critics(obs, act)  # (M, B): reward critics, then the cost critic
        loss_q = sum(nn.functional.mse_loss(q[i], y_r) for i in range(m))
        loss_qc = nn.functional.mse_loss(q[m], y_c)
        self.critic_optimizer.zero_grad(set_to_none=True)
        (loss_q + loss_qc).backward()
        self._clip_critic_groups(algo.max_grad_norm)
        self.critic_optimizer.step()
        self.gradient_steps += 1
        out = {
            "loss_q": float(loss_q.detach()),
            "loss_qc": float(loss_qc.detach()),
            "q_mean": float(q[0].detach().mean()),
            "qc_mean": float(q[m].detach().mean()),
        }
        if self.gradient_steps % self.policy_delay() == 0:
            out["loss_pi"] = self.actor_step(obs)
            self.polyak()
        return out

    def policy_delay(self) -> int:
        return 1

    def actor_step(self, obs: torch.Tensor) -> float:
        algo = self.config.algorithm
        m = self.reward_critics
        lam = self.lagrange.lam
        action = self.actor(obs)
        q = self.critics(obs, action, members=[0, m], detach=True)  # Q_R (first), Q_C
        loss = (-q[0] + lam * q[1]).mean() / (1.0 + lam)
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), algo.max_grad_norm, foreach=True)
        self.actor_optimizer.step()
        return float(loss.detach())

    def _clip_critic_groups(self, max_norm: float) -> None:
        """clip_grad_norm_ of the reward critics together and of the cost critic alone."""
        m = self.reward_critics
        sq = self.critics.member_grad_norms()
        norms = torch.stack([sq[:m].sum().sqrt(), sq[m:].sum().sqrt()])
        coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
        if bool((coef < 1.0).any()):
            scale = torch.cat([coef[0].repeat(m), coef[1:]])
            for p in [*self.critics.weights, *self.critics.biases]:
                p.grad.mul_(scale.view(-1, *([1] * (p.dim() - 1))))

    def polyak(self) -> None:
        tau = self.config.algorithm.polyak
        with torch.no_grad():
            for target, online in (
                (self.target_actor, self.actor),
                (self.target_critics, self.critics),
            ):
                torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)

    # --- what the loop saves ------------------------------------------------------------------
    def acting_model(self) -> nn.Module:
        return self.actor

    @property
    def multiplier(self) -> float:
        return self.lagrange.lam

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critics": self.critics.state_dict(),
            "target_actor": self.target_actor.state_dict(),
            "target_critics": self.target_critics.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "lagrange": self.lagrange.state_dict(),
            "cost_window": self.window.state_dict(),
            "cost_norm": None if self.cost_norm is None else self.cost_norm.state_dict(),
            "gradient_steps": self.gradient_steps,
            "obs_normalizer": self.normalizer.state_dict(),
            "replay": {} if self.buffer is None else self.buffer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critics.load_state_dict(state["critics"])
        self.target_actor.load_state_dict(state["target_actor"])
        self.target_critics.load_state_dict(state["target_critics"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.lagrange.load_state_dict(state["lagrange"])
        self.window.load_state_dict(state["cost_window"])
        if self.cost_norm is not None:
            self.cost_norm.load_state_dict(state["cost_norm"])
        self.gradient_steps = int(state["gradient_steps"])
        self._replay_state = state.get("replay") or None  # start() reopens the files

    def close(self) -> None:
        if self.collector is not None:
            self.collector.close()
            self.collector = None


__all__ = ["DeterministicActor", "OffPolicyLagrangian", "QEnsemble", "ReplayBuffer"]
