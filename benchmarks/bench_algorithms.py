"""Speed of every training algorithm on a real scenario, and what it implies per 1M env steps
(run by hand, not by the tests).

    python benchmarks/bench_algorithms.py navigation_e2e_nofilter
    python benchmarks/bench_algorithms.py racing_2opp_nofilter --updates 2
    python benchmarks/bench_algorithms.py navigation_e2e --algorithms asrl

For each algorithm it trains a few updates of the scenario's own training block with that
algorithm's defaults (the authors' settings), evaluation off, through the env factory of
`asrl train`, and reads progress.csv (the first, warm-up update dropped):

* on-policy: env steps/s of a whole update, its rollout, env and gradient seconds; wall per
  1M = (rollout s + update s) per env step x 1M;
* off-policy: one epoch with learning from the first step (start_learning_steps 0), so every
  vector-env step is followed by its gradient step; the gradient step alone is timed again on
  a filled replay buffer (``--grad-steps``), with its FLOPs counted from the network shapes and
  set against a 256 x 256 x 256 float32 matmul's rate on this machine (one torch thread, as in
  training); wall per 1M = env and acting time per step x 1M + (1M / num_envs) x update_iters
  gradient steps.

The machine is shared: the load average is printed, and the figures are upper bounds when
other work is running.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from asrl_cli.envs.factory import compile_file  # noqa: E402
from asrl_cli.rl import train  # noqa: E402
from asrl_cli.rl.algorithms import TrainContext, algorithm_class  # noqa: E402
from asrl_cli.rl.algorithms.base import training_env  # noqa: E402
from asrl_cli.rl.algorithms.off_policy import ReplayBuffer  # noqa: E402
from asrl_cli.rl.session import ScenarioEnvs  # noqa: E402
from asrl_cli.scenario.algorithms import ALGORITHM_NAMES  # noqa: E402

MILLION = 1_000_000


def matmul_gflops(n: int = 256, repeats: int = 200) -> float:
    """float32 GFLOP/s of an n x n x n matmul, one torch thread."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(20):
        a @ b
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - t0) / 1e9


def mlp_flops(sizes: list[int], batch: int) -> float:
    """Multiply-adds x 2 of one forward pass."""
    return 2.0 * batch * sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))


def td3_step_flops(name: str, obs: int, act: int, algo, delay: int) -> float:
    """FLOPs of one gradient step: critics forward + backward (x3), target actor/critics
    forward, and every ``delay`` steps the actor through one critic pair (forward + backward)."""
    b = algo.batch_size
    q = mlp_flops([obs + act, *algo.critic_hidden, 1], b)
    pi = mlp_flops([obs, *algo.actor_hidden, act], b)
    members = 3 if name == "td3_lag" else 2
    critic = 3 * members * q  # forward + backward (~2x forward)
    targets = members * q + pi * (2 if name == "td3_lag" else 1)
    actor = (3 * pi + 3 * 2 * q) / delay
    return critic + targets + actor


def run(scenario: str, name: str, updates: int, overrides: list[str]) -> dict:
    compiled = compile_file(scenario, overrides)
    base = compiled.spec.training
    algo: dict = {"name": name}
    if name in ("ddpg_lag", "td3_lag"):
        algo["start_learning_steps"] = 0  # learn from the first step: the full per-step cost
    cfg = base.replace(algorithm=algo, eval_episodes=0)
    cfg = cfg.replace(total_steps=cfg.batch_size * updates)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        result = train(ScenarioEnvs(scenario, overrides), cfg, Path(tmp) / "run", progress=False)
        total = time.perf_counter() - start
    rows = result.history[1:] if len(result.history) > 1 else result.history
    mean = {
        k: float(np.mean([r[k] for r in rows])) for k in ("sps", "rollout_s", "env_s", "update_s")
    }
    per_step = (mean["rollout_s"] + mean["update_s"]) / cfg.batch_size
    return {
        **mean,
        "cfg": cfg,
        "batch": cfg.batch_size,
        "startup_s": total - result.wall_s,
        "wall_per_1m_h": per_step * MILLION / 3600,
        "gradient_steps": float(np.mean([r.get("gradient_steps", np.nan) for r in rows])),
    }


