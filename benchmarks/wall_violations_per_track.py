"""The racing wall barriers per track, before and after the track_s context and the walls'
robust margin (run by hand):
`nice -n 10 python benchmarks/wall_violations_per_track.py [--steps 5000] [--tracks all]
[--before 6d623ad^] [--after HEAD] [--out docs/results/wall_barriers] [--rewrite]`.

Issue 11, part 4: with the built-in controller at gamma 0.5 (racing_2opp, `--gamma 0.5`), the
share of RL steps that end with a wall row h < 0 should be at most 2 % among the RL steps whose
QPs were all feasible without slack. Per track (`general`, and every circuit of
`../shared/tracks` beside the repository, imported at run time at F1TENTH scale the way
tests/test_circuits.py does: F1TENTH and the paper's General1 as they are, full-scale TUM ones
at 0.2), this runs a fixed number of RL steps (episode k reset with seed k) with two versions
of the code, each a commit checked out into a temporary `git worktree` and put first on the
PYTHONPATH of a child process:

- ``before``: `--before`, the wall rows with the track heading and widths frozen over a control
  step (the parent of 6d623ad, which added the track_s context);
- ``after``: `--after`, this branch's HEAD by default (committed code only, so edits made while
  it runs do not leak in): the track_s context, and the walls' `robust_margin` of 1 mm.

Both children run the same measuring code (this file, `--measure`) on the same track files
(written by the after code's import), so the only difference is the code under test.

A slack-free RL step is one with ``info["qp_infeasible"] == 0``: every control step of it was
solved (or passed the nominal input) with every slack at 0 and no fallback. ``h`` is
``info["h"]``, the barrier rows at the RL step's last filter call (the `asrl bench` reading). A
count of h < 0 also counts h riding at 0 within the filter's row tolerance (1e-6) and the
sub-millimetre misses of the one-step prediction, so the shares below -1 um and -1 mm and the
worst h are given beside it.

Writes ``OUT/README.md`` (the table, its reading, the command, the versions),
``OUT/wall_violations.csv`` and ``.json`` (the rows; the JSON with the run's meta, from which
`--rewrite` redraws the rest) and ``OUT/wall_violations.png`` (bars before/after per track, the
2 % goal as a line).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the checkout (git); the code runs from worktrees
SHARED = ROOT.parent / "shared" / "tracks"
BEFORE = "6d623ad^"  # the last commit with the frozen-heading wall rows
GOAL = 0.02  # the bound on the slack-free share
# Shares of wall h below 0 and below minus: the filter's row tolerance (its SQP accepts rows
# met within 1e-6), 0.1 mm, 1 mm and 1 cm. h rides at 0 wherever the raceline meets the wall
# rows' margin, so a one-step miss of any size there counts as h < 0.
THRESHOLDS = {
    "below_0": 0.0,
    "below_1um": 1e-6,
    "below_0.1mm": 1e-4,
    "below_1mm": 1e-3,
    "below_1cm": 1e-2,
}
VARIANTS = ("before", "after")


# ------------------------------------------------------------------ the child: measuring


def measure_track(track: str, steps: int) -> dict[str, float]:
    """RL steps of racing_2opp at gamma 0.5 with the built-in controller on `track`, counted.

    Uses only what both code versions have (asrl_cli.make, BuiltinController, the info keys)."""
    import numpy as np

    import asrl_cli
    from asrl_cli.evaluation.runner import BuiltinController

    overrides = {
        "world.track": track,
        "safety.class_k.gamma": "fixed",  # what `--gamma 0.5` sets
        "safety.class_k.value": "0.5",
    }
    env = asrl_cli.make("racing_2opp", **overrides)
    inner, controller = env.unwrapped, BuiltinController(env)
    barriers = inner.compiled.ego_plan.barriers
    # The rows in barrier order, a pairwise barrier one per opponent slot (both versions' layout).
    first = np.cumsum([0, *(inner.max_opp if b.pairwise else 1 for b in barriers)])
    names = [b.name for b in barriers]
    wall_rows = np.concatenate(
        [np.arange(first[i], first[i + 1]) for i, n in enumerate(names) if n.startswith("wall")]
    )
    wall_min, any_min, slack_free = [], [], []  # per RL step
    episodes = wall_crashes = 0
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=0)
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(controller.act(obs))
        wall_min.append(float(np.min(info["h"][wall_rows])))
        any_min.append(info["h_min"])
        slack_free.append(info["qp_infeasible"] == 0)
        if terminated or truncated:
            episodes += 1
            wall_crashes += bool(info["wall_collision"])
            obs, _ = env.reset(seed=episodes)
    wall, free = np.array(wall_min), np.array(slack_free)
    wall_free = wall[free] if free.any() else np.full(1, np.nan)
    row = {"rl_steps": steps, "slack_free_steps": int(free.sum())}
    for name, tol in THRESHOLDS.items():
        row[f"wall_h_{name}_slack_free"] = float(np.mean(wall_free < -tol))
    row["any_h_below_0_slack_free"] = float(np.mean(np.array(any_min)[free] < 0))
    row["wall_h_below_0_all_steps"] = float(np.mean(wall < 0))
    row["wall_h_worst_slack_free"] = float(wall_free.min())
    row.update(episodes_completed=episodes, wall_crashes=wall_crashes)
    row["seconds"] = time.perf_counter() - t0
    return row


def child(tracks: dict[str, str], steps: int) -> None:
    """Measure every track; one JSON line per track on stdout."""
    for name, path in tracks.items():
        row = {"track": name, **measure_track(path, steps)}
        print(json.dumps(row), flush=True)


# ------------------------------------------------------------------ the parent


def track_files(folder: Path, which: str) -> dict[str, str]:
    """Track label -> file: `general` (shipped) and the shared circuits, imported into folder."""
    from asrl_cli.worlds.circuits import find_circuits
    from asrl_cli.worlds.track_io import import_centerline, save_track_yaml

    names = set(which.split(","))
    wanted = lambda *ids: "all" in names or bool(names & set(ids))  # noqa: E731
    out = {"general": str(ROOT / "tracks" / "general.yaml")} if wanted("general") else {}
    for circuit in find_circuits(SHARED):
        if wanted(circuit.name, circuit.label):
            track = import_centerline(circuit.centerline, scale=circuit.racing_scale)
            name = circuit.label.replace("/", "_")
            out[circuit.label] = str(save_track_yaml(track, folder / f"{name}.yaml"))
    return out


def run_variant(code: Path, tracks: dict[str, str], steps: int) -> list[dict]:
    """The child on `code` (first on PYTHONPATH); its rows, echoed as they come."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--measure", json.dumps(tracks)]
    cmd += ["--steps", str(steps)]
    rows = []
    with subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) as proc:
        for line in proc.stdout:
            rows.append(json.loads(line))
            r = rows[-1]
            print(
                f"  {r['track']:>22}: wall h<0 {r['wall_h_below_0_slack_free']:.3f}"
                f" (< -1mm {r['wall_h_below_1mm_slack_free']:.3f}, worst"
                f" {r['wall_h_worst_slack_free']:.2g}) of {r['slack_free_steps']} slack-free RL"
                f" steps, {r['wall_h_below_0_all_steps']:.3f} of all ({r['seconds']:.0f} s)",
                flush=True,
            )
    if proc.returncode != 0:
        raise SystemExit(f"the measuring child on {code} failed (exit {proc.returncode})")
    return rows


