"""The `asrl` command line: thin wrappers that parse options, call the library, print with rich."""

from __future__ import annotations

import errno
import functools
import json
import shlex
import sys
import warnings
from contextlib import nullcontext
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from asrl_cli import outputs
from asrl_cli.envs.contract import summary_metrics_of
from asrl_cli.evaluation.backends import Backend, RayUnavailable
from asrl_cli.evaluation.controllers import setup_controller
from asrl_cli.scenario.errors import ScenarioError

app = typer.Typer(
    help="Adaptive safe multi-agent RL with adaptive control barrier functions.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()
err_console = Console(stderr=True)

SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set", help="Override a scenario key, e.g. --set world.n_agents=5 (repeatable)."
    ),
]


def report(text: str) -> None:
    """Error text goes to stderr unwrapped: one `file:line:col: path: message` per line."""
    sys.stderr.write(text.rstrip("\n") + "\n")


# Errors of the file system that are the user's to fix (a full disk, a read-only directory),
# not bugs: a message and exit code 2.
USER_OS_ERRNOS = frozenset(
    {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR}
)


def user_errors(fn):
    """Bad input is a message and exit code 2, never a traceback; Ctrl-C is exit code 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except ScenarioError as exc:
            report(str(exc))
            raise typer.Exit(2) from None
        except (ValueError, FileNotFoundError, FileExistsError, RayUnavailable) as exc:
            # ValueError includes refused policy files and mismatched spaces.
            report(f"error: {exc}")
            raise typer.Exit(2) from None
        except outputs.OutputError as exc:  # --out unusable, busy, or the disk full
            report(f"error: {exc}")
            raise typer.Exit(2) from None
        except OSError as exc:
            if exc.errno not in USER_OS_ERRNOS:
                raise
            if outputs.is_no_space(exc):
                exc = outputs.no_space(Path(exc.filename or "."), exc)
            report(f"error: {exc}")
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            report("interrupted")
            raise typer.Exit(130) from None

    return wrapper


def _invocation(name: str) -> str:
    """What holds an output, for the message of a second command on it."""
    return f"asrl {name}"


@app.command()
@user_errors
def validate(
    scenarios: Annotated[list[str], typer.Argument(help="Scenario files or shipped names.")],
    set_: SetOption = None,
) -> None:
    """Check scenario files: schema, expressions, models and barriers (all problems at once)."""
    from asrl_cli.envs.factory import compile_file

    failed = 0
    for name in scenarios:
        try:
            compiled = compile_file(name, set_ or [])
        except ScenarioError as exc:
            failed += 1
            report(str(exc))
            continue
        console.print(f"[green]ok[/green] {name} ({compiled.name})")
    if failed:
        raise typer.Exit(2)


track_app = typer.Typer(help="Race tracks: show, import, raceline.", no_args_is_help=True)
app.add_typer(track_app, name="track")


@track_app.command("show")
@user_errors
def track_show(
    track: Annotated[Path, typer.Argument(help="Track file (.yaml or centerline .csv).")],
    out: Annotated[Path, typer.Option(help="PNG to write.")] = Path("track.png"),
    margin: Annotated[float | None, typer.Option(help="Raceline boundary margin, m.")] = None,
) -> None:
    """Plot centerline, boundaries and the raceline coloured by speed."""
    from asrl_cli.worlds.track_commands import show_track

    with outputs.claim_file(out, command=_invocation("track show")):
        console.print(f"wrote {show_track(track, out, raceline_margin_m=margin)}")


@track_app.command("import")
@user_errors
def track_import(
    csv: Annotated[
        Path, typer.Argument(help="Centerline CSV: x_m, y_m, w_tr_right_m, w_tr_left_m")
    ],
    out: Annotated[Path, typer.Option(help="Track YAML to write.")],
    reverse: Annotated[bool, typer.Option(help="Drive the other way round.")] = False,
    scale: Annotated[
        float,
        typer.Option(help="Multiply every length, e.g. 0.1: a full-scale circuit at F1TENTH size."),
    ] = 1.0,
    units: Annotated[str, typer.Option(help="Unit of the file: m, cm, mm, km, ft, in.")] = "m",
    smooth: Annotated[
        str, typer.Option(help="Noise level of the points in m for the smoothing fit, or auto.")
    ] = "auto",
    tolerance: Annotated[
        float | None,
        typer.Option(
            help="Largest distance of a point from the fit, m (default 10 % of the width)."
        ),
    ] = None,
    narrow: Annotated[
        bool, typer.Option(help="Narrow widths that would fold their boundary at sharp corners.")
    ] = True,
    raceline: Annotated[
        Path | None, typer.Option(help="Raceline to race on: F1TENTH 7-column or TUM x,y CSV.")
    ] = None,
) -> None:
    """Import a centerline CSV (commas or semicolons, # comments) as a track file, fitted by a
    smoothing spline within a tolerance of the points."""
    from asrl_cli.worlds.track_commands import import_track

    try:
        noise = None if smooth == "auto" else float(smooth)
    except ValueError:
        raise ValueError(f"--smooth must be a number of metres or auto, got {smooth!r}") from None
    with outputs.claim_file(out, command=_invocation("track import")):
        summary = import_track(
            csv,
            out,
            reverse=reverse,
            scale=scale,
            units=units,
            noise_m=noise,
            tolerance_m=tolerance,
            narrow=narrow,
            raceline=raceline,
        )
    console.print(
        f"wrote {out}: {summary['length_m']:.1f} m, min radius {summary['min_radius_m']:.2f} m;"
        f" fit: noise {summary['fit_noise_m']:.3g} m, max deviation"
        f" {summary['fit_max_deviation_m']:.3g} m (tolerance {summary['fit_tolerance_m']:.3g} m)"
        + (
            f", narrowed over {summary['fit_narrowed_length_m']:.1f} m by up to"
            f" {summary['fit_narrowed_max_m']:.3g} m"
            if summary["fit_narrowed_length_m"] > 0
            else ""
        )
        + (f"; raceline from {summary['raceline']}" if summary["raceline"] else ""),
        markup=False,
        soft_wrap=True,
    )


@track_app.command("raceline")
@user_errors
def track_raceline(
    track: Annotated[Path, typer.Argument(help="Track file.")],
    margin: Annotated[float, typer.Option(help="Boundary margin, m.")] = 0.355,
    out: Annotated[Path | None, typer.Option(help="7-column raceline CSV to write.")] = None,
) -> None:
    """Minimum-curvature raceline (osqp) and its velocity profile."""
    from asrl_cli.worlds.track_commands import compute_raceline

    claim = nullcontext() if out is None else outputs.claim_file(out, command="asrl track raceline")
    with claim:
        summary = compute_raceline(track, margin_m=margin, out_csv=out)
    for key, value in summary.items():
        console.print(f"  {key}: {value}", markup=False)


@app.command()
def schema() -> None:
    """Print the JSON Schema of scenario files (for editor completion and validation)."""
    from asrl_cli.scenario.schema import Scenario

    sys.stdout.write(json.dumps(Scenario.model_json_schema(), indent=2) + "\n")


@app.command()
@user_errors
def docs(
    out: Annotated[Path, typer.Option(help="Where to write the DSL reference.")] = Path(
        "docs/dsl.md"
    ),
    check: Annotated[bool, typer.Option(help="Exit 1 if the file is not up to date.")] = False,
) -> None:
    """Generate the DSL reference (docs/dsl.md) from the schema."""
    from asrl_cli.scenario.docgen import generate

    text = generate()
    if check:
        if not out.is_file() or out.read_text() != text:
            report(f"{out} is out of date: run `asrl docs --out {out}`")
            raise typer.Exit(1)
        return
    with outputs.claim_file(out, command=_invocation("docs")):
        outputs.write_text(out, text)
    console.print(f"wrote {out}")


@app.command(name="compile")
@user_errors
def compile_cmd(scenario: str, set_: SetOption = None) -> None:
    """Show the compiled model: states, inputs, barriers (symbolic), QP size, control affinity."""
    from asrl_cli.envs.factory import compile_file, env_from_compiled

    compiled = compile_file(scenario, set_ or [])
    model = compiled.model
    console.print(f"[bold]{compiled.name}[/bold]  sha256 {compiled.loaded.sha256[:16]}")
    t = Table(title="dynamics", show_lines=False)
    for col in ("state", "input", "params", "integrator", "dt_s"):
        t.add_column(col)
    t.add_row(
        ", ".join(f"{k}[{v}]" for k, v in model.state.sizes.items()),
        ", ".join(f"{k}[{v}]" for k, v in model.input.sizes.items()),
        ", ".join(
            f"{k}={v:g}" for k, v in zip(model.param_names, model.param_defaults, strict=True)
        ),
        model.integrator,
        f"{model.dt_s:g}",
    )
    console.print(t)
    for name, text in model.ode_text.items():
        console.print(f"  d{name}/dt = {text}", markup=False)
    described = env_from_compiled(compiled).describe()
    bt = Table(title="barriers")
    for col in ("name", "group", "per", "QP rows", "casadi nodes", "h(f(x, u)) affine in u"):
        bt.add_column(col)
    for b, rows in zip(compiled.ego_plan.barriers, described.rows_per_barrier, strict=True):
        affine = "yes: rows are exact" if b.affine_in_u else "no: linearised (see sqp_iterations)"
        nodes = str(b.value_fn.n_nodes())
        per = "neighbour" if b.pairwise else ("obstacle" if b.per_obstacle else "ego")
        bt.add_row(b.name, b.group, per, str(rows), nodes, affine)
    console.print(bt)
    for b in compiled.ego_plan.barriers:
        params = ", ".join(
            f"{k}={v:g}" for k, v in zip(b.param_names, b.param_defaults, strict=True)
        )
        order = f"   order {b.order}: rows of psi_{b.order - 1}" if b.order > 1 else ""
        console.print(f"  {b.name}: h = {b.h_text}   [{params}]{order}", markup=False)
        for name, text in b.where_text.items():
            console.print(f"      {name} = {text}", markup=False)
    ck = compiled.spec.safety.class_k
    for group, form in compiled.forms.items():
        console.print(f"  class-K of group {group}: alpha(h) = {form.text}", markup=False)
    qp = described.qp_variables
    console.print(
        f"safety QP: {sum(qp.values())} variables (u {qp['u']}, gamma {qp['gamma']}, "
        f"slack {qp['slack']}), {described.qp_constraints} constraint rows; gamma {ck.gamma}"
        f"{'' if ck.value is None else f' = {ck.value}'}, range {list(ck.range)}; "
        f"infeasible -> {compiled.spec.safety.infeasible.policy}"
    )
    console.print(
        f"env: observation {described.observation_size}, action heads {described.action_heads}"
    )


PolicyOption = Annotated[Path | None, typer.Option(help="A trained policy file (.pt).")]
GammaOption = Annotated[float | None, typer.Option(help="Fixed gamma (S-CBF).")]
OdOption = Annotated[float | None, typer.Option("--od-cbf", help="OD-CBF with this nominal gamma.")]
NominalOption = Annotated[
    str | None,
    typer.Option(help="Racing: the ego's built-in low level, local_plan or lattice (ablation)."),
]
BackendOption = Annotated[
    Backend,
    typer.Option(
        help="Where the work runs: local worker processes, or Ray tasks (the cluster at "
        "RAY_ADDRESS, else a local Ray of --workers CPUs; pip install 'asrl\\[ray]'). "
        "The results do not depend on it."
    ),
]


def _check_backend(backend: Backend) -> None:
    """Refuse `--backend ray` without Ray before anything runs (exit 2)."""
    if backend is Backend.ray:
        from asrl_cli.evaluation.backends import require_ray

        require_ray()


@app.command(name="eval")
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
    _check_backend(backend)
    need = RESULT_BYTES_PER_EPISODE * episodes + VIDEO_BYTES * record
    claim = (
        nullcontext()
        if out is None
        else outputs.claim_dir(out, command=_invocation("eval"), need_bytes=need)
    )
    target: outputs.Claim | None = None
    try:
        with claim as target:
            _evaluate(
                target,
                scenario,
                list(set_ or []),
                gamma,
                od_cbf,
                policy,
                stochastic,
                nominal,
                episodes,
                seed,
                n_agents,
                n_opponents,
                workers,
                backend,
                record,
            )
    except KeyboardInterrupt:
        left = "" if target is None else f"; {target.describe()}"
        if target is not None and target.outcome == "incomplete":
            left += f": {', '.join(RESULT_FILES)} there, if any, are from an earlier run"
        report(f"interrupted: no results were written{left}")
        raise typer.Exit(130) from None


def _evaluate(
    target: outputs.Claim | None,
    scenario: str,
    overrides: list[str],
    gamma: float | None,
    od_cbf: float | None,
    policy: Path | None,
    stochastic: bool,
    nominal: str | None,
    episodes: int,
    seed: int,
    n_agents: int | None,
    n_opponents: int | None,
    workers: int,
    backend: Backend,
    record: int,
) -> None:
    """`asrl eval` once OUT is held: the episodes, the table, then OUT's files staged and
    published together (OUT is marked incomplete from the first episode until they are in)."""
    from asrl_cli.evaluation.runner import (
        RESULT_FILES,
        episode_seeds,
        run_episodes,
        summarize,
        write_results,
    )

    compiled, env, controller, label = setup_controller(
        scenario, overrides, gamma, od_cbf, policy, stochastic, nominal
    )
    seeds = episode_seeds(seed, episodes)
    options = {
        k: v for k, v in (("n_agents", n_agents), ("n_opponents", n_opponents)) if v is not None
    } or None
    if target is not None:
        target.begin(f"{', '.join(RESULT_FILES)} here, if any, are from an earlier run.")
    with _progress() as progress:
        task = progress.add_task(f"eval {compiled.name}", total=episodes)
        if workers > 1 or backend is Backend.ray:
            from asrl_cli.evaluation.parallel import EvalJob, run_parallel

            job = EvalJob(
                scenario,
                tuple(overrides),
                gamma,
                od_cbf,
                None if policy is None else str(policy),
                stochastic,
                nominal,
                options,
            )
            records = run_parallel(
                job, seeds, workers, lambda k: progress.advance(task, k), backend
            )
        else:
            records = run_episodes(
                env, controller, seeds, options, on_episode=lambda _: progress.advance(task)
            )
    summary = summarize(
        records,
        seed=seed,
        scenario_sha256=compiled.loaded.sha256,
        controller=label,
        domain_metrics=summary_metrics_of(env),
    )
    _print_summary(summary, title=f"{compiled.name}: {label}")
    if target is None:
        return
    out = target.path
    stage = target.staging()
    write_results(stage, records, summary)
    if record:
        from asrl_cli.evaluation.record import VIDEOS, ReplayMismatch, record_episodes

        # A fresh env that renders and a fresh controller (a stochastic policy samples from
        # the episode seed): the episodes replay as they were evaluated; record_episodes
        # checks that.
        _, env, controller, _ = setup_controller(
            scenario, overrides, gamma, od_cbf, policy, stochastic, nominal, "rgb_array"
        )
        wanted = records[:record]
        with _progress() as progress:
            task = progress.add_task("  videos", total=len(wanted))
            try:
                record_episodes(
                    env,
                    controller,
                    [(r.episode, r.seed) for r in wanted],
                    stage / VIDEOS,
                    expected={r.episode: (r.length_steps, r.episode_return) for r in wanted},
                    options=options,
                    on_video=lambda _: progress.advance(task),
                )
            except ReplayMismatch as exc:
                report(f"error: {exc}")
                raise typer.Exit(1) from None
            finally:
                env.close()
    target.publish(replaces=RESULT_FILES)
    target.finish()
    console.print(f"wrote {out / 'summary.json'} and {out / 'episodes.csv'}")
    if record:
        console.print(f"wrote {len(records[:record])} videos in {out / VIDEOS}")


@app.command()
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

    with outputs.claim_file(out, command=_invocation("render"), need_bytes=VIDEO_BYTES):
        _, env, controller, label = setup_controller(
            scenario, list(set_ or []), gamma, od_cbf, policy, False, nominal, "rgb_array"
        )
        summary = record_episode(env, controller, episode_seeds(seed, 1)[0], out)
    console.print(
        f"wrote {summary['path']}: {summary['frames']} frames, return {summary['return']:.3f}, "
        f"{'collision' if summary['collision'] else 'no collision'} ({label})"
    )


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
    )


def _print_summary(summary: dict, title: str) -> None:
    t = Table(title=title)
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_column("95% CI", justify="right")
    for key, value in summary.items():
        if key.endswith("_ci95") or key in ("controller", "scenario_sha256", "versions"):
            continue
        ci = summary.get(f"{key}_ci95")
        ci_text = f"[{ci[0]:.3f}, {ci[1]:.3f}]" if ci else ""
        t.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value), ci_text)
    console.print(t)


@app.command()
@user_errors
def train(
    scenario: Annotated[str | None, typer.Argument(help="Scenario file or shipped name.")] = None,
    steps: Annotated[int | None, typer.Option(help="training.total_steps (env steps).")] = None,
    seed: Annotated[int | None, typer.Option(help="training.seed.")] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the run in this directory.")] = None,
    runs: Annotated[Path, typer.Option(help="Where new run directories go.")] = Path("runs"),
    progress: Annotated[bool, typer.Option(help="Live progress display.")] = True,
    set_: SetOption = None,
) -> None:
    """Train a policy with the scenario's `training:` block: ASRL (PPO + PID-Lagrangian) by
    default, a safe-RL baseline with --set training.algorithm.name=ppo_lag (cppo_pid, ipo,
    ppo_saute, cpo, ddpg_lag, td3_lag)."""
    from asrl_cli.rl import session
    from asrl_cli.scenario.loader import OptionOverride

    try:
        if resume is not None:
            if scenario is not None or set_:
                raise ValueError(
                    "--resume continues a run with its own scenario: give no other one"
                )
            result = session.resume(resume, total_steps=steps, progress=progress)
        else:
            if scenario is None:
                raise ValueError("give a scenario to train, or --resume RUN_DIR")
            overrides = list(set_ or [])
            if steps is not None:
                overrides.append(
                    OptionOverride(f"training.total_steps={steps}", f"--steps {steps}")
                )
            if seed is not None:
                overrides.append(OptionOverride(f"training.seed={seed}", f"--seed {seed}"))
            result = session.start(scenario, overrides, runs, progress=progress)
    except session.TrainingStopped as stop:
        _report_stopped_training(stop)
        raise typer.Exit(130 if stop.interrupted else 2) from None
    best = result.best_eval or {}
    ret, cost = best.get("return_mean", float("nan")), best.get("cost_mean", float("nan"))
    console.print(
        f"run {result.run_dir}: {result.global_step} steps in {result.wall_s:.0f} s, "
        f"lambda {result.final_lambda:.3g}; best evaluation return {ret:.3f}, cost {cost:.3f}"
    )
    console.print(f"policy: {result.best_checkpoint or result.last_checkpoint}")


def _report_stopped_training(stop) -> None:
    """Where a stopped training's checkpoint is, and the command that continues it."""
    resume = shlex.join(["asrl", "train", "--resume", str(stop.run_dir)])
    checkpoint = stop.checkpoint()
    if checkpoint is None:
        where = (
            f"no checkpoint yet in {stop.run_dir} (the first update had not finished); "
            "resuming starts the run again in the same directory"
        )
    else:
        path, update, steps = checkpoint
        where = (
            f"the last checkpoint is {path} (update {update}, {steps:,} steps; policy "
            f"{path.with_name('last.pt')}); at most the update in progress is lost"
        )
    prefix = "interrupted" if stop.interrupted else f"error: {stop.reason}"
    report(f"{prefix}: {where}\nresume with:\n  {resume}")


@app.command(name="train-grid")
@user_errors
def train_grid(
    scenarios: Annotated[list[str], typer.Argument(help="Scenario files or shipped names.")],
    algorithms: Annotated[
        str, typer.Option(help="Comma-separated training.algorithm.name values.")
    ] = "asrl",
    seeds: Annotated[str, typer.Option(help="Comma-separated seeds.")] = "0",
    out: Annotated[
        Path, typer.Option(help="Grid directory (OUT/<scenario>/<algo>/s<seed>).")
    ] = Path("runs/train_grid"),
    steps: Annotated[int | None, typer.Option(help="training.total_steps of every run.")] = None,
    workers: Annotated[int, typer.Option(min=1, help="Runs at once (one process each).")] = 1,
    backend: BackendOption = Backend.local,
    set_: SetOption = None,
) -> None:
    """Train algorithms x seeds x scenarios as resumable cells: a finished run is not rerun,
    an interrupted one resumes from its checkpoint."""
    from asrl_cli.rl.train_grid import TrainCellsFailed, build_cells, run_train_grid

    _check_backend(backend)
    names = [a.strip() for a in algorithms.split(",") if a.strip()]
    try:
        seed_list = [int(x) for x in seeds.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--seeds {seeds!r}: expected integers, e.g. 0,1,2") from None
    cells = build_cells(scenarios, names, seed_list, list(set_ or []), steps)
    table = Table(title=f"train-grid {out}")
    for col in ("scenario", "algorithm", "seed", "steps", "best return", "best cost", "run"):
        table.add_column(col, justify="right" if col in ("seed", "steps") else "left")

    def on_cell(result) -> None:
        state = "trained" if result.ran else "already done"
        console.print(f"{state}: {result.run_dir} ({result.done.get('steps')} steps)")

    try:
        results = run_train_grid(cells, out, workers, backend.value, on_cell)
    except TrainCellsFailed as exc:
        for path, text in exc.failures:
            report(f"error: {path}: {text.splitlines()[0]}")
        raise typer.Exit(1) from None
    for r in results:
        best = r.done.get("best_eval") or {}
        table.add_row(
            r.cell.scenario,
            r.cell.algorithm,
            str(r.cell.seed),
            str(r.done.get("steps")),
            f"{best.get('return_mean', float('nan')):.3f}",
            f"{best.get('cost_mean', float('nan')):.3f}",
            str(r.run_dir),
        )
    console.print(table)


@app.command()
@user_errors
def ship(
    run: Annotated[Path, typer.Argument(help="Training run directory.")],
    name: Annotated[str, typer.Option(help="File name in policies/.")],
    scenario: Annotated[str, typer.Option(help="Scenario to evaluate on.")],
    gammas: Annotated[
        str, typer.Option(help="Fixed gammas to compare with.")
    ] = "0.1,0.3,0.5,0.7,0.9",
    episodes: int = 100,
    seed: int = 0,
    command: Annotated[str, typer.Option(help="The training command, for the card.")] = "",
) -> None:
    """Copy a run's best policy to policies/ with its card, curves and a fixed-gamma comparison."""
    from asrl_cli.evaluation.ship import ship as ship_policy

    values = [float(g) for g in gammas.split(",") if g.strip()]
    dest = Path("policies")
    need = sum(p.stat().st_size for p in run.glob("checkpoints/*.pt") if p.is_file())
    with outputs.claim_file(
        dest / f"{name}.pt", command=_invocation("ship"), need_bytes=need, label="--name"
    ):
        target = ship_policy(
            run, name, scenario, values, episodes, seed, command or f"asrl train {scenario}", dest
        )
    console.print(f"wrote {target} and its card {target.with_suffix('.md')}")


@app.command()
@user_errors
def plot(
    runs: Annotated[list[Path], typer.Argument(help="Training run directories.")],
    out: Annotated[Path, typer.Option(help="PNG to write.")] = Path("curves.png"),
) -> None:
    """Learning curves (return, cost with the limit, lambda, gamma) of training runs."""
    from asrl_cli.evaluation.plots import plot_runs

    with outputs.claim_file(out, command=_invocation("plot")):
        console.print(f"wrote {plot_runs(runs, out)}")


@app.command()
@user_errors
def bench(
    scenario: str,
    agents: Annotated[str, typer.Option(help="Comma-separated robot counts.")] = "3,5,7,10",
    steps: Annotated[int, typer.Option(min=10, help="RL steps per robot count.")] = 300,
    gamma: float = 0.5,
    od_cbf: Annotated[
        bool, typer.Option("--od-cbf", help="OD-CBF with --gamma as its nominal value.")
    ] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print machine-readable figures.")
    ] = False,
    set_: SetOption = None,
) -> None:
    """Measure env speed: RL step and env step time, ego QP solve time, per robot count."""
    from asrl_cli.evaluation.bench import bench_scenario

    counts = [int(a) for a in agents.split(",") if a.strip()]
    rows = bench_scenario(scenario, counts, steps, gamma, set_ or [], od_cbf)
    if as_json:
        main_row = next((r for r in rows if r["n_agents"] == 5), rows[0])
        sys.stdout.write(json.dumps({**main_row, "per_agent_count": rows}, indent=2) + "\n")
        return
    label = f"OD-CBF, nominal gamma {gamma}" if od_cbf else f"gamma {gamma}"
    t = Table(title=f"asrl bench {scenario} ({label})")
    # Short headers, so that the table fits 80 columns; --json has the full key names.
    for col in (
        "agents",
        "RL step ms",
        "p95",
        "env step ms",
        "QP µs",
        "QP p95",
        "no QP",
        "RL steps/s",
        "h<0",
    ):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(
            str(r["n_agents"]),
            f"{r['rl_step_ms_median']:.3f}",
            f"{r['rl_step_ms_p95']:.3f}",
            f"{r['env_step_ms_median']:.3f}",
            f"{r['qp_solve_us_median']:.1f}",
            f"{r['qp_solve_us_p95']:.1f}",
            f"{r['qp_skip_rate']:.2f}",
            f"{r['rl_steps_per_s']:.0f}",
            f"{r['h_negative_rate']:.2f}",
        )
    console.print(t)
    console.print(
        "median and p95 per RL step; env step: one simulation (navigation) or control "
        "(racing) step; QP: the ego's solves, 'no QP' the share of filter calls whose nominal "
        "input was safe; h<0: share of RL steps ending with a negative ego barrier"
    )


VaryOption = Annotated[
    list[str] | None,
    typer.Option(
        "--vary",
        help="Vary a scenario key: KEY=V1,V2,... or a range KEY=A..B (integers) or "
        "KEY=A..B:STEP. Repeatable: the values are crossed.",
    ),
]
WorkersOption = Annotated[
    int,
    typer.Option(min=1, help="Worker processes (1: this process); results do not depend on it."),
]
CellsRecordOption = Annotated[
    int,
    typer.Option(
        min=0,
        help="GIFs of the first N episodes of each cell, with the gamma trace, in "
        "OUT/cells/<cell_id>/videos/ (replayed from their seeds: the numbers do not change; "
        "complete cells only record their missing videos).",
    ),
]
CellsOutOption = Annotated[
    Path, typer.Option(help="Output directory; running the same command again resumes it.")
]


def _command_text(name: str, *parts: tuple[str, object]) -> str:
    """The command line that reproduces a grid or sweep, for its markdown page."""
    import shlex

    words = ["asrl", name]
    for flag, value in parts:
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            if v is None or v is False:
                continue
            words += [flag] if flag.startswith("-") else []
            words += [] if v is True else [str(v)]
    return shlex.join(words)


def _run_cells_with_progress(run, out: Path):
    """Run cells under a progress bar; failed cells are a message and exit code 1 (2 for a
    full disk: the user's to fix). OUT stays marked incomplete either way."""
    import time

    from asrl_cli.evaluation.cells import CellsFailed

    start = time.perf_counter()
    marked = f"{out} is marked incomplete ({out / outputs.INCOMPLETE})"
    try:
        with _progress() as progress:
            results = run(progress)
    except CellsFailed as exc:
        if exc.no_space is not None:
            report(
                f"error: {exc.no_space}\n{marked}; the finished cells are kept: run the same "
                "command again to finish"
            )
            raise typer.Exit(2) from None
        report(
            f"error: {exc}\n(tracebacks in {out / 'cells'}/<cell_id>.error.txt; {marked}; the "
            "finished cells are kept: run the same command again to retry the others)"
        )
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        report(
            f"interrupted: {marked}; the finished cells are kept in {out / 'cells'}: run the "
            "same command again to resume"
        )
        raise typer.Exit(130) from None
    once = list({r.cell_id: r for r in results}.values())
    ran = sum(r.ran for r in once)
    videos = sum(len(r.videos) for r in once)
    shown = f"; {videos} videos in {out / 'cells'}/<cell_id>/videos" if videos else ""
    console.print(
        f"{len(once)} cells: {ran} run, {len(once) - ran} reused from {out / 'cells'}{shown} "
        f"({time.perf_counter() - start:.1f} s)"
    )
    return results


@app.command()
@user_errors
def grid(
    scenario: Annotated[str, typer.Argument(help="Scenario file or shipped name.")],
    out: CellsOutOption,
    gammas: Annotated[int, typer.Option(min=1, help="Gammas per fixed-gamma family.")] = 10,
    gamma_range: Annotated[
        str | None,
        typer.Option("--range", help="LOW,HIGH of the gammas (default: the scenario's range)."),
    ] = None,
    vary: VaryOption = None,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per cell.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of every cell (the same episodes).")] = 0,
    policy: PolicyOption = None,
    nominal: NominalOption = None,
    workers: WorkersOption = 1,
    backend: BackendOption = Backend.local,
    record: CellsRecordOption = 0,
    set_: SetOption = None,
) -> None:
    """The gamma ablation: S-CBF and OD-CBF at evenly spaced gammas, per --vary setting, next
    to the adaptive policy; OUT/results.csv, summary.md, ablation.png."""
    _check_backend(backend)
    with _claim_cells(out, "grid", episodes, record) as target:
        _grid(
            target,
            scenario,
            gammas,
            gamma_range,
            vary,
            episodes,
            seed,
            policy,
            nominal,
            workers,
            backend,
            record,
            list(set_ or []),
        )


def _claim_cells(out: Path, name: str, episodes: int, record: int):
    """Hold a grid's or sweep's OUT; the first write asked of its disk is one cell."""
    from asrl_cli.evaluation.record import VIDEO_BYTES
    from asrl_cli.evaluation.runner import RESULT_BYTES_PER_EPISODE

    need = RESULT_BYTES_PER_EPISODE * episodes + VIDEO_BYTES * record
    return outputs.claim_dir(out, command=_invocation(name), need_bytes=need)


def _begin_cells(target: outputs.Claim, cells) -> None:
    """Mark OUT incomplete once every cell's scenario and policy loaded (a typo in an override
    or a damaged policy leaves OUT untouched)."""
    from asrl_cli.evaluation.cells import cell_ids

    cell_ids(cells)
    target.begin(
        "The cells under cells/ are complete (each is written whole); the tables and figures "
        "here, if any, are from an earlier run."
    )


def _grid(
    target: outputs.Claim,
    scenario: str,
    gammas: int,
    gamma_range: str | None,
    vary: list[str] | None,
    episodes: int,
    seed: int,
    policy: Path | None,
    nominal: str | None,
    workers: int,
    backend: Backend,
    record: int,
    overrides: list[str],
) -> None:
    """`asrl grid` once OUT is held."""
    from asrl_cli.evaluation import grid as grid_lib
    from asrl_cli.evaluation.vary import parse_varies

    out = target.path
    varies = parse_varies(vary)
    span = grid_lib.parse_range(gamma_range) if gamma_range else None
    values = grid_lib.gamma_values(scenario, gammas, span, overrides)
    entries = grid_lib.build_grid(
        scenario, values, varies, episodes, seed, policy, nominal, overrides
    )
    _begin_cells(target, [e.cell for e in entries])
    results = _run_cells_with_progress(
        lambda progress: grid_lib.run_grid(entries, out, workers, progress, record, backend), out
    )
    command = _command_text(
        "grid",
        ("", scenario),
        ("--gammas", gammas),
        ("--range", gamma_range),
        ("--vary", list(vary or [])),
        ("--episodes", episodes),
        ("--seed", seed),
        ("--policy", policy),
        ("--nominal", nominal),
        ("--set", overrides),
        ("--out", out),
    )
    meta = {
        "scenario": scenario,
        "gammas": values,
        "vary": [v.key for v in varies],
        "episodes": episodes,
        "seed": seed,
        "policy": str(policy) if policy else None,
        "nominal": nominal,
        "overrides": overrides,
        "command": command,
    }
    rows = grid_lib.result_rows(entries, results)
    paths = grid_lib.write_outputs(out, rows, meta)
    target.finish()
    metrics = grid_lib.grid_metrics(rows)
    from asrl_cli.evaluation.tables import title

    for setting, lines in grid_lib.summary_tables(rows, metrics).items():
        t = Table(title=f"{scenario}: {setting}")
        t.add_column("method")
        for m in metrics:
            t.add_column(title(m), justify="right")
        for line in lines:
            t.add_row(*line)
        console.print(t)
    console.print("wrote " + ", ".join(str(p) for p in paths.values()))


@app.command()
@user_errors
def sweep(
    policy: Annotated[Path, typer.Option(help="The trained policy (.pt).")],
    scenario: Annotated[str, typer.Option(help="Scenario file or shipped name.")],
    vary: Annotated[
        str, typer.Option(help="The swept key: KEY=V1,V2,... or KEY=A..B or KEY=A..B:STEP.")
    ],
    out: CellsOutOption,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per cell.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of every cell (the same episodes).")] = 0,
    gamma: Annotated[
        list[float] | None,
        typer.Option("--gamma", help="Also a fixed-gamma S-CBF baseline (repeatable)."),
    ] = None,
    nominal: NominalOption = None,
    workers: WorkersOption = 1,
    backend: BackendOption = Backend.local,
    record: CellsRecordOption = 0,
    set_: SetOption = None,
) -> None:
    """Generalisation: the policy (and fixed-gamma baselines) over the values of one scenario
    key; OUT/sweep.csv, sweep.md, generalization.png."""
    from asrl_cli.evaluation import sweep as sweep_lib
    from asrl_cli.evaluation.vary import parse_vary

    _check_backend(backend)
    varied = parse_vary(vary)
    gammas = list(gamma or [])
    for g in gammas:
        if not 0 < g <= 1:
            raise ValueError(f"--gamma {g}: a fixed gamma must be in (0, 1]")
    overrides = list(set_ or [])
    with _claim_cells(out, "sweep", episodes, record) as target:
        entries = sweep_lib.build_sweep(
            policy, scenario, varied, episodes, seed, gammas, nominal, overrides
        )
        _sweep(
            target,
            entries,
            policy,
            scenario,
            vary,
            varied,
            episodes,
            seed,
            gammas,
            nominal,
            workers,
            backend,
            record,
            overrides,
        )


def _sweep(
    target: outputs.Claim,
    entries,
    policy: Path,
    scenario: str,
    vary: str,
    varied,
    episodes: int,
    seed: int,
    gammas: list[float],
    nominal: str | None,
    workers: int,
    backend: Backend,
    record: int,
    overrides: list[str],
) -> None:
    """`asrl sweep` once OUT is held and its cells are built."""
    from asrl_cli.evaluation import sweep as sweep_lib
    from asrl_cli.evaluation.tables import fmt, headline_metrics, title

    out = target.path
    _begin_cells(target, [e.cell for e in entries])
    results = _run_cells_with_progress(
        lambda progress: sweep_lib.run_sweep(entries, out, workers, progress, record, backend),
        out,
    )
    command = _command_text(
        "sweep",
        ("--policy", policy),
        ("--scenario", scenario),
        ("--vary", vary),
        ("--episodes", episodes),
        ("--seed", seed),
        ("--gamma", gammas),
        ("--nominal", nominal),
        ("--set", overrides),
        ("--out", out),
    )
    meta = {
        "scenario": scenario,
        "key": varied.key,
        "values": list(varied.values),
        "episodes": episodes,
        "seed": seed,
        "policy": str(policy),
        "gammas": gammas,
        "nominal": nominal,
        "overrides": overrides,
        "command": command,
    }
    rows = sweep_lib.result_rows(entries, results, varied.key)
    paths = sweep_lib.write_outputs(out, rows, meta, policy)
    target.finish()
    metrics = headline_metrics(rows[0], rank=True)
    t = Table(title=f"sweep {varied.key} on {scenario}")
    for col in (varied.key, "controller", *(title(m) for m in metrics)):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(r["value"], r["controller"], *(fmt(m, r.get(m)) for m in metrics))
    console.print(t)
    console.print("wrote " + ", ".join(str(p) for p in paths.values()))


@app.command(name="report")
@user_errors
def report_cmd(
    dirs: Annotated[
        list[Path], typer.Argument(help="Grid, sweep, eval or training run directories.")
    ],
    out: Annotated[Path, typer.Option(help="Report directory.")] = Path("report"),
) -> None:
    """One markdown report (OUT/index.md) with the tables and figures of grids and sweeps and
    the learning curves of training runs."""
    from asrl_cli.evaluation.report import build_report, detect

    with outputs.claim_dir(out, command=_invocation("report")) as target:
        for directory in dirs:
            detect(directory)  # bad inputs leave OUT untouched
        target.begin("The report's pages and figures here may be partly old, partly new.")
        index = build_report(dirs, out)
        target.finish()
    console.print(f"wrote {index}")


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """asrl's own warnings are messages for people: `warning: ...` on stderr."""
    from asrl_cli.rl.checkpoint import UnsealedFileWarning

    if issubclass(category, UnsealedFileWarning):
        report(f"warning: {message}")
    else:
        _default_show_warning(message, category, filename, lineno, file, line)


_default_show_warning = warnings.showwarning


def main() -> None:
    warnings.showwarning = _show_warning
    app()


if __name__ == "__main__":
    main()
