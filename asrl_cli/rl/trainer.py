"""The training loop: run directory, resume, seeding, logging, evaluation, checkpoints.

It knows nothing of a loss. ``train`` builds the evaluation env, hands the spaces to the
algorithm named by ``training.algorithm.name`` (``asrl_cli/rl/algorithms/``) and then, per
update:

1. ``algorithm.iterate(update)``: collect the update's env steps and learn from them;
2. **evaluation** every ``eval_every_updates`` updates (and after the last one) on a separate
   env: deterministic action, frozen normaliser, fixed seeds; ``best.pt`` keeps the best;
3. **logging and checkpoints**: a ``progress.csv`` row, one ``training_episodes.csv`` row per
   episode that ended, TensorBoard scalars, ``last.pt`` and ``resume.pt`` (atomic).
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
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from asrl_cli.envs.contract import action_heads_of as contract_heads
from asrl_cli.rl.algorithms import Algorithm, TrainContext, algorithm_class
from asrl_cli.rl.algorithms.base import training_env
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
from asrl_cli.rl.normalize import ObsNormalizer
from asrl_cli.rl.rollout import RolloutStats, env_seeds
from asrl_cli.scenario.training import RUNTIME_FIELDS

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
    "cost_window",
    "update_epochs",
    "cpo_case",
    "cpo_lambda",
    "cpo_nu",
    "cpo_accept_step",
    "loss_q",
    "loss_qc",
    "q_mean",
    "qc_mean",
    "gradient_steps",
)
"""Columns of ``progress.csv``. ``cost_mean`` / ``eval_cost`` are per-episode violation
probabilities (fraction of episodes with any cost), the quantity the limit applies to;
``episodes`` is how many episodes ended in the rollout; ``env_s`` is the time spent inside
``env.step`` / ``env.reset`` during the rollout (with rollout workers: the slowest worker's;
``rollout_s`` includes inference and, with workers, the messages), ``update_s`` the time of
the gradient steps. The baselines add: ``cost_window`` (J_C over the last ``cost_window``
training episodes, what their multiplier reads), ``update_epochs`` (epochs run before the KL
early stop), CPO's ``cpo_case`` / ``cpo_lambda`` / ``cpo_nu`` / ``cpo_accept_step`` (0: no
step accepted), and the off-policy ``loss_q`` / ``loss_qc`` / ``q_mean`` / ``qc_mean`` /
``gradient_steps``. Columns an algorithm does not produce stay empty."""


# ============================================================================================
# evaluation
# ============================================================================================
def evaluate(
    agent: nn.Module,
    normalizer: ObsNormalizer,
    env: gym.Env,
    seeds: list[int],
    max_episode_steps: int = 100_000,
) -> dict[str, float]:
    """Deterministic evaluation: mean action, frozen normaliser, one episode per seed.

    :param agent: the policy network (its ``mean_action`` is the deterministic action).
    :param normalizer: observation normaliser (not updated).
    :param env: the env as the policy sees it (frame-stacked, the algorithm's wrapper).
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
    """The env's declared heads (`envs.contract.action_heads_of`: ordered ``{"action": n_a,
    "gamma": n_g}``), or all dims as ``"action"``; checked against the 1-D ``[-1, 1]`` Box."""
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"ASRL needs a flat Box action space, got {space}")
    if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
        raise ValueError(
            f"ASRL envs take actions in [-1, 1] (the env maps them); got low={space.low}, "
            f"high={space.high}"
        )
    heads = contract_heads(env)
    if heads is None:  # declares none: its whole action is one head
        return {"action": int(space.shape[0])}
    if sum(heads.values()) != space.shape[0]:
        raise ValueError(
            f"the env's action_heads {heads} sums to {sum(heads.values())}, but the action "
            f"space has {space.shape[0]} dims"
        )
    return heads


def _append_whole(path: Path, text: str) -> None:
    """Append ``text`` and fsync it, or append nothing: on a full disk the file is cut back
    to its old size, so a resume never misreads half a row."""
    data = text.encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    try:
        size = os.fstat(fd).st_size
        try:
            while data:
                data = data[os.write(fd, data) :]
            os.fsync(fd)
        except OSError:
            os.ftruncate(fd, size)
            raise
    finally:
        os.close(fd)


def _start_csv(path: Path, columns, keep_until: int | None) -> None:
    """A new log with its header, or on resume the old one cut after update `keep_until`
    (rows a kill wrote for an update the resume repeats)."""
    if keep_until is None or not path.exists():
        atomic_write_text(",".join(columns) + "\n", path)
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["update"]) <= keep_until]
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(text.getvalue(), path)


class _ProgressCSV:
    """``progress.csv``: one row per update, flushed and fsynced; on resume, rows after the
    resumed update (written before a kill that lost that update) are dropped first."""

    def __init__(self, path: Path, keep_until: int | None) -> None:
        self.path = path
        _start_csv(path, PROGRESS_COLUMNS, keep_until)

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
        _append_whole(self.path, ",".join(cells) + "\n")


