"""Every algorithm learns the small seeded safe-RL toy (``safe_toy.py``): its final
deterministic evaluation returns more than the random policy, and the constrained ones end
within the cost limit + 0.1. This fails when an update rule is broken (a multiplier that does
not rise with the cost leaves the policy at full speed, cost ~0.97; a sign error in a policy
loss leaves the return at or below the random policy's), not only when a run crashes.

The budgets are the smallest that pass with margin on seed 0 (a few seconds each on 2 cores).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from safe_toy import RANDOM_POLICY_RETURN, make_speed_toy, make_terminating_speed_toy

from asrl_cli.rl import TrainConfig, train

LIMIT = 0.25
ON_POLICY = {"steps_per_epoch": 256, "update_iters": 10}
CASES: dict[str, dict[str, Any]] = {
    "ppo_lag": {"algorithm": ON_POLICY},
    "cppo_pid": {"algorithm": ON_POLICY},
    "ipo": {"algorithm": ON_POLICY},
    # a collision ends the episode, as in asrl's envs (without that, the toy's -1 for every
    # step after the budget is spent makes Saute stand still)
    "ppo_saute": {"algorithm": ON_POLICY, "make_env": make_terminating_speed_toy},
    "cpo": {"algorithm": {"steps_per_epoch": 256}},
}
# Off-policy: the authors' update rules on a toy-sized problem ([64, 64] nets with LR 1e-3,
# batch 64, short warm-ups). Two settings differ from their defaults: raw costs (OmniSafe's
# standardised cost is negative on every safe step, so the cost critic rewards long episodes
# and the toy's fastest policy, which finishes early, looks costly) and a lambda learning rate
# of 0.003 for its per-step updates (with 0.05, lambda swings between 0 and ~10 within an epoch
# here). Even so lambda oscillates: seed 0 ends at return 0.85 / 0.87 (TD3 / DDPG), cost 0;
# seed 1 of TD3-Lag ends over-cautious at 0.25, so the budget is not a margin for every seed.
OFF_POLICY = {
    "steps_per_epoch": 256,
    "actor_hidden": (64, 64),
    "critic_hidden": (64, 64),
    "batch_size": 64,
    "buffer_size": 20_000,
    "start_learning_steps": 1000,
    "warmup_epochs": 4,
    "lambda_lr": 0.003,
    "cost_normalize": False,
    "actor_lr": 1e-3,
    "critic_lr": 1e-3,
}
CASES["ddpg_lag"] = {"algorithm": OFF_POLICY}
CASES["td3_lag"] = {"algorithm": OFF_POLICY}
CONSTRAINED = ("ppo_lag", "cppo_pid", "ipo", "cpo", "ddpg_lag", "td3_lag")


@pytest.mark.parametrize("name", list(CASES))
def test_every_algorithm_learns_the_safe_toy(name: str, tmp_path: Path) -> None:
    case = CASES[name]
    cfg = TrainConfig(
        total_steps=case.get("total_steps", 10_240),
        num_envs=4,
        frame_stack=1,
        cost_limit=LIMIT,
        eval_every_updates=1000,  # only after the last update
        eval_episodes=40,
        seed=0,
        algorithm={"name": name, **case["algorithm"]},
    )
    result = train(case.get("make_env", make_speed_toy), cfg, tmp_path / name, progress=False)
    final = result.last_eval
    assert final is not None
    assert final["return_mean"] > RANDOM_POLICY_RETURN + 0.1, final
    if name in CONSTRAINED:
        assert final["cost_mean"] <= LIMIT + 0.1, final
