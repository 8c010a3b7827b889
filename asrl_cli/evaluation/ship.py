"""Shipping a trained policy: `policies/<name>.pt` with its card (`<name>.md`) and learning
curves (`<name>_curves.png`), evaluated next to fixed-gamma CBFs on the same seeds.

Everything is evaluated and drawn before anything is written; then the four files are each
written atomically (the policy last), so an interrupted ship leaves the previous policy and its
card as they were."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from asrl_cli import outputs
from asrl_cli.envs.contract import summary_metrics_of
from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.controllers import nominal_override
from asrl_cli.evaluation.plots import plot_runs
from asrl_cli.evaluation.runner import (
    BuiltinController,
    attach_policy,
    episode_seeds,
    run_episodes,
    summarize,
)
from asrl_cli.provenance import describe, provenance
from asrl_cli.rl.checkpoint import load_policy_file
from asrl_cli.scenario.loader import OptionOverride
from asrl_cli.scenario.training import TrainConfig

KEYS = (
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "mean_return",
    "mean_length_steps",
    "mean_gamma",
    "mean_rank",
    "win_rate",
)


def evaluate_policy_and_baselines(
    policy_path: Path,
    scenario: str,
    gammas: list[float],
    episodes: int,
    seed: int,
    nominal: str | None = None,
    label: str | None = None,
) -> dict:
    """Summaries of the policy and of S-CBF at each gamma, over the same episode seeds.

    :param label: the policy's name in the summaries (default: its path).
    """
    seeds = episode_seeds(seed, episodes)
    extra = [nominal_override(nominal)] if nominal else []
    compiled = compile_file(scenario, extra)
    env, controller = attach_policy(env_from_compiled(compiled), policy_path)
    metrics = summary_metrics_of(env)
    out = {
        "adaptive (policy)": summarize(
            run_episodes(env, controller, seeds),
            seed=seed,
            scenario_sha256=compiled.loaded.sha256,
            controller=label or str(policy_path),
            domain_metrics=metrics,
        )
    }
    for g in gammas:
        option = f"--gammas {g}"  # a problem with one of them is reported against that one
        fixed = compile_file(
            scenario,
            [
                *extra,
                OptionOverride("safety.class_k.gamma=fixed", option),
                OptionOverride(f"safety.class_k.value={g}", option),
            ],
        )
        env_g = env_from_compiled(fixed)
        out[f"S-CBF gamma={g:g}"] = summarize(
            run_episodes(env_g, BuiltinController(env_g), seeds),
            seed=seed,
            scenario_sha256=fixed.loaded.sha256,
            controller=f"S-CBF {g}",
            domain_metrics=metrics,
        )
    return out


def evaluation_table(results: dict) -> list[str]:
    """The card's table: one row per controller, the KEYS its summaries have."""
    keys = [k for k in KEYS if any(k in r for r in results.values())]
    table = ["| controller | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for label, r in results.items():
        table.append(f"| {label} | " + " | ".join(f"{r[k]:.3f}" for k in keys) + " |")
    return table


def reevaluate_card(policy: Path) -> Path:
    """Rerun a shipped policy's card evaluation with this code and rewrite its numbers: the
    table, the "evaluated with" line and `<name>_eval.json`. The scenario, episodes and seed are
    the card's Reproduce line's, the fixed gammas its table's; the training lines are kept (a
    card whose numbers no longer reproduce is refreshed, not retrained)."""
    import re

    card_path, results_path = (
        policy.with_suffix(".md"),
        policy.with_name(f"{policy.stem}_eval.json"),
    )
    card = card_path.read_text()
    match = re.search(
        r"Reproduce: `asrl eval --policy \S+ --scenario (\S+) --episodes (\d+) --seed (\d+)`",
        card,
    )
    if match is None:
        raise ValueError(f"{card_path} has no Reproduce line")
    scenario, episodes, seed = match.group(1), int(match.group(2)), int(match.group(3))
    old = json.loads(results_path.read_text())
    gammas = [float(k.split("=")[1]) for k in old if k.startswith("S-CBF gamma=")]
    label = next(iter(old.values()))["controller"]
    results = evaluate_policy_and_baselines(policy, scenario, gammas, episodes, seed, label=label)
    lines = card.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("| controller |"))
    last = first
    while last + 1 < len(lines) and lines[last + 1].startswith("|"):
        last += 1
    lines[first : last + 1] = evaluation_table(results)
    evaluated = f"- evaluated with {describe(provenance())}"
    at = next((i for i, line in enumerate(lines) if line.startswith("- evaluated with")), None)
    if at is None:  # cards shipped before provenance: after the training lines
        at = next(i for i, line in enumerate(lines) if line.startswith("## Evaluation")) - 1
        lines.insert(at, evaluated)
    else:
        lines[at] = evaluated
    outputs.write_json(results_path, results)
    outputs.write_text(card_path, "\n".join(lines) + "\n")
    return card_path


