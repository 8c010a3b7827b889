"""Hostile and absurd scenario input is refused, never run: exit code 2, a `file:line:col`
position and a message saying what is wrong, no traceback, within 10 s and 1 GB.

Every case runs in a real `asrl` process (`python -m asrl_cli.cli`) under a 1 GiB address-space
limit and a 10 s wall limit, and its peak RSS is read back from the kernel (wait4). Cases share
a process where the CLI takes several files (`asrl validate a.yaml b.yaml` reports all of
them), so the whole corpus costs a few process start-ups. A representative subset also goes
through `asrl eval` and `asrl train`, which share the loader but build more on top of it.

`benchmarks/hostile_inputs.py` runs the same corpus one case per process against any checkout
(e.g. the code before these limits) and prints a before/after table.
"""

from __future__ import annotations

import os
import pickle
import re
import resource
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.evaluation.controllers import gamma_overrides
from asrl_cli.evaluation.vary import parse_vary, settings
from asrl_cli.scenario.errors import ScenarioError
from asrl_cli.scenario.loader import OptionOverride
from asrl_cli.scenario.registry import load_scenario

REPO = Path(__file__).resolve().parents[1]
NAV = REPO / "scenarios" / "navigation.yaml"
RACING = REPO / "scenarios" / "racing_2opp.yaml"

WALL_LIMIT_S = 10.0
MEMORY_LIMIT_BYTES = 1 << 30


def scenario(body: str = "", base: Path = NAV) -> str:
    """A scenario that extends a shipped one; `body` starts on line 4."""
    return f"asrl: 1\nextends: {base}\nname: hostile\n" + textwrap.dedent(body).lstrip("\n")


def barrier(h: str, params: str = "{D_s: 5.0, a_brake: 6.4}") -> str:
    """The navigation collision barrier with another `h`; `h` is on line 8."""
    return scenario(
        f"""
        safety:
          barriers:
            - name: collision
              for_each: other
              h: {h}
              params: {params}
              gamma: agents
        """
    )


def laughs(levels: int = 10, fan: int = 10) -> list[str]:
    """Billion laughs: each level is `fan` aliases of the one before (fan**levels values)."""
    lines = [f"a0: &a0 [{', '.join(['lol'] * fan)}]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * fan)}]")
    return lines


def alias_bomb() -> str:
    """A scenario that is a billion laughs; the first alias level is on line 4."""
    return "\n".join(["asrl: 1", "name: bomb", *laughs()]) + "\n"


HOVER = """
    dynamics:
      hover:
        state: {p: 2, v: 2}
        input: {a: 2}
        params: {kd: 0.0, ka: 0.0, a_max: 8.0}
        ode: {p: "v", v: "a[0]"}
        bounds: {a: ["-a_max", "a_max"]}
    agents:
      ego: {dynamics: hover}
      others: {dynamics: hover}
    """

RACING_NO_REWARD = """\
asrl: 1
name: racing_no_reward
world: {kind: racing, track: general}
dynamics:
  car: {model: kinematic_bicycle_frenet}
agents:
  ego: {dynamics: car, safety: {barriers: [wall_left]}}
  opponents: {count: 1, dynamics: car}
safety:
  barriers:
    - name: wall_left
      where: {dey: "ego.v * sin(ego.psi - track_heading)"}
      h: "(width_left - ego.ey) - max(dey, 0)^2 / (2 * a_lat) - margin"
      params: {a_lat: 1.0, margin: 0.35, width_left: 1.0, track_heading: 0.0}
      gamma: walls
"""

BOMB_TRACK = "\n".join(["asrl_track: 1", "name: bomb", *laughs()]) + "\n"

LONG_TRACK = """\
asrl_track: 1
name: long
width_m: {left: 1.0, right: 1.0}
points: [[0, 0], [1000000000, 0], [1000000000, 1000000000], [0, 1000000000]]
"""


