"""`asrl eval`, `asrl render`: one controller over seeded episodes, or one episode animated."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path
from typing import Annotated

import typer

from asrl_cli import outputs
from asrl_cli.commands._common import (
    BackendOption,
    GammaOption,
    NominalOption,
    OdOption,
    PolicyOption,
    SetOption,
    check_backend,
    console,
    invocation,
    print_summary,
    progress_bar,
    report,
    user_errors,
)
from asrl_cli.evaluation.backends import Backend
from asrl_cli.evaluation.controllers import setup_controller
from asrl_cli.evaluation.parallel import EvalJob


@user_errors
def eval_cmd(
    scenario: Annotated[str, typer.Option(help="Scenario file or shipped name.")],
    gamma: GammaOption = None,
    od_cbf: OdOption = None,
    policy: PolicyOption = None,
    stochastic: Annotated[bool, typer.Option(help="Sample the policy's actions.")] = False,
    nominal: NominalOption = None,
    episodes: Annotated[int, typer.Option(min=1)] = 100,
    seed: int = 0,
    n_agents: Annotated[int | None, typer.Option(help="Navigation: number of robots.")] = None,
    n_opponents: Annotated[int | None, typer.Option(help="Racing: number of opponents.")] = None,
    out: Annotated[
        Path | None, typer.Option(help="Directory for summary.json and episodes.csv.")
    ] = None,
    workers: Annotated[
        int, typer.Option(min=1, help="Processes (same numbers as 1: per-episode seeds).")
    ] = 1,
    backend: BackendOption = Backend.local,
    record: Annotated[
        int,
        typer.Option(
            min=0,
            help="GIFs of the first N episodes, with the gamma trace, in OUT/videos/ "
            "(replayed from their seeds: the numbers do not change).",
        ),
    ] = 0,
    set_: SetOption = None,
) -> None:
    """Evaluate a controller over seeded episodes: a table, OUT/summary.json, OUT/episodes.csv."""
    from asrl_cli.evaluation.record import VIDEO_BYTES
    from asrl_cli.evaluation.runner import RESULT_BYTES_PER_EPISODE, RESULT_FILES

    if record and out is None:
        raise ValueError("--record needs --out: the videos go to OUT/videos/")
    check_backend(backend)
    need = RESULT_BYTES_PER_EPISODE * episodes + VIDEO_BYTES * record
    claim = (
        nullcontext()
        if out is None
        else outputs.claim_dir(out, command=invocation("eval"), need_bytes=need)
    )
    options = {"n_agents": n_agents, "n_opponents": n_opponents}
    policy_text = None if policy is None else str(policy)
    job = EvalJob(scenario, tuple(set_ or []), gamma, od_cbf, policy_text, stochastic, nominal,
                  {k: v for k, v in options.items() if v is not None} or None)  # fmt: skip
    target: outputs.Claim | None = None
    try:
        with claim as target:
            _evaluate(target, job, episodes, seed, workers, backend, record)
    except KeyboardInterrupt:
        left = "" if target is None else f"; {target.describe()}"
        if target is not None and target.outcome == "incomplete":
            left += f": {', '.join(RESULT_FILES)} there, if any, are from an earlier run"
        report(f"interrupted: no results were written{left}")
        raise typer.Exit(130) from None


def _evaluate(target, job, episodes: int, seed: int, workers: int, backend, record: int) -> None:
    """`asrl eval` once OUT is held: the episodes, the table, then OUT's files staged and
    published together (OUT is marked incomplete from the first episode until they are in)."""
    from asrl_cli.evaluation.evaluate import Evaluation
    from asrl_cli.evaluation.record import VIDEOS, ReplayMismatch
    from asrl_cli.evaluation.runner import RESULT_FILES, write_results

    evaluation = Evaluation(job)
    if target is not None:
        target.begin(f"{', '.join(RESULT_FILES)} here, if any, are from an earlier run.")
    with progress_bar() as progress:
        task = progress.add_task(f"eval {evaluation.compiled.name}", total=episodes)
        records, summary = evaluation.run(
            seed, episodes, workers, backend, lambda k: progress.advance(task, k)
        )
    print_summary(summary, title=f"{evaluation.compiled.name}: {evaluation.label}")
    if target is None:
        return
    stage = target.staging()
    write_results(stage, records, summary)
    if record:
        with progress_bar() as progress:
            task = progress.add_task("  videos", total=len(records[:record]))
            try:
                wanted = records[:record]
                evaluation.record(wanted, stage / VIDEOS, lambda k: progress.advance(task))
            except ReplayMismatch as exc:
                report(f"error: {exc}")
                raise typer.Exit(1) from None
    target.publish(replaces=RESULT_FILES)
    target.finish()
    console.print(f"wrote {target.path / 'summary.json'} and {target.path / 'episodes.csv'}")
    if record:
        console.print(f"wrote {len(records[:record])} videos in {target.path / VIDEOS}")


@user_errors
def render(
    scenario: Annotated[str, typer.Option(help="Scenario file or shipped name.")],
    out: Annotated[Path, typer.Option(help="GIF to write (MP4 when ffmpeg is present).")],
    gamma: GammaOption = None,
    od_cbf: OdOption = None,
    policy: PolicyOption = None,
    nominal: NominalOption = None,
    seed: int = 0,
    set_: SetOption = None,
) -> None:
    """Record one seeded episode as an animation, with the gamma trace beside the scene."""
    from asrl_cli.evaluation.record import VIDEO_BYTES, record_episode
    from asrl_cli.evaluation.runner import episode_seeds

    with outputs.claim_file(out, command=invocation("render"), need_bytes=VIDEO_BYTES):
        _, env, controller, label = setup_controller(
            scenario, list(set_ or []), gamma, od_cbf, policy, False, nominal, "rgb_array"
        )
        summary = record_episode(env, controller, episode_seeds(seed, 1)[0], out)
    console.print(
        f"wrote {summary['path']}: {summary['frames']} frames, return {summary['return']:.3f}, "
        f"{'collision' if summary['collision'] else 'no collision'} ({label})"
    )
