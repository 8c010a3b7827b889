"""The ASRL trainer: PPO with a reward and a cost critic and a PID-Lagrangian multiplier.

One training update, top to bottom (``train`` below):

1. **Rollout** (``asrl_cli/rl/rollout.py``): ``steps_per_env`` steps of ``num_envs`` envs with
   one batched forward pass per step into a preallocated ``(T, N, ...)`` ``RolloutBuffer``.
   Per step: reward, ``info["cost"]`` (0/1), terminated / truncated, and on truncation the
   critics' values of the final observation (so time limits bootstrap from the ended
   episode). In this process, or split over ``rollout_workers`` processes
   (``asrl_cli/rl/workers.py``) that each collect their share of the envs.
2. **PID-Lagrangian step** (``PIDLagrangian.update``): lambda from the per-episode violation
   probability J_C of the episodes that ended in this rollout (unchanged if none ended).
3. **ASRL update** (``asrl_update``): reward and cost GAE from the two critics, advantage
   normalisation, then ``epochs x minibatches`` of gradient steps on::

       L_R   = E[min(r A_R, clip(r, 1-eps, 1+eps) A_R)]       reward surrogate (pessimistic)
       L_C   = E[max(r A_C, clip(r, 1-eps, 1+eps) A_C)]       cost surrogate (pessimistic)
       loss  = -(L_R - lambda L_C) [/ (1 + lambda)] - ent_coef H
               + vf_coef (L_V(V_R) + L_V(V_C))                 clipped value losses

   The paper writes L_C with ``min`` like L_R; for a cost that is the *optimistic* bound (the
   authors' crpo did this, reference notes 8.11); ``max`` keeps the clipped objective a lower
   bound of the Lagrangian ``J_R - lambda J_C``.
4. **Evaluation** every ``eval_every_updates`` updates (and after the last one) on a separate
   env: mean action, frozen normaliser, fixed seeds; ``best.pt`` keeps the best evaluation.
5. **Logging and checkpoints**: a ``progress.csv`` row, TensorBoard scalars, ``last.pt`` and
   ``resume.pt`` (atomic), every update.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import random
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from asrl_cli.rl.checkpoint import (
    atomic_write_text,
    capture_rng_state,
    load_policy_file,
    load_resume,
    make_card,
    restore_rng_state,
    save_policy,
    save_resume,
    scenario_record,
)
from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.frame_stack import FrameStack
from asrl_cli.rl.gae import compute_gae
from asrl_cli.rl.model import ActorCritic
from asrl_cli.rl.normalize import ObsNormalizer, RewardScaler
from asrl_cli.rl.pid_lagrangian import PIDLagrangian
from asrl_cli.rl.rollout import LocalRollout, RolloutBuffer, RolloutStats, env_seeds
from asrl_cli.rl.workers import RolloutWorkers, resolve_workers

EVAL_ENV_INDEX = -1
"""``make_env`` is called with 0..num_envs-1 for the training envs and with this for the
evaluation env."""

EVAL_SEED_OFFSET = 10_000_000
"""Evaluation episode j is reset with seed ``config.seed + EVAL_SEED_OFFSET + j`` (the same
seeds at every evaluation, disjoint from the training seeds)."""

PROGRESS_COLUMNS = (
    "update",
    "steps",
    "wall_s",
    "sps",
    "return_mean",
    "cost_mean",
    "episode_length_mean",
    "lambda",
    "gamma_mean",
    "gamma_std",
    "pid_p",
    "pid_i",
    "pid_d",
    "loss_pi",
    "loss_v",
    "loss_vc",
    "entropy",
    "approx_kl",
    "clipfrac",
    "eval_return",
    "eval_cost",
    "episodes",
    "rollout_s",
    "env_s",
    "update_s",
)
"""Columns of ``progress.csv``. ``cost_mean`` / ``eval_cost`` are per-episode violation
probabilities (fraction of episodes with any cost), the quantity the limit applies to;
``episodes`` is how many episodes ended in the rollout; ``env_s`` is the time spent inside
``env.step`` / ``env.reset`` during the rollout (with rollout workers: the slowest worker's;
``rollout_s`` includes inference and, with workers, the messages), ``update_s`` the time of
the gradient steps."""

# config fields that may change when resuming (runtime knobs and the budget)
_RESUMABLE_CHANGES = frozenset(
    {
        "total_steps",
        "torch_threads",
        "rollout_workers",
        "eval_every_updates",
        "eval_episodes",
        "extra",
    }
)


# ============================================================================================
# the ASRL update
# ============================================================================================
def _value_loss(
    pred: torch.Tensor, old: torch.Tensor, target: torch.Tensor, clip: float, clip_value: bool
) -> torch.Tensor:
    """0.5 * E[(V - target)^2], with PPO value clipping around the rollout values."""
    unclipped = (pred - target) ** 2
    if not clip_value:
        return 0.5 * unclipped.mean()
    clipped = (old + (pred - old).clamp(-clip, clip) - target) ** 2
    return 0.5 * torch.max(unclipped, clipped).mean()


def asrl_update(
    agent: ActorCritic,
    optimizer: torch.optim.Optimizer,
    buf: RolloutBuffer,
    lam: float,
    config: TrainConfig,
) -> dict[str, float]:
    """One ASRL policy/critic update on a full rollout, for a fixed multiplier ``lam``.

    :param agent: the actor-critic (updated in place).
    :param optimizer: its Adam optimiser (learning rate already annealed).
    :param buf: the rollout.
    :param lam: Lagrange multiplier lambda_k for this update.
    :param config: hyperparameters.
    :return: mean losses and diagnostics over all minibatches.
    """
    cfg = config
    num_steps, num_envs = buf.rewards.shape

    # --- 1. advantages and targets of both critics (T, N) ---
    adv_r, ret_r = compute_gae(
        buf.rewards,
        buf.values,
        buf.next_values,
        buf.terminated,
        buf.truncated,
        buf.final_values,
        cfg.gamma,
        cfg.gae_lambda,
    )
    adv_c, ret_c = compute_gae(
        buf.costs,
        buf.cost_values,
        buf.next_cost_values,
        buf.terminated,
        buf.truncated,
        buf.final_cost_values,
        cfg.gamma,
        cfg.gae_lambda,
    )

    # --- 2. flatten (T, N, ...) -> (B, ...) ---
    b = num_steps * num_envs
    b_obs = buf.obs.reshape(b, -1)  # (B, obs_dim)
    b_actions = buf.actions.reshape(b, -1)  # (B, A)
    b_log_probs = buf.log_probs.reshape(b)
    b_values, b_cost_values = buf.values.reshape(b), buf.cost_values.reshape(b)
    b_ret_r, b_ret_c = ret_r.reshape(b), ret_c.reshape(b)
    b_adv_r, b_adv_c = adv_r.reshape(b), adv_c.reshape(b)

    # --- 3. advantage normalisation over the whole batch (not per minibatch: with sparse
    # costs a minibatch may hold no cost at all and its std would blow up the rest) ---
    if cfg.norm_adv:
        b_adv_r = (b_adv_r - b_adv_r.mean()) / (b_adv_r.std() + 1e-8)
    if cfg.norm_cost:
        # Centring shifts every A_C by the same constant. For the unclipped surrogate that
        # term's gradient, c * E_old[grad r] = c * grad E_new[1], is zero in expectation, so
        # centring only reduces variance (it does move clipping boundaries slightly). Scaling
        # makes lambda act on a unit-variance cost signal regardless of how rare costs are.
        b_adv_c = (b_adv_c - b_adv_c.mean()) / (b_adv_c.std() + 1e-8)

    # --- 4. epochs x minibatches of the clipped Lagrangian surrogate ---
    scale = 1.0 / (1.0 + lam) if cfg.normalize_by_one_plus_lambda else 1.0
    sums = {k: 0.0 for k in ("loss_pi", "loss_v", "loss_vc", "entropy", "approx_kl", "clipfrac")}
    steps = 0
    for _ in range(cfg.epochs):
        for mb in torch.randperm(b).tensor_split(cfg.minibatches):
            log_prob, entropy, value, cost_value = agent.evaluate_actions(b_obs[mb], b_actions[mb])
            log_ratio = log_prob - b_log_probs[mb]
            ratio = log_ratio.exp()  # r_t(theta), (M,)
            ratio_clipped = ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip)
            a_r, a_c = b_adv_r[mb], b_adv_c[mb]

            surrogate_r = torch.min(ratio * a_r, ratio_clipped * a_r).mean()  # L_R, maximise
            surrogate_c = torch.max(ratio * a_c, ratio_clipped * a_c).mean()  # L_C, pessimistic
            loss_pi = -(surrogate_r - lam * surrogate_c) * scale
            loss_v = _value_loss(value, b_values[mb], b_ret_r[mb], cfg.clip, cfg.clip_value)
            loss_vc = _value_loss(
                cost_value, b_cost_values[mb], b_ret_c[mb], cfg.clip, cfg.clip_value
            )
            entropy_mean = entropy.mean()
            loss = loss_pi - cfg.ent_coef * entropy_mean + cfg.vf_coef * (loss_v + loss_vc)

            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm, foreach=True)
            optimizer.step()

            with torch.no_grad():
                sums["loss_pi"] += loss_pi.item()
                sums["loss_v"] += loss_v.item()
                sums["loss_vc"] += loss_vc.item()
                sums["entropy"] += entropy_mean.item()
                sums["approx_kl"] += ((ratio - 1.0) - log_ratio).mean().item()
                sums["clipfrac"] += ((ratio - 1.0).abs() > cfg.clip).float().mean().item()
            steps += 1
    return {k: v / steps for k, v in sums.items()}


# ============================================================================================
# evaluation
# ============================================================================================
def evaluate(
    agent: ActorCritic,
    normalizer: ObsNormalizer,
    env: gym.Env,
    seeds: list[int],
    max_episode_steps: int = 100_000,
) -> dict[str, float]:
    """Deterministic evaluation: mean action, frozen normaliser, one episode per seed.

    :param agent: the actor-critic.
    :param normalizer: observation normaliser (not updated).
    :param env: a frame-stacked env.
    :param seeds: reset seed of each episode.
    :param max_episode_steps: guard for envs without a time limit.
    :return: ``return_mean``, ``return_std``, ``cost_mean`` (violation probability),
        ``cost_sum_mean``, ``length_mean``, ``episodes``.
    """
    returns, cost_sums, lengths = [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        ep_return, ep_cost, length, done = 0.0, 0.0, 0, False
        while not done and length < max_episode_steps:
            x = torch.from_numpy(normalizer(obs[None], update=False))
            with torch.no_grad():
                action = agent.mean_action(x).clamp(-1.0, 1.0).numpy()[0]
            obs, reward, terminated, truncated, info = env.step(action)
            ep_return += float(reward)
            ep_cost += float(info["cost"])
            length += 1
            done = bool(terminated or truncated)
        returns.append(ep_return)
        cost_sums.append(ep_cost)
        lengths.append(length)
    return {
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "cost_mean": float(np.mean([c > 0 for c in cost_sums])),
        "cost_sum_mean": float(np.mean(cost_sums)),
        "length_mean": float(np.mean(lengths)),
        "episodes": len(seeds),
    }


def is_better_eval(
    candidate: Mapping[str, float], best: Mapping[str, float] | None, cost_limit: float
) -> bool:
    """``best.pt`` rule: among evaluations with cost <= limit the highest return; while none is
    feasible, the lowest cost (ties: higher return)."""
    if best is None:
        return True
    cand_ok = candidate["cost_mean"] <= cost_limit
    best_ok = best["cost_mean"] <= cost_limit
    if cand_ok != best_ok:
        return cand_ok
    if cand_ok:
        return candidate["return_mean"] > best["return_mean"]
    if candidate["cost_mean"] != best["cost_mean"]:
        return candidate["cost_mean"] < best["cost_mean"]
    return candidate["return_mean"] > best["return_mean"]


# ============================================================================================
# run-directory plumbing
# ============================================================================================
@dataclass
class TrainResult:
    """What ``train`` returns."""

    run_dir: Path
    last_checkpoint: Path
    """Policy file of the last update (``checkpoints/last.pt``)."""
    best_checkpoint: Path | None
    """Policy file of the best evaluation (``checkpoints/best.pt``), None if never evaluated."""
    resume_checkpoint: Path
    start_update: int
    """Updates already done when this call started (0 for a fresh run)."""
    updates: int
    """Updates completed in total."""
    global_step: int
    wall_s: float
    """Training wall time, summed over resumed sessions."""
    final_lambda: float
    history: list[dict[str, float]]
    """The ``progress.csv`` rows written by this call."""
    last_eval: dict[str, float] | None
    best_eval: dict[str, float] | None


def action_heads_of(env: gym.Env) -> dict[str, int]:
    """``env.unwrapped.action_heads`` (ordered ``{"action": n_a, "gamma": n_g}``), or all dims
    as ``"action"`` if absent; checked against the 1-D ``[-1, 1]`` Box action space."""
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"ASRL needs a flat Box action space, got {space}")
    if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
        raise ValueError(
            f"ASRL envs take actions in [-1, 1] (the env maps them); got low={space.low}, "
            f"high={space.high}"
        )
    heads = getattr(env.unwrapped, "action_heads", None)
    if heads is None:
        return {"action": int(space.shape[0])}
    heads = {str(k): int(v) for k, v in dict(heads).items()}
    if sum(heads.values()) != space.shape[0]:
        raise ValueError(
            f"env.unwrapped.action_heads {heads} sums to {sum(heads.values())}, but the action "
            f"space has {space.shape[0]} dims"
        )
    return heads


def _make_stacked_env(make_env: Callable[[int], gym.Env], index: int, k: int) -> gym.Env:
    return FrameStack(make_env(index), k)


class _ProgressCSV:
    """``progress.csv``: one row per update, flushed and fsynced; on resume, rows after the
    resumed update (written before a kill that lost that update) are dropped first."""

    def __init__(self, path: Path, keep_until: int | None) -> None:
        self.path = path
        if keep_until is None or not path.exists():
            atomic_write_text(",".join(PROGRESS_COLUMNS) + "\n", path)
        else:
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["update"]) <= keep_until]
            text = io.StringIO()
            writer = csv.DictWriter(text, fieldnames=PROGRESS_COLUMNS, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
            atomic_write_text(text.getvalue(), path)

    def append(self, row: Mapping[str, float]) -> None:
        cells = []
        for key in PROGRESS_COLUMNS:
            value = row.get(key)
            if value is None or (isinstance(value, float) and math.isnan(value)):
                cells.append("")
            elif isinstance(value, float):
                cells.append(repr(value))
            else:
                cells.append(str(value))
        line = (",".join(cells) + "\n").encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        try:
            size = os.fstat(fd).st_size
            try:
                while line:
                    line = line[os.write(fd, line) :]
                os.fsync(fd)
            except OSError:  # a full disk: no half row for the resume to misread
                os.ftruncate(fd, size)
                raise
        finally:
            os.close(fd)


class _LiveDisplay:
    """rich progress bar: steps, SPS, ETA, return, cost vs limit, lambda."""

    def __init__(self, total_steps: int, done_steps: int, cost_limit: float) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.cost_limit = cost_limit
        self.progress = Progress(
            TextColumn("[bold]ASRL[/]"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("steps {task.fields[sps]} sps"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[stats]}"),
            refresh_per_second=4,
        )
        self.task = self.progress.add_task(
            "train", total=total_steps, completed=done_steps, sps="-", stats=""
        )
        self.progress.start()

    def update(self, row: Mapping[str, float]) -> None:
        def fmt(x: float) -> str:
            return "-" if x is None or math.isnan(x) else f"{x:.3g}"

        cost = row["cost_mean"]
        colour = "red" if not math.isnan(cost) and cost > self.cost_limit else "green"
        stats = (
            f"upd {row['update']} | return {fmt(row['return_mean'])} | "
            f"cost [{colour}]{fmt(cost)}[/]/{self.cost_limit:g} | lambda {fmt(row['lambda'])}"
        )
        if not math.isnan(row.get("eval_return", math.nan)):
            stats += f" | eval {fmt(row['eval_return'])}/{fmt(row['eval_cost'])}"
        self.progress.update(
            self.task, completed=row["steps"], sps=f"{row['sps']:.0f}", stats=stats
        )

    def close(self) -> None:
        self.progress.stop()


def _mean(values: list[float] | list[int]) -> float:
    return float(np.mean(values)) if len(values) > 0 else math.nan


def _resolve_config(saved: TrainConfig, given: TrainConfig | None) -> TrainConfig:
    """On resume, the saved config wins; a given config may only change runtime knobs."""
    if given is None:
        return saved
    saved_d, given_d = saved.to_dict(), given.to_dict()
    changed = sorted(k for k in saved_d if saved_d[k] != given_d[k] and k not in _RESUMABLE_CHANGES)
    if changed:
        details = ", ".join(f"{k}: {saved_d[k]!r} -> {given_d[k]!r}" for k in changed)
        raise ValueError(
            f"cannot resume with a different config ({details}); only "
            f"{', '.join(sorted(_RESUMABLE_CHANGES))} may change. Pass config=None to resume "
            f"with the saved one."
        )
    return given


# ============================================================================================
# train
# ============================================================================================
def train(
    make_env: Callable[[int], gym.Env],
    config: TrainConfig | None,
    run_dir: str | Path,
    scenario_text: str = "",
    resume: bool = False,
    progress: bool = True,
) -> TrainResult:
    """Train an ASRL policy.

    Run directory layout::

        run_dir/config.json            TrainConfig.to_dict()
        run_dir/progress.csv           one row per update (PROGRESS_COLUMNS)
        run_dir/tensorboard/           SummaryWriter events (same scalars)
        run_dir/checkpoints/last.pt    policy file after the last update
        run_dir/checkpoints/best.pt    policy file of the best evaluation
        run_dir/checkpoints/resume.pt  optimiser, PID, normaliser, RNG states, counters

    :param make_env: ``make_env(i)`` builds one *unstacked* env; ``i`` is 0..num_envs-1 for
        the training envs and ``EVAL_ENV_INDEX`` (-1) for the evaluation env. The trainer
        wraps each env with ``FrameStack(config.frame_stack)`` and seeds it (training env i:
        ``seed + 1000 i``; evaluation episode j: ``seed + EVAL_SEED_OFFSET + j``). The env must
        not normalise observations or rewards itself.
    :param config: hyperparameters; with ``resume=True`` None means "the saved config", and a
        given config may only change ``total_steps`` and runtime knobs.
    :param run_dir: output directory; must not hold a previous run unless ``resume=True``.
    :param scenario_text: scenario source recorded (with its sha256) in every policy card.
        On resume it must match the saved one (empty: take the saved one).
    :param resume: continue the run in ``run_dir`` from ``checkpoints/resume.pt`` (a run
        killed before its first update had finished starts again from update 0).
    :param progress: show a rich live progress display.
    :return: a ``TrainResult``.
    """
    from torch.utils.tensorboard import SummaryWriter  # slow import, only when training

    run_dir = Path(run_dir)
    ckpt_dir = run_dir / "checkpoints"
    resume_path, last_path, best_path = (
        ckpt_dir / "resume.pt",
        ckpt_dir / "last.pt",
        ckpt_dir / "best.pt",
    )

    # --- config and run directory ---
    state: dict[str, Any] | None = None
    if resume and resume_path.exists():
        state = load_resume(resume_path)
        config = _resolve_config(TrainConfig.from_dict(state["config"]), config)
        saved_scenario = state["scenario"]
        if scenario_text and scenario_record(scenario_text)["sha256"] != saved_scenario["sha256"]:
            raise ValueError(
                f"scenario text differs from the one this run was trained on (sha256 "
                f"{saved_scenario['sha256'][:12]}); resume with the same scenario"
            )
        scenario_text = saved_scenario["text"]
    elif resume:  # killed before the first update completed: start over in the same dir
        if config is None and (run_dir / "config.json").exists():
            config = TrainConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    elif (run_dir / "config.json").exists() or resume_path.exists():
        raise FileExistsError(
            f"{run_dir} already holds a training run; pass resume=True to continue it or "
            f"choose another run directory"
        )
    cfg = config if config is not None else TrainConfig()
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(json.dumps(cfg.to_dict(), indent=2) + "\n", run_dir / "config.json")

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)

    eval_env: gym.Env | None = None
    rollout: LocalRollout | RolloutWorkers | None = None
    writer: Any = None
    display: _LiveDisplay | None = None
    try:
        # --- envs, model, optimiser, normaliser, PID ---
        eval_env = _make_stacked_env(make_env, EVAL_ENV_INDEX, cfg.frame_stack)
        heads = action_heads_of(eval_env)
        obs_space, act_space = eval_env.observation_space, eval_env.action_space
        obs_dim, act_dim = int(obs_space.shape[0]), int(act_space.shape[0])
        agent = ActorCritic.from_config(obs_dim, heads, cfg)
        optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.lr, eps=cfg.adam_eps, foreach=True)
        normalizer = ObsNormalizer(obs_dim, clip=cfg.obs_clip)
        reward_scaler = RewardScaler(cfg.num_envs, cfg.gamma) if cfg.reward_scaling else None
        pid = PIDLagrangian.from_config(cfg)
        frame_space = getattr(eval_env, "env", eval_env).observation_space

        start_update, global_step, wall_offset = 0, 0, 0.0
        best_eval: dict[str, float] | None = None
        last_eval: dict[str, float] | None = None
        seeds = env_seeds(cfg.seed, cfg.num_envs)
        if state is not None:
            agent.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            pid.load_state_dict(state["pid"])
            normalizer.load_state_dict(state["obs_normalizer"])
            if reward_scaler is not None and state["reward_scaler"] is not None:
                reward_scaler.load_state_dict(state["reward_scaler"])
            restore_rng_state(state["rng"])
            start_update, global_step = int(state["update"]), int(state["global_step"])
            wall_offset = float(state["wall_s"])
            last_eval = state["last_eval"]
            best_eval = state["best"]
            if best_path.exists():  # the file on disk is the truth (it may be one update newer)
                best_eval = load_policy_file(best_path)["card"]["eval"] or best_eval
            # the envs restart fresh episodes, from seeds derived from (seed, update)
            seq = np.random.SeedSequence([cfg.seed, start_update])
            seeds = [int(s) for s in seq.generate_state(cfg.num_envs)]

        # the rollout's envs: in this process, or a share in each worker process
        gamma_slice = agent.head_slices().get("gamma", slice(0, 0))
        workers = resolve_workers(cfg.rollout_workers, cfg.num_envs)
        if workers == 0:
            rollout = LocalRollout(
                [
                    partial(_make_stacked_env, make_env, i, cfg.frame_stack)
                    for i in range(cfg.num_envs)
                ],
                seeds,
                gamma_slice,
                cfg.steps_per_env,
                obs_dim,
                act_dim,
                cfg.seed,
                spaces=(obs_space, act_space),
            )
        else:
            rollout = RolloutWorkers(
                make_env,
                cfg,
                workers,
                seeds,
                heads,
                obs_dim,
                act_dim,
                gamma_slice,
                spaces=(obs_space, act_space),
            )
        buf = rollout.buffer
        eval_seeds = [cfg.seed + EVAL_SEED_OFFSET + j for j in range(cfg.eval_episodes)]
        num_updates = cfg.num_updates

        # --- logging ---
        progress_csv = _ProgressCSV(
            run_dir / "progress.csv", keep_until=start_update if state is not None else None
        )
        writer = SummaryWriter(
            str(run_dir / "tensorboard"), purge_step=global_step + 1 if state else None
        )
        if progress:
            display = _LiveDisplay(num_updates * cfg.batch_size, global_step, cfg.cost_limit)

        def card(eval_metrics: dict[str, float] | None, update: int) -> dict[str, Any]:
            return make_card(
                config=cfg.to_dict(),
                scenario_text=scenario_text,
                observation_space=obs_space,
                frame_observation_space=frame_space,
                action_space=act_space,
                action_heads=heads,
                seed=cfg.seed,
                update=update,
                steps=global_step,
                eval_metrics=eval_metrics,
            )

        history: list[dict[str, float]] = []
        session_start = time.perf_counter()
        update = start_update
        for update in range(start_update + 1, num_updates + 1):
            t_update = time.perf_counter()
            if cfg.anneal_lr:  # linear to 0 over the run
                for group in optimizer.param_groups:
                    group["lr"] = cfg.lr * (1.0 - (update - 1) / num_updates)

            # 1. rollout (the action noise of update u is seeded from (seed, share, u))
            stats = rollout.collect(agent, normalizer, reward_scaler, update)
            global_step += cfg.batch_size

            # 2. PID-Lagrangian step from the episodes that ended in this rollout
            lam = pid.update(stats.episode_costs)

            # 3. ASRL update with this lambda
            t_learn = time.perf_counter()
            losses = asrl_update(agent, optimizer, buf, lam, cfg)
            update_s = time.perf_counter() - t_learn

            # 4. evaluation
            eval_metrics = None
            if cfg.eval_episodes > 0 and (
                update % cfg.eval_every_updates == 0 or update == num_updates
            ):
                eval_metrics = evaluate(agent, normalizer, eval_env, eval_seeds)
                eval_metrics["update"], eval_metrics["steps"] = update, global_step
                last_eval = eval_metrics

            # 5. log and checkpoint (CSV row first: on resume, rows beyond resume.pt are cut)
            wall_s = wall_offset + time.perf_counter() - session_start
            pid_state = pid.state
            row: dict[str, float] = {
                "update": update,
                "steps": global_step,
                "wall_s": wall_s,
                "sps": cfg.batch_size / (time.perf_counter() - t_update),
                "return_mean": _mean(stats.episode_returns),
                "cost_mean": _mean([float(c > 0) for c in stats.episode_costs]),
                "episode_length_mean": _mean(stats.episode_lengths),
                "lambda": lam,
                "gamma_mean": stats.gamma_all_mean,
                "gamma_std": stats.gamma_all_std,
                "pid_p": pid_state.p_term,
                "pid_i": pid_state.i_term,
                "pid_d": pid_state.d_term,
                **losses,
                "eval_return": eval_metrics["return_mean"] if eval_metrics else math.nan,
                "eval_cost": eval_metrics["cost_mean"] if eval_metrics else math.nan,
                "episodes": len(stats.episode_returns),
                "rollout_s": stats.rollout_s,
                "env_s": stats.env_s,
                "update_s": update_s,
            }
            progress_csv.append(row)
            history.append(row)
            _log_tensorboard(writer, row, stats, global_step)

            if eval_metrics is not None and is_better_eval(eval_metrics, best_eval, cfg.cost_limit):
                best_eval = eval_metrics
                save_policy(
                    best_path,
                    agent.state_dict(),
                    normalizer.state_dict(),
                    card(eval_metrics, update),
                )
            save_policy(
                last_path, agent.state_dict(), normalizer.state_dict(), card(last_eval, update)
            )
            save_resume(
                resume_path,
                {
                    "config": cfg.to_dict(),
                    "update": update,
                    "global_step": global_step,
                    "wall_s": wall_s,
                    "model": agent.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "pid": pid.state_dict(),
                    "obs_normalizer": normalizer.state_dict(),
                    "reward_scaler": None if reward_scaler is None else reward_scaler.state_dict(),
                    "rng": capture_rng_state(),
                    "best": best_eval,
                    "last_eval": last_eval,
                    "scenario": scenario_record(scenario_text),
                },
            )
            if display is not None:
                display.update(row)
        writer.flush()
    finally:
        if display is not None:
            display.close()
        if writer is not None:
            writer.close()
        if rollout is not None:
            rollout.close()
        if eval_env is not None:
            eval_env.close()
        torch.set_num_threads(previous_threads)

    return TrainResult(
        run_dir=run_dir,
        last_checkpoint=last_path,
        best_checkpoint=best_path if best_path.exists() else None,
        resume_checkpoint=resume_path,
        start_update=start_update,
        updates=max(update, start_update),
        global_step=global_step,
        wall_s=wall_offset + time.perf_counter() - session_start,
        final_lambda=pid.lam,
        history=history,
        last_eval=last_eval,
        best_eval=best_eval,
    )


def _log_tensorboard(writer: Any, row: Mapping[str, float], stats: RolloutStats, step: int) -> None:
    """The progress row as TensorBoard scalars (NaNs skipped), plus gamma per group."""
    groups = {
        "train": ("return_mean", "cost_mean", "episode_length_mean", "episodes"),
        "pid": ("lambda", "pid_p", "pid_i", "pid_d"),
        "losses": ("loss_pi", "loss_v", "loss_vc", "entropy", "approx_kl", "clipfrac"),
        "eval": ("eval_return", "eval_cost"),
        "perf": ("sps", "rollout_s", "env_s", "update_s"),
        "gamma": ("gamma_mean", "gamma_std"),
    }
    for group, keys in groups.items():
        for key in keys:
            value = float(row[key])
            if not math.isnan(value):
                writer.add_scalar(f"{group}/{key}", value, step)
    for i, (mean, std) in enumerate(zip(stats.gamma_mean, stats.gamma_std, strict=True)):
        writer.add_scalar(f"gamma/mean_{i}", float(mean), step)
        writer.add_scalar(f"gamma/std_{i}", float(std), step)


__all__ = [
    "EVAL_ENV_INDEX",
    "PROGRESS_COLUMNS",
    "RolloutBuffer",
    "RolloutStats",
    "TrainResult",
    "action_heads_of",
    "asrl_update",
    "evaluate",
    "is_better_eval",
    "train",
]