@dataclass(frozen=True)
class Case:
    """One hostile input: its files (the first is the scenario named on the command line, or
    `target`), where the problem must be reported and a pattern of what the message says."""

    name: str
    files: dict[str, str | bytes]
    where: str  # regex of the position, e.g. r"bomb\.yaml:6:\d+"
    message: str  # regex the message must contain
    overrides: tuple[str, ...] = ()
    target: str | None = None
    extra: tuple[str, ...] = field(default=())  # more CLI words (eval: --gamma ...)

    @property
    def scenario_arg(self) -> str:
        return self.target or next(iter(self.files))


CASES: list[Case] = [
    # ------------------------------------------------------------------ issue 10, section 3
    Case(
        "alias bomb (billion laughs, 10 levels of 10)",
        {"bomb.yaml": alias_bomb()},
        r"bomb\.yaml:6:\d+",
        r"this alias expands the document to more than 2,000 values \(an alias bomb\?\)",
    ),
    Case(
        "world.n_agents: 1000000000",
        {"n_agents.yaml": scenario("world: {n_agents: 1000000000}")},
        r"n_agents\.yaml:4:\d+",
        r"world\.n_agents: must be less than or equal to 16, got 1000000000",
    ),
    Case(
        "world.arena_m: .inf",
        {"arena_inf.yaml": scenario("world: {arena_m: .inf}")},
        r"arena_inf\.yaml:4:\d+",
        r"world\.arena_m: must be a finite number, got inf",
    ),
    Case(
        "barrier parameter .nan",
        {
            "param_nan.yaml": barrier(
                '"norm(ego.p - other.p + ego.v) - D_s + 0 * a_brake"', "{D_s: .nan, a_brake: 6.4}"
            )
        },
        r"param_nan\.yaml:9:\d+",
        r"params\.D_s: must be a finite number, got nan",
    ),
    Case(
        "scalar ODE for a 2-vector state",
        {"ode_shape.yaml": scenario(HOVER)},
        r"ode_shape\.yaml:9:\d+",
        r"dynamics\.hover\.ode\.v: is a scalar, but state 'v' is a vector of 2",
    ),
    Case(
        "position barrier on a double integrator with euler (input-blind CBF row)",
        {"relative_degree.yaml": barrier('"norm(ego.p - other.p) - D_s + 0 * a_brake"')},
        r"relative_degree\.yaml:8:\d+",
        r"h\(x\+\) does not depend on the input after one euler step .*relative degree.*rk4",
    ),
    Case(
        "a future DSL version (asrl: 2)",
        {"future.yaml": "asrl: 2\nname: future\nworld: {kind: navigation}\nrobots: {count: 5}\n"},
        r"future\.yaml:1:7",
        r"asrl: version 2 is newer than this asrl supports \(1\)",
    ),
    # ------------------------------------------------------------------ YAML structure
    Case(
        "nested 40 levels deep (flow)",
        {"deep_flow.yaml": "asrl: 1\nname: deep\ndescription: " + "[" * 40 + "]" * 40 + "\n"},
        r"deep_flow\.yaml:3:\d+",
        r"nested more than 32 levels deep",
    ),
    Case(
        "nested 40 levels deep (block mappings)",
        {
            "deep_block.yaml": "asrl: 1\nname: deep\n"
            + "".join("  " * i + f"k{i}:\n" for i in range(40))
            + "  " * 40
            + "x: 1\n"
        },
        r"deep_block\.yaml:3[0-9]:\d+",
        r"nested more than 32 levels deep",
    ),
    Case(
        "a list of 3000 values",
        {"many_values.yaml": "asrl: 1\nname: many\nx: [" + ", ".join(["1"] * 3000) + "]\n"},
        r"many_values\.yaml:3:\d+",
        r"the document has more than 2,000 values",
    ),
    Case(
        "a 200 KiB string",
        {"huge_string.yaml": "asrl: 1\nname: huge\ndescription: " + "x" * 200_000 + "\n"},
        r"huge_string\.yaml:1:1",
        r"may have 128 KiB of text in all",
    ),
    Case(
        "an alias of the mapping that holds it (recursive alias)",
        {"recursive.yaml": scenario("description: &loop [*loop]")},
        r"recursive\.yaml:4:\d+",
        r"description: expected a string",
    ),
    Case(
        "duplicate keys",
        {"duplicate.yaml": scenario("name: again")},
        r"duplicate\.yaml:4:\d+",
        r'duplicate key "name"',
    ),
    Case(
        "a python object tag",
        {"tag.yaml": scenario("description: !!python/object/apply:os.system [ls]")},
        r"tag\.yaml:4:\d+",
        r"unsupported YAML tag '!!python/object/apply:os\.system'",
    ),
    Case(
        "tab indentation",
        {"tab.yaml": scenario("world:\n\tarena_m: 10\n")},
        r"tab\.yaml:5:\d+",
        r"use spaces, not tabs",
    ),
    Case(
        "binary junk",
        {"junk.yaml": bytes(range(256)) * 4},
        r"junk\.yaml:2:118",  # the first byte that is not UTF-8: 0x80, after one newline
        r"not valid UTF-8 text",
    ),
    Case(
        "latin-1 bytes in a comment",
        {"latin1.yaml": scenario("# caf\xe9\n").encode("latin-1")},
        r"latin1\.yaml:4:\d+",
        r"not valid UTF-8 text",
    ),
    Case(
        "control characters",
        {"control.yaml": scenario("description: a\x07b\n")},
        r"control\.yaml:4:\d+",
        r"unacceptable character",
    ),
    Case("an empty file", {"empty.yaml": ""}, r"empty\.yaml:1:1", r"empty scenario"),
    Case(
        "a list at the top level",
        {"top_list.yaml": "- asrl: 1\n- name: x\n"},
        r"top_list\.yaml:1:1",
        r"a scenario must be a mapping of keys to values, got a list",
    ),
    # ------------------------------------------------------------------ extends
    Case(
        "an extends cycle",
        {
            "cycle_a.yaml": "asrl: 1\nname: a\nextends: cycle_b.yaml\n",
            "cycle_b.yaml": "asrl: 1\nname: b\nextends: cycle_a.yaml\n",
        },
        r"cycle_b\.yaml:3:\d+",
        r"cyclic extends: \S*cycle_a\.yaml -> \S*cycle_b\.yaml -> \S*cycle_a\.yaml",
    ),
    Case(
        "extends /dev/zero",
        {"dev_zero.yaml": "asrl: 1\nname: z\nextends: /dev/zero\n"},
        r"dev_zero\.yaml:3:\d+",
        r"not a regular file",
    ),
    Case(
        "extends a directory",
        {"dir.yaml": f"asrl: 1\nname: d\nextends: {REPO / 'scenarios'}\n"},
        r"dir\.yaml:3:\d+",
        r"is a directory",
    ),
    Case(
        "extends the same base 40 times",
        {"fanout.yaml": "asrl: 1\nname: f\nextends: [" + ", ".join([str(NAV)] * 40) + "]\n"},
        r"fanout\.yaml:3:\d+",
        r"more than 32 files through extends",
    ),
    Case(
        "/dev/zero as the scenario",
        {},
        r"/dev/zero:1:1",
        r"not a regular file",
        target="/dev/zero",
    ),
    # ------------------------------------------------------------------ expressions
    Case(
        "a 3000-character expression",
        {"long_expr.yaml": barrier('"' + " + ".join(["ego.v[0]"] * 270) + ' - D_s"')},
        r"long_expr\.yaml:8:\d+",
        r"expression has \d,\d{3} characters, more than 2,000",
    ),
    Case(
        "an unknown function",
        {"unknown_fn.yaml": barrier('"system(ego.p)"')},
        r"unknown_fn\.yaml:8:\d+",
        r"unknown function 'system'",
    ),
    Case(
        "__import__",
        {"dunder.yaml": barrier("\"__import__('os').system('ls')\"")},
        r"dunder\.yaml:8:\d+",
        r"only the built-in functions can be called|names starting with '__'|unknown function",
    ),
    Case(
        "attribute access beyond agent states",
        {"attribute.yaml": barrier('"ego.p.__class__"')},
        r"attribute\.yaml:8:\d+",
        r"attribute access is limited to agent states",
    ),
    Case(
        "a lambda",
        {"lambda.yaml": barrier('"(lambda: 1)()"')},
        r"lambda\.yaml:8:\d+",
        r"lambda expressions are not allowed",
    ),
    Case(
        "a literal that overflows (1e999)",
        {"overflow.yaml": barrier('"norm(ego.v) - 1e999"')},
        r"overflow\.yaml:8:\d+",
        r"1e999 is not a finite number",
    ),
    Case(
        "a constant division by zero",
        {"div_zero.yaml": barrier('"dot(ego.p - other.p, ego.v) - 1/0"')},
        r"div_zero\.yaml:8:\d+",
        r"1/0 is infinite",
    ),
    Case(
        "an ODE that is .inf",
        {"ode_inf.yaml": scenario(HOVER.replace('v: "a[0]"', "v: .inf"))},
        r"ode_inf\.yaml:9:\d+",
        r"ode\.v: must be a finite number, got inf",
    ),
    # ------------------------------------------------------------------ absurd numbers
    Case(
        "a negative world step",
        {"dt_negative.yaml": scenario("world: {dt_s: -0.1}")},
        r"dt_negative\.yaml:4:\d+",
        r"world\.dt_s: must be greater than 0",
    ),
    Case(
        "a zero world step",
        {"dt_zero.yaml": scenario("world: {dt_s: 0}")},
        r"dt_zero\.yaml:4:\d+",
        r"world\.dt_s: must be greater than 0",
    ),
    Case(
        "an MPC horizon of 1e9 steps",
        {"horizon.yaml": scenario("agents: {ego: {nominal: {horizon: 1000000000}}}")},
        r"horizon\.yaml:4:\d+",
        r"nominal\.horizon: must be less than or equal to 50",
    ),
    Case(
        "an episode of 1e12 steps",
        {"timeout.yaml": scenario("world: {timeout_steps: 1000000000000}")},
        r"timeout\.yaml:4:\d+",
        r"timeout_steps: must be less than or equal to 1000000",
    ),
    Case(
        "a racing episode of 1e9 s",
        {"race_timeout.yaml": scenario("world: {timeout_s: 1.0e9}", base=RACING)},
        r"race_timeout\.yaml:4:\d+",
        r"timeout_s / dt_s = 100,000,000,000 simulation steps; at most 1,000,000",
    ),
    Case(
        "n_agents drawn from [2, 1e6]",
        {"uniform_agents.yaml": scenario("world: {n_agents: {uniform_int: [2, 1000000]}}")},
        r"uniform_agents\.yaml:4:\d+",
        r"uniform_int must lie within \[2, 16\]",
    ),
    Case(
        "a state vector of a million",
        {
            "state_size.yaml": scenario(
                HOVER.replace("state: {p: 2, v: 2}", "state: {p: 2, v: 1000000}")
            )
        },
        r"state_size\.yaml:6:\d+",
        r"state\.v: must be less than or equal to 16",
    ),
    Case(
        "a model step of 1e-300 s (1e299 integration steps)",
        {
            "substeps.yaml": scenario(
                HOVER.replace('v: "a[0]"', 'v: "a"').replace(
                    "bounds:", "dt_s: 1.0e-300\n        bounds:"
                )
            )
        },
        r"substeps\.yaml:10:\d+",
        r"integration steps per world step of 0\.1 s; at most 100",
    ),
    Case(
        "a rollout buffer of 256e6 transitions",
        {"batch.yaml": scenario("training: {num_envs: 256, algorithm: {steps_per_env: 1000000}}")},
        r"batch\.yaml:4:\d+",
        r"transitions per update; at most 1,048,576",
    ),
    Case(
        "an alias bomb as the track",
        {
            "bomb_track.yaml": scenario("world: {track: bomb.track.yaml}", base=RACING),
            "bomb.track.yaml": BOMB_TRACK,
        },
        # the track file's position first, then where the scenario names it
        r"bomb\.track\.yaml:8:\d+",
        r"invalid YAML: this alias expands the document.*named by world\.track at "
        r"\S*bomb_track\.yaml:4:\d+",
    ),
    Case(
        "a track 4e9 m long",
        {
            "long_track.yaml": scenario("world: {track: long.track.yaml}", base=RACING),
            "long.track.yaml": LONG_TRACK,
        },
        r"long\.track\.yaml",  # the whole file is the problem: no line of its own
        r"the centerline is 4,000,000,000 m long; at most 25,000 m.*named by world\.track at "
        r"\S*long_track\.yaml:4:\d+",
    ),
    # ------------------------------------------------------------------ issue 12's counts
    Case(
        "65 obstacles",
        {
            "many_obstacles.yaml": scenario(
                "world: {obstacles: ["
                + ", ".join(f"{{p: [{i}, 10], r: 1}}" for i in range(65))
                + "]}"
            )
        },
        r"many_obstacles\.yaml:4:\d+",
        r"world\.obstacles: List should have at most 64 items",
    ),
    Case(
        "a polygon of 300 vertices",
        {
            "many_vertices.yaml": scenario(
                "world: {obstacles: [{polygon: ["
                + ", ".join(f"[{i}, {i % 2}]" for i in range(300))
                + "]}]}"
            )
        },
        r"many_vertices\.yaml:4:\d+",
        r"world\.obstacles\[0\]\.polygon: List should have at most 256 items",
    ),
    Case(
        "an obstacle at .inf",
        {"obstacle_inf.yaml": scenario("world: {obstacles: [{p: [.inf, 10], r: 1}]}")},
        r"obstacle_inf\.yaml:4:\d+",
        r"world\.obstacles\[0\]\.p\[0\]: must be a finite number, got inf",
    ),
    Case(
        "100000 observed obstacles",
        {"observed_obstacles.yaml": scenario("observation: {obstacles: 100000}")},
        r"observed_obstacles\.yaml:4:\d+",
        r"observation\.obstacles: must be less than or equal to 64",
    ),
    Case(
        "a barrier of order 1e6",
        {
            "order.yaml": scenario(
                """
                safety:
                  barriers:
                    - name: collision
                      for_each: other
                      h: "norm(ego.p - other.p) - D_s"
                      params: {D_s: 5.0}
                      gamma: agents
                      order: 1000000
                """
            )
        },
        r"order\.yaml:11:\d+",
        r"safety\.barriers\[0\]\.order: must be less than or equal to 4",
    ),
    Case(
        "a class-K expression that is .inf",
        {"alpha_inf.yaml": scenario("safety: {class_k: {form: expression, alpha: .inf}}")},
        r"alpha_inf\.yaml:4:\d+",
        r"safety\.class_k\.alpha: must be a finite number, got inf",
    ),
    # ------------------------------------------------------------------ the command line
    Case(
        "NaN in --set",
        {"set_nan.yaml": scenario()},
        r"<--set world\.arena_m=\.nan>:1:\d+",
        r"world\.arena_m: must be a finite number, got nan",
        overrides=("world.arena_m=.nan",),
    ),
    Case(
        "an alias bomb in --set",
        {"set_bomb.yaml": scenario()},
        r"<--set description=.*>:\d+:\d+",
        r"this alias expands the document to more than 2,000 values",
        overrides=("description={" + ", ".join(laughs()) + "}",),
    ),
]