class _LiveDisplay:
    """rich progress bar: steps, SPS, ETA, return, cost vs limit, lambda."""

    def __init__(self, total_steps: int, done_steps: int, cost_limit: float, label: str) -> None:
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
            TextColumn(f"[bold]{label}[/]"),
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
            f"cost [{colour}]{fmt(cost)}[/]/{self.cost_limit:g} | "
            f"lambda {fmt(row.get('lambda', math.nan))}"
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
    saved_d, given_d = saved.flat(), given.flat()
    keys = sorted(set(saved_d) | set(given_d))
    changed = [k for k in keys if saved_d.get(k) != given_d.get(k) and k not in RUNTIME_FIELDS]
    if changed:
        details = ", ".join(f"{k}: {saved_d[k]!r} -> {given_d[k]!r}" for k in changed)
        raise ValueError(
            f"cannot resume with a different config ({details}); only "
            f"{', '.join(sorted(RUNTIME_FIELDS))} may change. Pass config=None to resume "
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
    """Train a policy with the algorithm of ``config.algorithm`` (default ASRL).

    Run directory layout::

        run_dir/config.json              TrainConfig.to_dict()
        run_dir/progress.csv             one row per update (PROGRESS_COLUMNS)
        run_dir/training_episodes.csv    one row per training episode (EPISODE_COLUMNS)
        run_dir/tensorboard/             SummaryWriter events (same scalars)
        run_dir/checkpoints/last.pt      policy file after the last update
        run_dir/checkpoints/best.pt      policy file of the best evaluation
        run_dir/checkpoints/resume.pt    the algorithm's state, RNG states, counters
        run_dir/checkpoints/replay/      off-policy: the replay buffer, memory-mapped

    :param make_env: ``make_env(i)`` builds one *unstacked* env; ``i`` is 0..num_envs-1 for
        the training envs and ``EVAL_ENV_INDEX`` (-1) for the evaluation env. The trainer
        wraps each env with ``FrameStack(config.frame_stack)`` (and the algorithm's wrapper,
        if it has one) and seeds it (training env i: ``seed + 1000 i``; evaluation episode j:
        ``seed + EVAL_SEED_OFFSET + j``). The env must not normalise observations or rewards.
    :param config: settings; with ``resume=True`` None means "the saved config", and a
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
    algorithm_cls = algorithm_class(cfg.algorithm.name)
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(json.dumps(cfg.to_dict(), indent=2) + "\n", run_dir / "config.json")

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)

    eval_env: gym.Env | None = None
    algo: Algorithm | None = None
    writer: Any = None
    display: _LiveDisplay | None = None
    try:
        # --- the evaluation env gives the spaces; the algorithm builds its networks ---
        eval_env = training_env(make_env, cfg, EVAL_ENV_INDEX, training=False)
        heads = action_heads_of(eval_env)
        obs_space, act_space = eval_env.observation_space, eval_env.action_space
        frame_space = _frame_space(eval_env)
        algo = algorithm_cls(cfg, TrainContext(make_env, obs_space, act_space, heads, ckpt_dir))

        start_update, global_step, wall_offset = 0, 0, 0.0
        best_eval: dict[str, float] | None = None
        last_eval: dict[str, float] | None = None
        seeds = env_seeds(cfg.seed, cfg.num_envs)
        if state is not None:
            algo.load_state_dict(state)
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
        algo.start(seeds)

        eval_seeds = [cfg.seed + EVAL_SEED_OFFSET + j for j in range(cfg.eval_episodes)]
        num_updates = cfg.num_updates

        # --- logging ---
        keep = start_update if state is not None else None
        progress_csv = _ProgressCSV(run_dir / "progress.csv", keep_until=keep)
        episodes_csv = _EpisodesCSV(run_dir / "training_episodes.csv", keep_until=keep)
        writer = SummaryWriter(
            str(run_dir / "tensorboard"), purge_step=global_step + 1 if state else None
        )
        if progress:
            display = _LiveDisplay(
                num_updates * cfg.batch_size, global_step, cfg.cost_limit, algo.name.upper()
            )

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
            steps_before = global_step

            # 1. collect and learn (the algorithm's business)
            it = algo.iterate(update)
            stats = it.stats
            global_step += cfg.batch_size

            # 2. evaluation
            eval_metrics = None
            if cfg.eval_episodes > 0 and (
                update % cfg.eval_every_updates == 0 or update == num_updates
            ):
                eval_metrics = evaluate(algo.acting_model(), algo.normalizer, eval_env, eval_seeds)
                eval_metrics["update"], eval_metrics["steps"] = update, global_step
                last_eval = eval_metrics

            # 3. log and checkpoint (CSV rows first: on resume, rows beyond resume.pt are cut)
            wall_s = wall_offset + time.perf_counter() - session_start
            row: dict[str, float] = {
                "update": update,
                "steps": global_step,
                "wall_s": wall_s,
                "sps": cfg.batch_size / (time.perf_counter() - t_update),
                "return_mean": _mean(stats.episode_returns),
                "cost_mean": _mean([float(c > 0) for c in stats.episode_costs]),
                "episode_length_mean": _mean(stats.episode_lengths),
                **it.row,
                "eval_return": eval_metrics["return_mean"] if eval_metrics else math.nan,
                "eval_cost": eval_metrics["cost_mean"] if eval_metrics else math.nan,
                "episodes": len(stats.episode_returns),
                "rollout_s": stats.rollout_s,
                "env_s": stats.env_s,
                "update_s": it.update_s,
            }
            progress_csv.append(row)
            episodes_csv.append(update, steps_before, stats)
            history.append(row)
            _log_tensorboard(writer, row, stats, global_step)

            policy_state = algo.acting_model().state_dict()
            if eval_metrics is not None and is_better_eval(eval_metrics, best_eval, cfg.cost_limit):
                best_eval = eval_metrics
                save_policy(
                    best_path,
                    policy_state,
                    algo.normalizer.state_dict(),
                    card(eval_metrics, update),
                )
            save_policy(
                last_path, policy_state, algo.normalizer.state_dict(), card(last_eval, update)
            )
            save_resume(
                resume_path,
                {
                    "config": cfg.to_dict(),
                    "update": update,
                    "global_step": global_step,
                    "wall_s": wall_s,
                    **algo.state_dict(),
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
        if algo is not None:
            algo.close()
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
        final_lambda=algo.multiplier,
        history=history,
        last_eval=last_eval,
        best_eval=best_eval,
    )


def _frame_space(env: gym.Env) -> gym.Space:
    """The observation space of one frame: the env's own, below FrameStack and any wrapper."""
    from asrl_cli.rl.frame_stack import FrameStack

    inner = env
    while not isinstance(inner, FrameStack) and hasattr(inner, "env"):
        inner = inner.env
    return inner.env.observation_space if isinstance(inner, FrameStack) else env.observation_space


EPISODE_COLUMNS = ("update", "steps", "return", "cost", "length")
"""Columns of ``training_episodes.csv``: the update in which the episode ended, the env steps
(summed over envs) when it ended, its raw return, summed cost and length. The paper's
learning curves are a moving average over these (the last 100 episodes)."""


class _EpisodesCSV:
    """``training_episodes.csv``: one row per training episode, flushed with each update; on
    resume, rows of updates after the resumed one are dropped (as in progress.csv)."""

    def __init__(self, path: Path, keep_until: int | None) -> None:
        self.path = path
        _start_csv(path, EPISODE_COLUMNS, keep_until)

    def append(self, update: int, steps_before: int, stats: RolloutStats) -> None:
        ends = stats.episode_end_steps or [0] * len(stats.episode_returns)
        # time order (the shares of rollout workers report one after the other)
        order = sorted(range(len(ends)), key=lambda i: ends[i])
        lines = [
            f"{update},{steps_before + ends[i]},{stats.episode_returns[i]!r},"
            f"{stats.episode_costs[i]!r},{stats.episode_lengths[i]}"
            for i in order
        ]
        _append_whole(self.path, "".join(line + "\n" for line in lines))


def _log_tensorboard(writer: Any, row: Mapping[str, float], stats: RolloutStats, step: int) -> None:
    """The progress row as TensorBoard scalars (NaNs skipped), plus gamma per group."""
    groups = {
        "train": ("return_mean", "cost_mean", "episode_length_mean", "episodes"),
        "pid": ("lambda", "pid_p", "pid_i", "pid_d"),
        "losses": ("loss_pi", "loss_v", "loss_vc", "entropy", "approx_kl", "clipfrac"),
        "eval": ("eval_return", "eval_cost"),
        "perf": ("sps", "rollout_s", "env_s", "update_s", "gradient_steps"),
        "gamma": ("gamma_mean", "gamma_std"),
        "baseline": (
            "cost_window",
            "update_epochs",
            "cpo_case",
            "cpo_lambda",
            "cpo_nu",
            "cpo_accept_step",
            "loss_q",
            "loss_qc",
            "q_mean",
            "qc_mean",
        ),
    }
    for group, keys in groups.items():
        for key in keys:
            value = float(row.get(key, math.nan))
            if not math.isnan(value):
                writer.add_scalar(f"{group}/{key}", value, step)
    for i, (mean, std) in enumerate(zip(stats.gamma_mean, stats.gamma_std, strict=True)):
        writer.add_scalar(f"gamma/mean_{i}", float(mean), step)
        writer.add_scalar(f"gamma/std_{i}", float(std), step)


__all__ = [
    "EPISODE_COLUMNS",
    "EVAL_ENV_INDEX",
    "EVAL_SEED_OFFSET",
    "PROGRESS_COLUMNS",
    "TrainResult",
    "action_heads_of",
    "evaluate",
    "is_better_eval",
    "train",
]