def learner_line(config: dict) -> str:
    """The card's line on the learner, from a run's config.json (flat ASRL configs of runs
    before `training.algorithm` existed load as ASRL)."""
    algorithm = TrainConfig.model_validate(config).algorithm
    if algorithm.name == "asrl":
        pid = f"({algorithm.pid_kp}, {algorithm.pid_ki}, {algorithm.pid_kd})"
        return f"{algorithm.distribution} actor, PID gains {pid}"
    return f"algorithm {algorithm.name} (its settings: the run's config.json)"


def ship(
    run: Path,
    name: str,
    scenario: str,
    gammas: list[float],
    episodes: int,
    seed: int,
    command: str,
    dest: Path = Path("policies"),
) -> Path:
    """Copy the run's best policy, evaluate it, and write its card and curves."""
    best = run / "checkpoints" / "best.pt"
    if not best.is_file():
        best = run / "checkpoints" / "last.pt"
    target = dest / f"{name}.pt"
    curves_png = dest / f"{name}_curves.png"
    with tempfile.TemporaryDirectory() as scratch:
        curves = plot_runs([run], Path(scratch) / curves_png.name)
        results = evaluate_policy_and_baselines(
            best, scenario, gammas, episodes, seed, label=str(target)
        )
        outputs.copy_file(curves, curves_png)
    trained_with = load_policy_file(best)["card"].get("versions")
    config = json.loads((run / "config.json").read_text())
    rows = [r for r in (run / "progress.csv").read_text().strip().splitlines()]
    header, last = rows[0].split(","), rows[-1].split(",")
    final = dict(zip(header, last, strict=True))
    table = evaluation_table(results)
    steps, wall_min = int(float(final["steps"])), float(final["wall_s"]) / 60
    rollout = (
        f"return {float(final['return_mean']):.3f}, cost {float(final['cost_mean']):.3f}, "
        f"lambda {float(final['lambda']):.3f}"
    )
    if final.get("gamma_mean") not in (None, "", "nan"):  # runs without a gamma head have none
        rollout += f", gamma {float(final['gamma_mean']):.3f} +- {float(final['gamma_std']):.3f}"
    card = "\n".join(
        [
            f"# Policy `{name}`",
            "",
            f"Trained here with asrl on this machine kind (2 CPU cores), scenario `{scenario}`:",
            "",
            f"    {command}",
            "",
            f"- steps: {steps:,} (the paper trains 1,000,000; {config['total_steps']:,} requested)",
            f"- wall time: {wall_min:.1f} min ({float(final['sps']):.0f} env steps/s at the end)",
            f"- seed {config['seed']}, frame stack {config['frame_stack']}, "
            f"{learner_line(config)}, cost limit {config['cost_limit']}",
            f"- last training rollout: {rollout}",
            "- the run's `checkpoints/best.pt` (best evaluation within the cost limit)",
            f"- trained with {describe(trained_with)}",
            f"- evaluated with {describe(provenance())}",
            "",
            f"## Evaluation on the same {episodes} seeded episodes (seed {seed})",
            "",
            *table,
            "",
            f"Reproduce: `asrl eval --policy policies/{name}.pt --scenario {scenario} "
            f"--episodes {episodes} --seed {seed}`"
            + (
                f", and for a fixed gamma `asrl eval --scenario {scenario} --gamma G "
                f"--episodes {episodes} --seed {seed}`."
                if gammas
                else "."
            ),
            "",
            f"![learning curves]({curves.name})",
            "",
        ]
    )
    outputs.write_json(dest / f"{name}_eval.json", results)
    outputs.write_text(dest / f"{name}.md", card)
    outputs.copy_file(best, target)
    return target
