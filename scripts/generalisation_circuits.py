"""Per-circuit generalisation (issue 11, beyond the paper): a racing policy and S-CBF gamma 0.5
on every circuit of `../shared/tracks` beside the repository, at F1TENTH scale.

    nice -n 10 python scripts/generalisation_circuits.py [--policy policies/racing_2opp.pt]
        [--episodes 100] [--seed 0] [--workers 2] [--out docs/results/circuits]
        [--circuits f1tenth/IMS,asrl_paper/General1,...]

The paper trains and tests on one track. This races the policy (trained on `general`) and the
fixed-gamma S-CBF baseline on each circuit the repository never saw: the F1TENTH ones and the
paper's General1 as they are, the full-scale TUM ones at 0.2 (`Circuit.racing_scale`), each
with its minimum-curvature raceline (as tests/test_circuits.py races them).

The circuits stay out of the repository: OUT/tracks/ gets one small track file per circuit
whose `import:` names the shared centerline (relative to it) and the scale, so the circuit is
imported each time it is read. The evaluation is one `asrl sweep` over `world.track` (the cells
machinery: the same seeds for every cell, resumable), so OUT/sweep.csv and sweep.md record every
row with its command and asrl_cli/evaluation/drift.py (tests/test_recorded_results.py) reruns
them wherever the track data sits beside the checkout. (The rows are in sweep.csv, not
results.csv: drift reads a results.csv as an `asrl grid` table.) This script then writes
OUT/summary.md, the per-circuit table (outcomes, the paper's win rate, mean rank per circuit and
controller), and OUT/circuits.png.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's asrl_cli, also when run as a file

from asrl_cli.evaluation.tables import read_csv  # noqa: E402
from asrl_cli.provenance import describe, provenance  # noqa: E402
from asrl_cli.worlds.circuits import Circuit, find_circuits  # noqa: E402

SHARED = ROOT.parent / "shared" / "tracks"
GAMMA = 0.5
# The outcomes of a racing episode (envs/racing.py OUTCOMES), exactly one per episode.
OUTCOME_COLUMNS = {
    "won_rate": "won",
    "finished_not_first_rate": "finished, not first",
    "crashed_car_rate": "crashed (car)",
    "crashed_wall_rate": "crashed (wall)",
    "timed_out_rate": "timed out",
}
COLORS = ("#55a868", "#8c8c8c", "#c44e52", "#8172b2", "#dd8452")


def shown(path: Path) -> str:
    """A path as the recorded commands name it: relative to the checkout where it is inside."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path.resolve())


def circuit_file(circuit: Circuit, folder: Path) -> Path:
    """A track file that imports the circuit's centerline at its racing scale when read."""
    name = circuit.name if circuit.layout == "f1tenth" else f"{circuit.name}_tum"
    path = folder / f"{circuit.label.replace('/', '_')}.yaml"
    source = os.path.relpath(circuit.centerline.resolve(), folder.resolve())
    path.write_text(
        "asrl_track: 1\n"
        f"name: {name}\n"
        f"description: {circuit.label} of ../shared/tracks, imported when read (not in the"
        " repository)\n"
        f"import: {{centerline: {source}, scale: {circuit.racing_scale:g}}}\n"
    )
    return path


def sweep_command(args: argparse.Namespace, tracks: list[Path]) -> list[str]:
    values = ",".join(shown(t) for t in tracks)
    return [
        *("asrl", "sweep", "--policy", shown(Path(args.policy)), "--scenario", args.scenario),
        *("--vary", f"world.track={values}", "--gamma", f"{GAMMA:g}"),
        *("--episodes", str(args.episodes), "--seed", str(args.seed)),
        *("--workers", str(args.workers), "--out", shown(Path(args.out))),
    ]


