"""The hostile-input corpus (tests/test_hostile_inputs.py), one case per process, against any
checkout: exit code, wall time, peak RSS and the first line of what the user sees.

    python benchmarks/hostile_inputs.py                       # this checkout
    python benchmarks/hostile_inputs.py --repo /work/main --limit-s 30 --memory-gb 3

Run by hand (it is what the before/after table of issue 10 came from); the test suite runs
the same cases grouped, under a 10 s / 1 GiB limit. `--command eval` runs each case through
`asrl eval --gamma 0.5 --episodes 1` instead of `asrl validate`.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def load_corpus():
    spec = importlib.util.spec_from_file_location(
        "hostile_corpus", HERE / "tests" / "test_hostile_inputs.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def outcome(run) -> str:
    """What a user sees, in one short cell."""
    if run.code is None:
        return f"killed at the wall limit ({run.wall_s:.0f} s)"
    lines = [line for line in run.out.splitlines() if line.strip()]
    if "Traceback" in run.out:
        errors = [line for line in lines if re.match(r"[\w.]+(Error|Exception)\b", line)]
        last = errors[-1] if errors else lines[-1]
        return f"traceback: {last[:90]}"
    first = next((line for line in lines if re.search(r":\d+:\d+: ", line)), None)
    if first is None:
        first = next((line for line in lines if "error" in line.lower() or "ok " in line), "")
        first = first or (lines[0] if lines else "(no output)")
    first = re.sub(r"/tmp/[^/\s]+/", "", first)  # temporary folders are noise
    return first[:110]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repo", type=Path, default=HERE, help="Checkout whose code runs.")
    parser.add_argument("--limit-s", type=float, default=30.0, help="Wall limit per case.")
    parser.add_argument("--memory-gb", type=float, default=3.0, help="Address-space limit.")
    parser.add_argument("--command", choices=("validate", "eval"), default="validate")
    parser.add_argument("--only", default="", help="Run the cases whose name contains this.")
    args = parser.parse_args()
    corpus = load_corpus()
    corpus.MEMORY_LIMIT_BYTES = int(args.memory_gb * (1 << 30))
    print(f"| input | {args.command}: exit | wall s | peak RSS MB | what the user sees |")
    print("|---|---|---|---|---|")
    for case in corpus.CASES:
        if args.only not in case.name:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            path = corpus.write_case(case, folder)
            if args.command == "validate":
                words = ["validate", str(path)]
            else:
                words = ["eval", "--scenario", str(path), "--gamma", "0.5", "--episodes", "1"]
            for override in case.overrides:
                words += ["--set", override]
            run = corpus.run_cli(words, folder, repo=args.repo, limit_s=args.limit_s)
        code = "killed" if run.code is None else str(run.code)
        cell = outcome(run).replace("|", "\\|")
        rss = run.max_rss_bytes / 1e6
        print(f"| {case.name} | {code} | {run.wall_s:.1f} | {rss:.0f} | {cell} |", flush=True)


if __name__ == "__main__":
    main()