# ---------------------------------------------------------------------------- running


@dataclass
class Run:
    code: int | None  # None: killed at the wall limit
    out: str
    wall_s: float
    max_rss_bytes: int


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


def run_cli(args: list[str], cwd: Path, repo: Path = REPO, limit_s: float = WALL_LIMIT_S) -> Run:
    """`python -m asrl_cli.cli ARGS` with the code of `repo`, under the memory limit; killed at
    `limit_s`. The peak RSS comes from wait4, for this child alone."""
    env = {**os.environ, "PYTHONPATH": str(repo), "COLUMNS": "200"}
    log = cwd / "cli.log"
    start = time.perf_counter()
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "asrl_cli.cli", *args],
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            preexec_fn=_limit_memory,
            start_new_session=True,
        )
        killed = False
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - start > limit_s:
                os.killpg(proc.pid, signal.SIGKILL)
                _, status, usage = os.wait4(proc.pid, 0)
                killed = True
                break
            time.sleep(0.02)
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
    wall = time.perf_counter() - start
    text = log.read_text(errors="replace")
    return Run(None if killed else proc.returncode, text, wall, usage.ru_maxrss * 1024)


def write_case(case: Case, folder: Path) -> Path:
    """The case's files in `folder`; returns what to name on the command line."""
    for name, content in case.files.items():
        path = folder / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
    return Path(case.scenario_arg) if case.target else folder / case.scenario_arg


