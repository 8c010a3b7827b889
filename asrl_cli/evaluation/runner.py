"""The episode runner shared by `asrl eval` (and later grids and sweeps).

Episodes get explicit seeds derived from one run seed, so a result does not depend on the order
or the process an episode runs in. A controller is anything with `reset()` and
`act(obs) -> action`: the built-in fixed-gamma / OD-CBF controllers, or a trained policy.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Protocol

import gymnasium as gym
import numpy as np

from asrl_cli import outputs
from asrl_cli.envs.contract import action_heads_of
from asrl_cli.provenance import provenance

ADAPTIVE_NEEDS_A_CONTROLLER = (
    "the scenario's gamma is adaptive: give --gamma, --od-cbf or --policy "
    "(or set safety.class_k.gamma: fixed with a value)"
)


class Controller(Protocol):
    def reset(self, seed: int | None = None) -> None: ...  # at each episode start
    def act(self, obs: np.ndarray) -> np.ndarray: ...


class BuiltinController:
    """Drives an env whose gamma is fixed by the scenario (S-CBF / OD-CBF).

    In end-to-end scenarios the action head takes the env's `builtin_action()`: navigation
    points the waypoint at the goal, racing follows the raceline at full target speed, so the
    nominal behaves as the ablation's built-in controller does."""

    def __init__(self, env: gym.Env):
        self.env = env.unwrapped
        self.heads = self.env.action_heads
        if self.heads.get("gamma"):
            raise ValueError(ADAPTIVE_NEEDS_A_CONTROLLER)

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.heads.get("action", 0) == 0:
            return np.zeros(0, dtype=np.float32)
        return np.asarray(self.env.builtin_action(), dtype=np.float32)


class PolicyController:
    """A trained policy (asrl_cli.rl.LoadedPolicy) as a controller; the env must carry the
    policy's frame stack (LoadedPolicy.wrap_env). Sampled actions (deterministic=False) draw
    from a generator seeded by the episode's seed: an episode then samples the same actions in
    whichever worker or order it runs."""

    def __init__(self, policy, deterministic: bool = True):
        self.policy, self.deterministic = policy, deterministic
        self._generator = None

    def reset(self, seed: int | None = None) -> None:
        if self.deterministic:
            return
        import torch

        self._generator = torch.Generator()
        if seed is None:
            self._generator.seed()  # nondeterministic, as an unseeded env
        else:
            self._generator.manual_seed(int(seed))

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.act(
            obs[None], deterministic=self.deterministic, generator=self._generator
        )[0]


def attach_policy(env: gym.Env, path, deterministic: bool = True):
    """(env with the policy's frame stack, PolicyController) for a policy file; refuses an env
    whose spaces differ from the ones the policy was trained on."""
    from asrl_cli.rl import LoadedPolicy

    policy = LoadedPolicy.load(path)
    env = policy.wrap_env(env)
    policy.check_spaces(env.observation_space, env.action_space, action_heads_of(env))
    return env, PolicyController(policy, deterministic=deterministic)