def run_sweep(command: list[str]) -> None:
    """The sweep through the CLI of this checkout (so it records its own command)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cli = [sys.executable, "-m", "asrl_cli.cli", *command[1:]]
    done = subprocess.run(cli, cwd=ROOT, env=env, check=False)
    if done.returncode != 0:
        raise SystemExit(f"asrl sweep failed (exit {done.returncode})")


def tick(label: str) -> str:
    """A circuit's short name; full-scale TUM ones marked (two share an F1TENTH one's name)."""
    folder, _, name = label.rpartition("/")
    return f"{name} (TUM)" if folder == "tumftm" else name


def summary_markdown(rows: list[dict], names: dict[str, str], meta: dict) -> str:
    """The per-circuit table; `names`: swept value (track file) -> circuit label."""
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    pct = lambda x: f"{x:.2f}"  # noqa: E731
    lines = [
        "# Generalisation across circuits (issue 11, beyond the paper)",
        "",
        f"The policy `{meta['policy']}` (trained on {meta['trained_on']}) and S-CBF"
        f" γ={GAMMA:g} (built-in controller) on {meta['which']} of `../shared/tracks` at"
        " F1TENTH scale (TUM circuits at"
        f" 0.2), scenario `{meta['scenario']}`; {meta['episodes']} episodes per circuit and"
        f" controller on the same seeds (seed {meta['seed']}). Outcomes (one per episode, they"
        " sum to 1): won (over the line first), finished not first, crashed into a car or a wall,"
        " timed out; *win (paper)*: first at the end, also when time ran out; *rank*: mean final"
        " rank among the 3 cars." + meta["against"],
        "",
        "| circuit | controller | won | finished, not first | crashed (car / wall) | timed out"
        " | win (paper) | rank |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for value, label in names.items():
        for controller in controllers:
            r = next(
                (r for r in rows if str(r["value"]) == value and r["controller"] == controller),
                None,
            )
            if r is None:
                continue
            crashed = f"{pct(r['crashed_car_rate'])} / {pct(r['crashed_wall_rate'])}"
            cells = [
                label,
                controller,
                pct(r["won_rate"]),
                pct(r["finished_not_first_rate"]),
                crashed,
                pct(r["timed_out_rate"]),
                pct(r["win_rate"]),
                f"{r['mean_rank']:.2f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "![outcomes and rank per circuit](circuits.png)",
        "",
        "Made by (from the repository root, the track data beside it):",
        "",
        f"    {meta['script_command']}",
        "",
        "which runs the sweep whose rows are in `sweep.csv` (with every metric, its 95 % interval"
        " and the versions of each cell; `sweep.md` has the recorded command that"
        " tests/test_recorded_results.py reruns):",
        "",
        f"    {meta['sweep_command']}",
        "",
        f"Versions (asrl_cli/provenance.py): {meta['versions']}.",
        "",
    ]
    return "\n".join(lines)


def figure(rows: list[dict], names: dict[str, str], path: Path) -> None:
    """Per circuit, a stacked bar of the outcomes per controller with the paper's win rate as
    a marker; the mean rank below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    x = np.arange(len(names))
    width = 0.8 / len(controllers)
    fig, (ax, ax_rank) = plt.subplots(
        2, 1, figsize=(max(9.0, 0.75 * len(names) + 2), 7.2), sharex=True, height_ratios=(3, 1.3)
    )
    hatches = ("", "//", "..", "xx")
    for j, controller in enumerate(controllers):
        mine = {str(r["value"]): r for r in rows if r["controller"] == controller}
        offset = x + (j - (len(controllers) - 1) / 2) * width
        bottom = np.zeros(len(names))
        for (key, label), color in zip(OUTCOME_COLUMNS.items(), COLORS, strict=True):
            share = np.array([float(mine[v][key]) if v in mine else np.nan for v in names])
            ax.bar(
                offset,
                share,
                width * 0.95,
                bottom=bottom,
                color=color,
                hatch=hatches[j % len(hatches)],
                edgecolor="white",
                label=label if j == 0 else None,
            )
            bottom += np.nan_to_num(share)
        win = [float(mine[v]["win_rate"]) if v in mine else np.nan for v in names]
        ax.plot(offset, win, "D", color="black", ms=4, label="win (paper)" if j == 0 else None)
        rank = [float(mine[v]["mean_rank"]) if v in mine else np.nan for v in names]
        ax_rank.bar(offset, rank, width * 0.95, color="0.55", hatch=hatches[j % len(hatches)])
    handles, _ = ax.get_legend_handles_labels()
    handles += [
        Patch(facecolor="white", edgecolor="0.3", hatch=hatches[j % len(hatches)] * 2, label=c)
        for j, c in enumerate(controllers)
    ]
    ax.set_ylabel("share of episodes")
    ax.set_ylim(0, 1.0)
    ax.legend(handles=handles, fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, 1.2))
    ax_rank.set_ylabel("mean rank (of 3)")
    ax_rank.set_ylim(0, 3)
    ax_rank.set_xticks(x, [tick(label) for label in names.values()], rotation=45, ha="right")
    for a in (ax, ax_rank):
        a.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def against_argument(text: str) -> tuple[str, Path]:
    label, sep, folder = text.rpartition("=")
    if not sep or not label or not (Path(folder) / "sweep.csv").is_file():
        raise argparse.ArgumentTypeError(f"want LABEL=DIR with DIR/sweep.csv, got {text!r}")
    return label, Path(folder)