def assert_refused(run: Run, cases: list[Case]) -> None:
    """Exit 2 within the limits, no traceback, and every case reported where it should be."""
    assert run.code is not None, f"killed after {run.wall_s:.1f} s:\n{run.out[-2000:]}"
    assert run.code == 2, run.out[-3000:]
    assert "Traceback" not in run.out, run.out[-3000:]
    assert run.wall_s < WALL_LIMIT_S
    assert run.max_rss_bytes < MEMORY_LIMIT_BYTES
    for case in cases:
        pattern = rf"^(?:\S*/)?{case.where}: .*{case.message}"
        assert re.search(pattern, run.out, re.M), (
            f"{case.name}: no line like {pattern!r} in\n{run.out}"
        )


FILE_CASES = [c for c in CASES if not c.overrides]
SET_CASES = [c for c in CASES if c.overrides]
GROUPS = 3  # validate processes for the file cases, so each stays well inside the wall limit


@pytest.mark.parametrize("group", range(GROUPS))
def test_validate_refuses_every_hostile_file(tmp_path, group):
    cases = FILE_CASES[group::GROUPS]
    paths = []
    for i, case in enumerate(cases):
        folder = tmp_path / f"case{i}"
        folder.mkdir()
        paths.append(str(write_case(case, folder)))
    run = run_cli(["validate", *paths], tmp_path)
    assert_refused(run, cases)
    assert "ok " not in run.out  # not one of them passed


