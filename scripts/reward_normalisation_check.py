"""What OmniSafe's reward normaliser (IPO's `reward_normalize`) leaves of a sparse reward.

Racing pays its whole reward at the episode's end (relative_progress, range [-2, 2]) and 0 on
every other step. The normaliser subtracts a running mean and divides by a running std per
step, then clips at 5. This replays a finished run's training episodes (`training_episodes.csv`:
return and length per episode, in order) through `StepNormalizer`, one episode per batch, and
reports what the learner saw: the per-step value of the zero rewards and how often the final
reward hit the clip. Only for runs whose reward is paid at the end (the run's scenario copy
says relative_progress or win_lose); a dense reward is refused.

    python scripts/reward_normalisation_check.py docs/results/baselines/racing_2opp_nofilter/ipo/s0
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
from ruamel.yaml import YAML

from asrl_cli.rl.normalize import StepNormalizer

SPARSE = ("relative_progress", "win_lose")


def replay(run: Path) -> dict[str, float]:
    scenario = YAML(typ="safe").load((run / "scenario.yaml").read_text())
    kind = (scenario.get("reward") or {}).get("kind")
    if kind not in SPARSE:
        raise SystemExit(f"{run}: reward kind {kind!r} is not paid at the end only ({SPARSE})")
    with open(run / "training_episodes.csv") as fh:
        episodes = [(float(r["return"]), int(float(r["length"]))) for r in csv.DictReader(fh)]
    normalizer = StepNormalizer(clip=5.0)
    zero_steps, finals = [], []
    for ret, length in episodes:
        rewards = np.zeros(max(length, 1))
        rewards[-1] = ret
        seen = normalizer(rewards)
        zero_steps.append(seen[0] if length > 1 else np.nan)
        finals.append(seen[-1])
    finals_arr, raw = np.asarray(finals), np.asarray([r for r, _ in episodes])
    last = slice(-500, None)
    return {
        "episodes": len(episodes),
        "zero_reward_seen_as (last 500)": float(np.nanmean(zero_steps[last])),
        "mean_length (last 500)": float(np.mean([n for _, n in episodes[last]])),
        "final_reward_clipped (all)": float(np.mean(np.abs(finals_arr) >= 5.0)),
        "final_reward_clipped (last 500)": float(np.mean(np.abs(finals_arr[last]) >= 5.0)),
        "raw_final_range (last 500)": f"{raw[last].min():.2f}..{raw[last].max():.2f}",
    }


if __name__ == "__main__":
    for arg in sys.argv[1:] or ["docs/results/baselines/racing_2opp_nofilter/ipo/s0"]:
        print(arg)
        for key, value in replay(Path(arg)).items():
            print(f"  {key}: {value:.3f}" if isinstance(value, float) else f"  {key}: {value}")