def fixed_gamma_rows(rows: list[dict]) -> dict[tuple[str, str], tuple]:
    """(track, controller) -> what identifies the episodes of every S-CBF row."""
    return {
        (str(r["value"]), r["controller"]): (r["episodes"], r["seed"], r["mean_return"])
        for r in rows
        if r["controller"] != "adaptive"
    }


def with_other_policy(rows: list[dict], label: str, folder: Path, own: str) -> list[dict]:
    """This table's rows with its policy named `own`, plus the policy rows of another table
    named `label`. Both must have raced the same episodes (same scenario, seeds and count give
    the same S-CBF rows) on every circuit of this one: otherwise it is an error."""
    theirs = read_csv(folder / "sweep.csv")
    values = {str(r["value"]) for r in rows}
    other = [r for r in theirs if r["controller"] == "adaptive" and str(r["value"]) in values]
    missing = values - {str(r["value"]) for r in other}
    if missing:
        raise SystemExit(f"{folder}/sweep.csv has no policy row for {', '.join(sorted(missing))}")
    their_fixed = fixed_gamma_rows(theirs)
    if any(their_fixed.get(key) != same for key, same in fixed_gamma_rows(rows).items()):
        raise SystemExit(f"{folder}/sweep.csv: its S-CBF rows differ, so not the same episodes")
    renamed = [{**r, "controller": own} if r["controller"] == "adaptive" else r for r in rows]
    return renamed + [{**r, "controller": label} for r in other]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="policies/racing_2opp.pt")
    parser.add_argument("--scenario", default="racing_2opp")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="docs/results/circuits")
    parser.add_argument(
        "--trained-on", default="`general`", help="the policy's training tracks, for the table"
    )
    parser.add_argument(
        "--tracks-dir",
        default="",
        help="where the circuits' track files go (default OUT/tracks); give another table's"
        " to race the same files, as --against needs",
    )
    parser.add_argument(
        "--against",
        type=against_argument,
        action="append",
        default=[],
        metavar="LABEL=DIR",
        help="add the policy rows of another table (DIR/sweep.csv, the same track files) as"
        " LABEL; this table's policy rows are then named by its policy file",
    )
    parser.add_argument(
        "--circuits", default="", help="only these labels, comma-separated (e.g. f1tenth/IMS)"
    )
    args = parser.parse_args()
    os.chdir(ROOT)  # relative paths (policy, out) are the checkout's
    circuits = find_circuits(SHARED)
    if args.circuits:
        wanted = [label.strip() for label in args.circuits.split(",") if label.strip()]
        unknown = sorted(set(wanted) - {c.label for c in circuits})
        if unknown:
            known = ", ".join(c.label for c in circuits)
            raise SystemExit(f"no circuit {', '.join(unknown)} below {SHARED} (there: {known})")
        circuits = [c for c in circuits if c.label in wanted]
    if not circuits:
        raise SystemExit(f"no circuits below {SHARED}")
    folder = Path(args.tracks_dir) if args.tracks_dir else Path(args.out) / "tracks"
    folder.mkdir(parents=True, exist_ok=True)
    tracks = [circuit_file(c, folder) for c in circuits]
    names = {shown(t): c.label for t, c in zip(tracks, circuits, strict=True)}
    command = sweep_command(args, tracks)
    print(shlex.join(command), flush=True)
    run_sweep(command)
    rows = read_csv(Path(args.out) / "sweep.csv")
    for label, folder in args.against:
        rows = with_other_policy(rows, label, folder, Path(args.policy).stem)
    meta = {
        "policy": args.policy,
        "scenario": args.scenario,
        "episodes": args.episodes,
        "seed": args.seed,
        "trained_on": args.trained_on,
        "against": "".join(
            f" Beside it, as `{label}`: the policy rows of"
            f" [{folder}]({os.path.relpath(folder, args.out)}/summary.md) (the same track files,"
            " episodes and seeds)."
            for label, folder in args.against
        ),
        "which": "the chosen circuits" if args.circuits else "every circuit",
        "sweep_command": shlex.join(command),
        "script_command": shlex.join(
            ["nice", "-n", "10", "python", "scripts/generalisation_circuits.py", *sys.argv[1:]]
        ),
        "versions": describe(provenance()),
    }
    (Path(args.out) / "summary.md").write_text(summary_markdown(rows, names, meta))
    figure(rows, names, Path(args.out) / "circuits.png")
    print(f"wrote {args.out}/summary.md, circuits.png (rows: sweep.csv)")


if __name__ == "__main__":
    main()