@pytest.mark.parametrize("case", SET_CASES, ids=lambda c: c.name)
def test_validate_refuses_hostile_overrides(tmp_path, case):
    path = write_case(case, tmp_path)
    args = ["validate", str(path)]
    for override in case.overrides:
        args += ["--set", override]
    assert_refused(run_cli(args, tmp_path), [case])


EVAL_CASES = [  # the ones that ran (or crashed in a run) before rather than at validation
    "alias bomb (billion laughs, 10 levels of 10)",
    "world.n_agents: 1000000000",
    "world.arena_m: .inf",
    "barrier parameter .nan",
    "a future DSL version (asrl: 2)",
]


@pytest.mark.parametrize("name", EVAL_CASES)
def test_eval_refuses_what_validate_refuses(tmp_path, name):
    """`asrl eval` loads through the same door: refused before any env is built, and blamed
    on the file, not on the --set that --gamma stands for."""
    (case,) = [c for c in CASES if c.name == name]
    path = write_case(case, tmp_path)
    run = run_cli(["eval", "--scenario", str(path), "--gamma", "0.5", "--episodes", "1"], tmp_path)
    assert_refused(run, [case])
    assert "<--set" not in run.out


def test_train_refuses_an_alias_bomb(tmp_path):
    (case,) = [c for c in CASES if c.name.startswith("alias bomb")]
    path = write_case(case, tmp_path)
    assert_refused(run_cli(["train", str(path), "--no-progress"], tmp_path), [case])
    assert not (tmp_path / "runs").exists()  # refused before a run directory was made