def git(*args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True
    ).stdout.strip()


def write_outputs(out: Path, rows: list[dict], meta: dict) -> None:
    """README.md (table, reading, command, versions), wall_violations.csv, .json (rows and
    meta: `--rewrite` redraws from it) and wall_violations.png."""
    out.mkdir(parents=True, exist_ok=True)
    record = {"meta": meta, "rows": rows}
    (out / "wall_violations.json").write_text(json.dumps(record, indent=1) + "\n")
    with (out / "wall_violations.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    by = {(r["variant"], r["track"]): r for r in rows}
    labels = list(dict.fromkeys(r["track"] for r in rows))
    figure(out / "wall_violations.png", labels, by, meta["steps"])
    pct = lambda x: f"{100 * x:.1f} %"  # noqa: E731
    pair = lambda b, a, key, fmt=pct: f"{fmt(b[key])} → {fmt(a[key])}"  # noqa: E731
    lines = [
        "# Wall barriers per track, before and after the track_s context and the walls' robust"
        " margin (issue 11, part 4)",
        "",
        f"Built-in controller, S-CBF gamma 0.5 (racing_2opp `--gamma 0.5`), **{meta['steps']} RL"
        " steps per track and code version** (episode k reset with seed k), before → after."
        f" Before: `{meta['commits']['before'][:12]}` (wall rows with the track heading and"
        f" widths frozen over the step); after: `{meta['commits']['after'][:12]}` (the track_s"
        " context, and `robust_margin: 0.001` on the wall rows). The shares count RL steps"
        " ending with a wall row h below 0 (below -1 µm,"
        " the filter's row tolerance; below -1 mm) **among the RL steps whose QPs were all"
        ' feasible without slack** (`info["qp_infeasible"] == 0`; the issue\'s goal: h < 0 on'
        " at most 2 %); *worst h*: the most negative wall h of those steps, m; *all steps*: h < 0"
        " among all RL steps; *wall crashes*: episodes (of those completed) ended on a wall.",
        "",
        "| track | slack-free steps | h < 0 | h < -1 µm | h < -1 mm | worst h (m) |"
        " h < 0, all steps | wall crashes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    worst = lambda x: f"{x:.2g}"  # noqa: E731
    for label in labels:
        b, a = by[("before", label)], by[("after", label)]
        crashes = f"{b['wall_crashes']}/{b['episodes_completed']} → "
        crashes += f"{a['wall_crashes']}/{a['episodes_completed']}"
        cells = [
            label,
            pair(b, a, "slack_free_steps", str),
            pair(b, a, "wall_h_below_0_slack_free"),
            pair(b, a, "wall_h_below_1um_slack_free"),
            pair(b, a, "wall_h_below_1mm_slack_free"),
            pair(b, a, "wall_h_worst_slack_free", worst),
            pair(b, a, "wall_h_below_0_all_steps"),
            crashes,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", *reading(rows), "", "![wall h<0 per track](wall_violations.png)", ""]
    lines += [
        "Made by (from the repository root; the shared track data beside it):",
        "",
        f"    {meta['command']}",
        "",
        f"in {meta['minutes']:.1f} min. Versions (asrl_cli/provenance.py of the after code):"
        f" {meta['versions']}. The before code ran with the same interpreter and libraries (it"
        f" predates provenance.py): commit {meta['commits']['before']}.",
        "",
    ]
    (out / "README.md").write_text("\n".join(lines))


def reading(rows: list[dict]) -> list[str]:
    """What the table says, computed from it: the goal per version, the tails, the worst h."""
    variant = {v: [r for r in rows if r["variant"] == v] for v in VARIANTS}
    met = {v: sum(r["wall_h_below_0_slack_free"] <= GOAL for r in variant[v]) for v in VARIANTS}
    share = lambda v, key: max(r[key] for r in variant[v])  # noqa: E731
    worst = {v: min(variant[v], key=lambda r: r["wall_h_worst_slack_free"]) for v in VARIANTS}
    low = min(r["wall_h_below_0_slack_free"] for r in variant["after"])
    n = len(variant["after"])
    return [
        f"Reading. The goal, h < 0 on at most 2 % of the slack-free RL steps, holds on"
        f" {met['before']} of {n} tracks before and {met['after']} of {n} after: after, h < 0"
        f" on {100 * low:.1f} to {100 * share('after', 'wall_h_below_0_slack_free'):.1f} %"
        f" (before: up to {100 * share('before', 'wall_h_below_0_slack_free'):.1f} %); below"
        f" -1 mm on at most {100 * share('after', 'wall_h_below_1mm_slack_free'):.1f} % (before:"
        f" up to {100 * share('before', 'wall_h_below_1mm_slack_free'):.1f} %), and the worst"
        f" wall h is {worst['after']['wall_h_worst_slack_free']:.2g} m"
        f" ({worst['after']['track']}) against"
        f" {worst['before']['wall_h_worst_slack_free']:.2g} m before"
        f" ({worst['before']['track']}).",
        "",
        "Why. The frozen heading missed the next step's h by ~kappa v dt on curves. The track_s"
        " context makes the one-step prediction exact on arcs (tests/test_wall_prediction.py);"
        " what it still misses is sub-millimetre (the Frenet state is re-projected once per"
        " control step, the SQP accepts rows within 1e-6), but it counted on 9.8 to 28.2 % of"
        " the slack-free steps (commit 915068032a25, this table's earlier version in git"
        " history), because h rides at 0 wherever the raceline meets the walls' margin. The"
        " walls' robust_margin (1 mm: the condition h(x+) - (1 - gamma) h(x) >= 0.001) absorbs"
        " a miss up to that size.",
    ]


def tick(label: str) -> str:
    """A circuit's short name; full-scale TUM ones marked (two share an F1TENTH one's name)."""
    folder, _, name = label.rpartition("/")
    return f"{name} (TUM)" if folder == "tumftm" else name


def figure(path: Path, labels: list[str], by: dict, steps: int) -> None:
    """Two panels, h < 0 and h < -1 mm among the slack-free steps: a bar per track and version."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    x = np.arange(len(labels))
    colors = {"before": "#c44e52", "after": "#4c72b0"}
    panels = {"below_0": "h < 0", "below_1mm": "h < -1 mm"}
    fig, axes = plt.subplots(1, 2, figsize=(max(10.0, 0.9 * len(labels) + 3), 4.4), sharey=True)
    for ax, (key, title) in zip(axes, panels.items(), strict=True):
        for j, variant in enumerate(VARIANTS):
            share = [100 * by[(variant, t)][f"wall_h_{key}_slack_free"] for t in labels]
            ax.bar(x + (j - 0.5) * 0.4, share, 0.4, color=colors[variant], label=variant)
        ax.axhline(100 * GOAL, color="gray", ls="--", lw=1, label="goal 2 %")
        ax.set_xticks(x, [tick(t) for t in labels], rotation=45, ha="right")
        ax.set_title(f"wall {title}")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("slack-free RL steps (%)")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"Racing wall barriers, built-in controller, gamma 0.5, {steps} RL steps per bar", y=0.99
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000, help="RL steps per track and variant")
    parser.add_argument("--tracks", default="all", help="all, or names (general,General1,...)")
    parser.add_argument("--before", default=BEFORE, help="commit of the 'before' code")
    parser.add_argument("--after", default="HEAD", help="commit of the 'after' code")
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "wall_barriers"))
    parser.add_argument(
        "--rewrite", action="store_true", help="redraw OUT's table and figure from its JSON"
    )
    parser.add_argument("--measure", help=argparse.SUPPRESS)  # child: JSON {track: file}
    args = parser.parse_args()
    if args.measure:
        child(json.loads(args.measure), args.steps)
        return
    if args.rewrite:
        record = json.loads((Path(args.out) / "wall_violations.json").read_text())
        write_outputs(Path(args.out), record["rows"], record["meta"])
        return
    started = time.perf_counter()
    commits = {"before": git("rev-parse", args.before), "after": git("rev-parse", args.after)}
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="wall_violations_") as tmp:
        folder = Path(tmp)
        code = {variant: folder / variant for variant in VARIANTS}
        try:
            for variant in VARIANTS:
                git("worktree", "add", "--detach", str(code[variant]), commits[variant])
            # The tracks are imported, and the versions read, with the code of "after".
            sys.path.insert(0, str(code["after"]))
            from asrl_cli.provenance import describe, provenance

            tracks = track_files(folder, args.tracks)
            print(f"{len(tracks)} tracks imported ({time.perf_counter() - started:.0f} s)")
            for variant in VARIANTS:
                print(f"{variant} ({commits[variant][:12]}):", flush=True)
                measured = run_variant(code[variant], tracks, args.steps)
                rows += [{"variant": variant, **r} for r in measured]
        finally:
            for variant in VARIANTS:
                if code[variant].exists():
                    git("worktree", "remove", "--force", str(code[variant]))
    meta = {
        "steps": args.steps,
        "commits": commits,
        "versions": describe(provenance()),
        "command": shlex.join(
            ["nice", "-n", "10", "python", "benchmarks/" + Path(__file__).name, *sys.argv[1:]]
        ),
        "minutes": (time.perf_counter() - started) / 60,
    }
    write_outputs(Path(args.out), rows, meta)
    print(f"wrote {args.out} in {meta['minutes']:.1f} min")


if __name__ == "__main__":
    main()
