"""One controller over seeded episodes, as `asrl eval` runs it: in this process or spread
over workers (the same records either way: per-episode seeds), summarised, and the first
episodes replayed from their seeds as videos (checked against the evaluated ones)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from asrl_cli.envs.contract import summary_metrics_of
from asrl_cli.evaluation.backends import Backend
from asrl_cli.evaluation.controllers import setup_controller
from asrl_cli.evaluation.parallel import EvalJob
from asrl_cli.evaluation.runner import EpisodeRecord, episode_seeds, run_episodes, summarize


def _setup(job: EvalJob, render_mode: str | None = None):
    policy = None if job.policy is None else Path(job.policy)
    return setup_controller(
        job.scenario,
        list(job.overrides),
        job.gamma,
        job.od_cbf,
        policy,
        job.stochastic,
        job.nominal,
        render_mode,
    )


class Evaluation:
    """A controller on a scenario (`EvalJob`), set up once: `.compiled`, `.env`, `.label`.

    Building it loads and checks the scenario and the policy, so bad input is refused before
    any output is touched."""

    def __init__(self, job: EvalJob):
        self.job = job
        self.compiled, self.env, self.controller, self.label = _setup(job)

    def run(
        self,
        seed: int,
        episodes: int,
        workers: int = 1,
        backend: Backend = Backend.local,
        advance: Callable[[int], None] = lambda k: None,
    ) -> tuple[list[EpisodeRecord], dict]:
        """(records, summary) of `episodes` episodes from `seed`; workers > 1 or Ray spread
        them over processes, with the same results. `advance(k)`: k more episodes done."""
        seeds = episode_seeds(seed, episodes)
        if workers > 1 or backend is Backend.ray:
            from asrl_cli.evaluation.parallel import run_parallel

            records = run_parallel(self.job, seeds, workers, advance, backend)
        else:
            records = run_episodes(
                self.env,
                self.controller,
                seeds,
                self.job.options,
                on_episode=lambda _: advance(1),
            )
        summary = summarize(
            records,
            seed=seed,
            scenario_sha256=self.compiled.loaded.sha256,
            controller=self.label,
            domain_metrics=summary_metrics_of(self.env),
        )
        return records, summary

    def record(
        self,
        records: list[EpisodeRecord],
        folder: Path,
        advance: Callable[[int], None] = lambda k: None,
    ) -> None:
        """Videos of these evaluated episodes in `folder`, replayed from their seeds by a fresh
        env that renders and a fresh controller (a stochastic policy samples from the episode
        seed); raises ReplayMismatch if a replay differs from its record."""
        from asrl_cli.evaluation.record import record_episodes

        _, env, controller, _ = _setup(self.job, "rgb_array")
        try:
            record_episodes(
                env,
                controller,
                [(r.episode, r.seed) for r in records],
                folder,
                expected={r.episode: (r.length_steps, r.episode_return) for r in records},
                options=self.job.options,
                on_video=lambda _: advance(1),
            )
        finally:
            env.close()