# ---------------------------------------------------------------------------- what runs now


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def episodes(out: Path) -> str:
    return (out / "episodes.csv").read_text()


def test_a_scenario_with_a_fixed_gamma_runs_at_it_without_gamma(tmp_path):
    path = tmp_path / "fixed.yaml"
    path.write_text(scenario("safety: {class_k: {gamma: fixed, value: 0.5}}"))
    result = invoke(
        "eval", "--scenario", str(path), "--episodes", "2", "--out", str(tmp_path / "a")
    )
    assert result.exit_code == 0, result.output
    assert "S-CBF gamma=0.5" in result.output
    flag = invoke(
        "eval", "--scenario", "navigation", "--gamma", "0.5", "--episodes", "2",
        "--out", str(tmp_path / "b"),
    )  # fmt: skip
    assert flag.exit_code == 0, flag.output
    assert episodes(tmp_path / "a") == episodes(tmp_path / "b")


def test_the_tutorials_set_form_of_a_fixed_gamma_runs(tmp_path):
    sets = ["--set", "safety.class_k.gamma=fixed", "--set", "safety.class_k.value=0.4"]
    result = invoke(
        "eval", "--scenario", "navigation", *sets, "--episodes", "2", "--out", str(tmp_path / "a")
    )
    assert result.exit_code == 0, result.output
    assert "S-CBF gamma=0.4" in result.output
    flag = invoke(
        "eval", "--scenario", "navigation", "--gamma", "0.4", "--episodes", "2",
        "--out", str(tmp_path / "b"),
    )  # fmt: skip
    assert flag.exit_code == 0, flag.output
    assert episodes(tmp_path / "a") == episodes(tmp_path / "b")