@dataclass
class EpisodeRecord:
    episode: int
    seed: int
    n_agents: int
    success: bool
    collision: bool
    timeout: bool
    length_steps: int  # decisions (RL steps)
    sim_steps: int
    time_to_arrival_s: float  # NaN unless success
    min_distance_m: float
    episode_return: float
    episode_cost: float
    qp_solves: int
    qp_infeasible: int
    fallbacks: int
    mean_intervention: float
    mean_gamma: float
    min_h: float
    extras: dict = field(default_factory=dict)  # domain metrics (info["episode_metrics"])


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Independent per-episode seeds from one run seed (stable under parallel execution)."""
    children = np.random.SeedSequence(seed).spawn(episodes)
    return [int(c.generate_state(1)[0]) for c in children]


def run_episode(
    env: gym.Env, controller: Controller, seed: int, index: int, options: dict | None = None
) -> EpisodeRecord:
    obs, info = env.reset(seed=seed, options=options)
    controller.reset(seed)
    total_r = total_c = 0.0
    length, infeasible, solves, fallbacks = 0, 0, 0, 0
    interventions, gammas, min_h = [], [], np.inf
    terminated = truncated = False
    while not (terminated or truncated):
        obs, r, terminated, truncated, info = env.step(controller.act(obs))
        total_r += r
        total_c += info["cost"]
        length += 1
        infeasible += info["qp_infeasible"]
        solves += info["qp_solves"]
        fallbacks += info["fallback"]
        interventions.append(info["intervention"])
        gamma = info["gamma"]  # empty without a safety layer
        gammas.append(float(np.mean(gamma)) if np.size(gamma) else float("nan"))
        min_h = min(min_h, info["h_min"])
    inner = env.unwrapped
    return EpisodeRecord(
        episode=index,
        seed=seed,
        n_agents=inner.n_agents,
        success=bool(info["success"]),
        collision=bool(info["collision"]),
        timeout=bool(truncated),
        length_steps=length,
        sim_steps=info["steps"],
        time_to_arrival_s=inner.elapsed_s if info["success"] else float("nan"),
        min_distance_m=float(info["min_distance"]),
        episode_return=total_r,
        episode_cost=total_c,
        qp_solves=solves,
        qp_infeasible=infeasible,
        fallbacks=fallbacks,
        mean_intervention=float(np.mean(interventions)),
        mean_gamma=float(np.mean(gammas)),
        min_h=float(min_h),
        extras=dict(info.get("episode_metrics", {})),
    )


def run_episodes(
    env: gym.Env,
    controller: Controller,
    seeds: Iterable[int],
    options: dict | None = None,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
) -> list[EpisodeRecord]:
    records = []
    for i, seed in enumerate(seeds):
        rec = run_episode(env, controller, seed, i, options)
        records.append(rec)
        if on_episode is not None:
            on_episode(rec)
    return records


# ---------------------------------------------------------------------------- metrics


def wilson_ci(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a rate (sensible at 0 and 1, unlike the normal one)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (float(centre - half), float(centre + half))


def mean_ci(values: np.ndarray, z: float = 1.96) -> tuple[float, float]:
    values = values[np.isfinite(values)]
    if values.size < 2:
        m = float(values.mean()) if values.size else float("nan")
        return (m, m)
    half = z * values.std(ddof=1) / np.sqrt(values.size)
    return (float(values.mean() - half), float(values.mean() + half))


def summarize(
    records: list[EpisodeRecord],
    *,
    seed: int,
    scenario_sha256: str,
    controller: str,
    domain_metrics: dict[str, str] | None = None,
) -> dict:
    """The summary.json figures, each rate and mean with its 95 % interval.

    :param domain_metrics: per-episode metric -> summary key (an env's `metrics.summary`,
        e.g. racing's rank -> mean_rank).
    """
    n = len(records)
    col = {
        f.name: np.array([getattr(r, f.name) for r in records], dtype=float)
        for f in fields(EpisodeRecord)
        if f.name != "extras"
    }
    out: dict = {"episodes": n, "controller": controller}
    for key, name in (
        ("success", "success_rate"),
        ("collision", "collision_rate"),
        ("timeout", "timeout_rate"),
    ):
        k = int(col[key].sum())
        out[name] = k / n if n else float("nan")
        out[f"{name}_ci95"] = wilson_ci(k, n)
    for key, name in (
        ("length_steps", "mean_length_steps"),
        ("time_to_arrival_s", "mean_time_to_arrival_s"),
        ("min_distance_m", "mean_min_distance_m"),
        ("episode_return", "mean_return"),
        ("mean_gamma", "mean_gamma"),
    ):
        v = col[key][np.isfinite(col[key])]
        out[name] = float(v.mean()) if v.size else float("nan")
        out[f"{name}_ci95"] = mean_ci(col[key])
    solves = col["qp_solves"].sum()
    out["qp_infeasible_rate"] = float(col["qp_infeasible"].sum() / solves) if solves else 0.0
    out["fallback_rate"] = float(col["fallbacks"].sum() / solves) if solves else 0.0
    weights = col["length_steps"]
    out["mean_intervention_norm"] = (
        float((col["mean_intervention"] * weights).sum() / weights.sum()) if n else float("nan")
    )
    for key, name in (domain_metrics or {}).items():
        values = np.array([r.extras.get(key, np.nan) for r in records], dtype=float)
        finite = values[np.isfinite(values)]
        out[name] = float(finite.mean()) if finite.size else float("nan")
        rate = name.endswith("_rate")
        out[f"{name}_ci95"] = wilson_ci(int(finite.sum()), finite.size) if rate else mean_ci(values)
    out["seed"] = seed
    out["scenario_sha256"] = scenario_sha256
    out["versions"] = provenance()  # the software that made these numbers
    return out


RESULT_FILES = ("summary.json", "episodes.csv", "videos")
"""What `asrl eval --out` writes: one run's set, published together (see `outputs.Claim`)."""
RESULT_BYTES_PER_EPISODE = 512
"""Disk asked per episode before an evaluation starts: an episodes.csv row is about 120 bytes
and summary.json about 2 KB (measured on the shipped scenarios), with room to spare."""


def write_results(out: Path, records: list[EpisodeRecord], summary: dict) -> None:
    """OUT/episodes.csv (one row per episode) and OUT/summary.json, each written atomically.

    :raises outputs.NoSpace: the disk is full (neither file is half-written).
    """
    names = [f.name for f in fields(EpisodeRecord) if f.name != "extras"]
    extra = sorted({k for r in records for k in r.extras})
    lines = [",".join(names + extra)]
    for r in records:
        row = asdict(r)
        cells = [_fmt(row[k]) for k in names] + [
            _fmt(float(r.extras.get(k, np.nan))) for k in extra
        ]
        lines.append(",".join(cells))
    outputs.write_text(out / "episodes.csv", "\n".join(lines) + "\n")
    outputs.write_json(out / "summary.json", summary)


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return repr(round(v, 9))
    return str(v)


def read_episodes(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))