def time_gradient_step(scenario: str, name: str, overrides: list[str], steps: int) -> dict:
    """One gradient step of an off-policy learner on a filled replay buffer."""
    compiled = compile_file(scenario, overrides)
    cfg = compiled.spec.training.replace(algorithm={"name": name})
    env = training_env(ScenarioEnvs(scenario, overrides), cfg, -1)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    ctx = TrainContext(None, env.observation_space, env.action_space, {"action": act_dim})
    torch.set_num_threads(cfg.torch_threads)
    learner = algorithm_class(name)(cfg, ctx)
    rng = np.random.default_rng(0)
    n = cfg.num_envs
    learner.buffer = ReplayBuffer(cfg.algorithm.buffer_size, n, obs_dim, act_dim)  # in memory
    learner.buffer.start(rng.normal(size=(n, obs_dim)).astype(np.float32))
    for _ in range(4096):
        term = rng.random(n) < 0.02
        trunc = (rng.random(n) < 0.01) & ~term
        finals = {
            int(k): rng.normal(size=obs_dim).astype(np.float32) for k in np.flatnonzero(trunc)
        }
        learner.buffer.add(
            rng.uniform(-1, 1, (n, act_dim)).astype(np.float32), rng.normal(size=n),
            (rng.random(n) < 0.05).astype(float), term, trunc,
            rng.normal(size=(n, obs_dim)).astype(np.float32), finals,
        )  # fmt: skip
    for _ in range(20):
        learner.gradient_step()
    # rounds of gradient steps interleaved with the matmul probe: on a shared machine the
    # best round of each is what the code does when it has a core (medians are printed too)
    rounds, per_round = max(1, steps // 20), 20
    step_s, peak = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(per_round):
            learner.gradient_step()
        step_s.append((time.perf_counter() - t0) / per_round)
        peak.append(matmul_gflops(repeats=50))
    delay = cfg.algorithm.policy_delay if name == "td3_lag" else 1
    flops = td3_step_flops(name, obs_dim, act_dim, cfg.algorithm, delay)
    best, median = min(step_s), float(np.median(step_s))
    return {
        "ms": best * 1e3,
        "ms_median": median * 1e3,
        "gflops": flops / best / 1e9,
        "peak": max(peak),
        "peak_median": float(np.median(peak)),
        "flops": flops,
        "obs_dim": obs_dim,
        "num_envs": n,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", help="scenario file or shipped name")
    parser.add_argument("--algorithms", default=",".join(ALGORITHM_NAMES[1:]), help="names")
    parser.add_argument("--updates", type=int, default=3, help="updates per algorithm (>= 2)")
    parser.add_argument("--grad-steps", type=int, default=300, help="timed gradient steps")
    parser.add_argument("--set", action="append", default=[], help="scenario override a.b=v")
    parser.add_argument(
        "--grad-only", action="store_true", help="off-policy: time the gradient step only"
    )
    args = parser.parse_args()
    names = [a.strip() for a in args.algorithms.split(",") if a.strip()]

    peak = matmul_gflops()
    print(
        f"{args.scenario}: load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
        f"256^3 float32 matmul {peak:.1f} GFLOP/s (1 thread)"
    )
    print(
        f"{'algorithm':>10} {'steps/upd':>9} {'SPS':>6} {'rollout s':>9} {'env s':>6} "
        f"{'update s':>8} {'grad steps':>10} {'h per 1M':>8}"
    )
    for name in names:
        if args.grad_only:
            g = time_gradient_step(args.scenario, name, args.set, args.grad_steps)
            print(
                f"{name:>10} gradient step {g['ms']:.1f} ms best / {g['ms_median']:.1f} ms "
                f"median, {g['flops'] / 1e6:.0f} MFLOP: {g['gflops']:.1f} GFLOP/s = "
                f"{100 * g['gflops'] / g['peak']:.0f} % of the best interleaved matmul rate "
                f"({g['peak']:.1f} GFLOP/s)",
                flush=True,
            )
            continue
        r = run(args.scenario, name, args.updates, args.set)
        print(
            f"{name:>10} {r['batch']:>9} {r['sps']:>6.0f} {r['rollout_s']:>9.2f} "
            f"{r['env_s']:>6.2f} {r['update_s']:>8.2f} {r['gradient_steps']:>10.0f} "
            f"{r['wall_per_1m_h']:>8.2f}",
            flush=True,
        )
        if name in ("ddpg_lag", "td3_lag"):
            g = time_gradient_step(args.scenario, name, args.set, args.grad_steps)
            cfg = r["cfg"]
            env_per_step = r["rollout_s"] / r["batch"]
            grad_steps = MILLION / g["num_envs"] * cfg.algorithm.update_iters
            wall_h = (env_per_step * MILLION + grad_steps * g["ms_median"] / 1e3) / 3600
            print(
                f"{'':>10} gradient step {g['ms']:.1f} ms best / {g['ms_median']:.1f} ms median "
                f"(obs {g['obs_dim']}, batch {cfg.algorithm.batch_size}, "
                f"{g['flops'] / 1e6:.0f} MFLOP): {g['gflops']:.1f} GFLOP/s = "
                f"{100 * g['gflops'] / g['peak']:.0f} % of the best matmul rate "
                f"({g['peak']:.1f} GFLOP/s best, {g['peak_median']:.1f} median, interleaved); "
                f"{grad_steps:,.0f} steps per 1M -> {wall_h:.2f} h per 1M with env time "
                "(median step)",
                flush=True,
            )


if __name__ == "__main__":
    main()