def test_an_adaptive_gamma_still_needs_a_controller():
    result = invoke("eval", "--scenario", "navigation", "--episodes", "1")
    assert result.exit_code == 2
    assert "adaptive: give --gamma, --od-cbf or --policy" in result.output


def test_the_reward_defaults_to_the_worlds_own(tmp_path):
    racing = tmp_path / "racing.yaml"
    racing.write_text(RACING_NO_REWARD)
    assert load_scenario(racing).spec.reward.kind == "relative_progress"
    navigation = tmp_path / "navigation.yaml"
    navigation.write_text(NAV.read_text().replace("reward: {kind: progress}", ""))
    assert "reward" not in navigation.read_text()
    navigation.write_text(navigation.read_text().replace("base/", f"{NAV.parent}/base/"))
    assert load_scenario(navigation).spec.reward.kind == "progress"
    result = invoke("validate", str(racing))
    assert result.exit_code == 0, result.output


# ---------------------------------------------------------------------------- who is blamed


def problems(name: str, overrides: list[str]) -> list:
    with pytest.raises(ScenarioError) as info:
        load_scenario(name, overrides)
    return info.value.problems


def test_a_cli_option_is_blamed_as_typed_not_as_the_set_it_stands_for():
    result = invoke("eval", "--scenario", "navigation", "--gamma", "2", "--episodes", "1")
    assert result.exit_code == 2
    assert "<--gamma 2.0>:1:9: safety.class_k.value: must be less than or equal to 1" in (
        result.output
    )
    assert "<--set" not in result.output
    result = invoke("eval", "--scenario", "navigation", "--od-cbf", "nan", "--episodes", "1")
    assert "<--od-cbf nan>:1:10: safety.class_k.value: must be a finite number" in result.output


def test_a_varied_value_is_blamed_on_vary():
    (setting,) = settings([parse_vary("world.n_agents=99")])
    (problem,) = problems("navigation", setting.overrides)
    assert str(problem.pos) == "<--vary world.n_agents=99>:1:23"
    assert "world.n_agents: must be less than or equal to 16" in str(problem)


def test_what_a_file_lacks_is_blamed_on_the_file_even_where_an_override_reached(tmp_path):
    path = tmp_path / "no_safety.yaml"
    path.write_text(
        NAV.read_text().replace("extends: base/navigation.yaml", "") + "world: {kind: navigation}\n"
    )
    found = problems(str(path), gamma_overrides(0.5, None))
    assert [str(p) for p in found if "barriers" in p.message] == [
        f"{path}:3:1: safety: missing required key 'barriers'"  # where the file's mapping starts
    ]
    assert not any("<" in p.pos.file for p in found if p.pos is not None)


def test_option_overrides_survive_pickling_for_worker_processes():
    override = OptionOverride("safety.class_k.value=0.5", "--gamma 0.5", 9)
    copy = pickle.loads(pickle.dumps(override))
    assert (copy, copy.option, copy.value_col) == (override, "--gamma 0.5", 9)
    assert isinstance(copy, OptionOverride)


def test_the_corpus_has_every_section_3_input_and_25_more():
    assert len(CASES) >= 7 + 25
    assert len({c.name for c in CASES}) == len(CASES)
