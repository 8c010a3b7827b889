"""Outputs as a careless user or a full disk meets them: `--out` refused before any episode or
update runs, one writer per output, nothing half-written, old results never passed off as new,
and Ctrl-C telling what was kept."""

from __future__ import annotations

import errno
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from asrl_cli import outputs
from asrl_cli.cli import app
from asrl_cli.evaluation.tables import summary_row

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "navigation.pt"
runner = CliRunner()
EVAL = ["eval", "--scenario", "navigation", "--gamma", "0.5", "--seed", "1"]
TINY_TRAIN = [
    "--no-progress",
    *("--set", "training.num_envs=1", "--set", "training.rollout_workers=0"),
    *("--set", "training.algorithm.steps_per_env=64", "--set", "training.algorithm.minibatches=1"),
    *("--set", "training.algorithm.epochs=1", "--set", "training.eval_every_updates=1000"),
    *("--set", "training.eval_episodes=1"),
]


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def leftovers(directory: Path) -> list[str]:
    """Temporary files, staging directories and lock files anywhere under `directory`."""
    found = []
    for path in directory.rglob("*"):
        name = path.name
        if ".part" in name or name.endswith(".tmp") or name.startswith(".tmp-"):
            found.append(str(path))
        elif name in (outputs.STAGING, outputs.LOCK_NAME) or name.endswith(outputs.LOCK_NAME):
            found.append(str(path))
    return found


def snapshot(directory: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(directory)): p.read_bytes() for p in directory.rglob("*") if p.is_file()
    }


def cli_process(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "asrl_cli.cli", *map(str, args)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(condition, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the command ended early: {proc.communicate()}")
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


@pytest.fixture
def no_compile(monkeypatch):
    """Fail the test if anything compiles a scenario (which every episode and update needs)."""
    import asrl_cli.envs.factory as factory
    import asrl_cli.rl.session as session

    def refuse(*args, **kwargs):
        raise AssertionError("a scenario was compiled before --out was checked")

    monkeypatch.setattr(factory, "compile_file", refuse)
    monkeypatch.setattr(session, "compile_file", refuse)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A finished two-update training run (for plot and ship)."""
    runs = tmp_path_factory.mktemp("runs")
    result = run("train", "navigation", "--steps", "128", "--runs", runs, *TINY_TRAIN)
    assert result.exit_code == 0, result.output
    (directory,) = runs.iterdir()
    return directory


# ------------------------------------------------------------------ --out checked first


def _commands(tmp: Path, run_dir: Path, bad_dir: Path, bad_file: Path) -> dict[str, list]:
    """Every command that writes, with an output that cannot be what it needs."""
    csv = tmp / "centerline.csv"
    csv.write_text("0,0,1,1\n")
    return {
        "eval": [*EVAL, "--episodes", "1", "--out", bad_dir],
        "grid": ["grid", "navigation", "--gammas", "1", "--episodes", "1", "--out", bad_dir],
        "sweep": [
            *("sweep", "--policy", POLICY, "--scenario", "navigation"),
            *("--vary", "world.n_agents=3", "--episodes", "1", "--out", bad_dir),
        ],
        "report": ["report", run_dir, "--out", bad_dir],
        "train": ["train", "navigation", "--runs", bad_dir, *TINY_TRAIN],
        "render": ["render", "--scenario", "navigation", "--gamma", "0.5", "--out", bad_file],
        "plot": ["plot", run_dir, "--out", bad_file],
        "track show": ["track", "show", ROOT / "tracks" / "oval.yaml", "--out", bad_file],
        "track import": ["track", "import", csv, "--out", bad_file],
        "docs": ["docs", "--out", bad_file],
    }


COMMANDS = ["eval", "grid", "sweep", "report", "train", "render", "plot", "track show"]
COMMANDS += ["track import", "docs"]


@pytest.mark.parametrize("command", COMMANDS)
def test_an_output_of_the_wrong_kind_is_refused_first(command, tmp_path, run_dir, no_compile):
    a_file = tmp_path / "taken.txt"
    a_file.write_text("keep me")
    a_dir = tmp_path / "a_directory"
    a_dir.mkdir()
    args = _commands(tmp_path, run_dir, bad_dir=a_file, bad_file=a_dir)[command]
    result = run(*args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert "a file, not a directory" in result.output or "is a directory" in result.output
    assert a_file.read_text() == "keep me" and list(a_dir.iterdir()) == []


@pytest.mark.parametrize("command", COMMANDS)
def test_an_output_under_a_regular_file_is_refused_first(command, tmp_path, run_dir, no_compile):
    a_file = tmp_path / "taken.txt"
    a_file.write_text("keep me")
    args = _commands(tmp_path, run_dir, a_file / "out", a_file / "out.png")[command]
    result = run(*args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert f"{a_file} is a file, not a directory, so nothing can be created" in result.output


@pytest.mark.parametrize("command", ["render", "plot", "track show", "docs"])
def test_a_file_output_that_exists_is_replaced_whole(command, tmp_path, run_dir):
    target = tmp_path / ("out.gif" if command == "render" else "out.png")
    if command == "docs":
        target = tmp_path / "dsl.md"
    target.write_bytes(b"old")
    args = _commands(tmp_path, run_dir, tmp_path / "unused", target)[command]
    result = run(*args)
    assert result.exit_code == 0, result.output
    assert target.read_bytes() != b"old" and target.stat().st_size > 100
    assert leftovers(tmp_path) == []


def test_ship_into_a_file_named_like_the_policies_directory_is_refused(
    tmp_path, run_dir, monkeypatch, no_compile
):
    monkeypatch.chdir(tmp_path)
    Path("policies").write_text("not a directory")
    result = run("ship", run_dir, "--name", "nav", "--scenario", "navigation", "--episodes", "1")
    assert result.exit_code == 2, result.output
    assert "policies is a file" in result.output and "Traceback" not in result.output


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_an_output_in_proc_is_refused_before_the_run(tmp_path, no_compile):
    result = run(*EVAL, "--episodes", "1", "--out", "/proc/asrl-out")
    assert result.exit_code == 2, result.output
    assert "/proc/asrl-out: cannot create a directory there" in result.output
    result = run("train", "navigation", "--runs", "/proc/asrl-runs", *TINY_TRAIN)
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output


def test_no_room_for_the_first_write_is_refused_before_the_run(tmp_path, monkeypatch, no_compile):
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(outputs.shutil, "disk_usage", lambda _: usage._replace(free=4096))
    result = run(*EVAL, "--episodes", "1", "--out", tmp_path / "out")
    assert result.exit_code == 2, result.output
    assert "only 0.0 MiB free" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ one writer per output


def test_a_second_writer_of_the_same_out_is_refused(tmp_path):
    out = tmp_path / "out"
    with outputs.claim_dir(out, command="asrl grid"):
        result = run(*EVAL, "--episodes", "1", "--out", out)
        assert result.exit_code == 2, result.output
        assert f"is being written by another asrl command (asrl grid, pid {os.getpid()}" in (
            result.output
        )
        assert not (out / "summary.json").exists()
        with pytest.raises(outputs.OutputBusy):
            with outputs.claim_file(tmp_path / "a.png", command="asrl plot"):
                with outputs.claim_file(tmp_path / "a.png", command="asrl plot"):
                    pass
    assert not (out / outputs.LOCK_NAME).exists()  # released and removed on exit
    assert run(*EVAL, "--episodes", "1", "--out", out).exit_code == 0


def test_a_stale_lock_of_a_dead_process_does_not_block(tmp_path):
    out = tmp_path / "out"
    code = (
        "import sys, time\nfrom asrl_cli import outputs\n"
        f"claim = outputs.claim_dir({str(out)!r}, command='asrl eval')\nclaim.__enter__()\n"
        "print('held', flush=True)\ntime.sleep(120)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    holder = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == b"held"
        with pytest.raises(outputs.OutputBusy, match=f"pid {holder.pid}"):
            with outputs.claim_dir(out, command="asrl eval"):
                pass
    finally:
        holder.kill()  # SIGKILL: no clean-up, the lock file stays behind
        holder.wait()
    assert (out / outputs.LOCK_NAME).exists()
    with outputs.claim_dir(out, command="asrl eval"):
        pass  # the kernel dropped the dead process's flock
    assert not (out / outputs.LOCK_NAME).exists()


# ------------------------------------------------------------------ never half-written


def _half_write_then_enospc(monkeypatch, when=lambda path: True) -> list[Path]:
    """Temporary files whose writes stop halfway with ENOSPC (when `when(target)`)."""
    hit: list[Path] = []
    real_open = outputs._open_new

    class Full:
        def __init__(self, f):
            self.f = f

        def write(self, data):
            self.f.write(data[: len(data) // 2])
            self.f.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self.f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

    def opener(tmp: Path):
        f = real_open(tmp)
        if not when(tmp):
            return f
        hit.append(tmp)
        return Full(f)

    monkeypatch.setattr(outputs, "_open_new", opener)
    return hit


def test_a_full_disk_mid_write_keeps_the_old_results_and_marks_out(tmp_path, monkeypatch):
    out = tmp_path / "out"
    assert run(*EVAL, "--episodes", "2", "--out", out).exit_code == 0
    before = snapshot(out)
    # the results fail, not the INCOMPLETE marker written before the first episode
    hit = _half_write_then_enospc(monkeypatch, lambda tmp: outputs.INCOMPLETE not in tmp.name)
    result = run(*EVAL, "--episodes", "3", "--out", out)
    assert hit, "no write was attempted"
    assert result.exit_code == 2, result.output
    assert "no space left on device writing" in result.output
    assert "marked incomplete" in result.output and "Traceback" not in result.output
    after = snapshot(out)
    assert after.pop(outputs.INCOMPLETE).startswith(b"asrl eval")
    assert after == before  # the old results, whole
    assert leftovers(out) == []
    monkeypatch.undo()
    assert run(*EVAL, "--episodes", "3", "--out", out).exit_code == 0
    assert not (out / outputs.INCOMPLETE).exists()
    assert json.loads((out / "summary.json").read_text())["episodes"] == 3


def test_a_full_disk_in_a_new_out_leaves_nothing(tmp_path, monkeypatch):
    out = tmp_path / "new" / "out"
    _half_write_then_enospc(monkeypatch)
    result = run(*EVAL, "--episodes", "1", "--out", out)
    assert result.exit_code == 2 and "no space left on device" in result.output, result.output
    assert not out.exists()


def test_a_full_disk_while_training_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    from asrl_cli.rl.checkpoint import load_resume

    writes: list[str] = []

    def second_resume(tmp: Path) -> bool:
        writes.append(tmp.name)
        return sum(".resume." in w for w in writes) == 2  # the second update's resume.pt

    _half_write_then_enospc(monkeypatch, second_resume)
    runs = tmp_path / "runs"
    result = run("train", "navigation", "--steps", "256", "--runs", runs, *TINY_TRAIN)
    assert result.exit_code == 2, result.output
    (run_dir,) = runs.iterdir()
    assert f"no space left on device writing {run_dir / 'checkpoints' / 'resume.pt'}" in (
        result.output
    )
    assert f"resume with:\n  asrl train --resume {run_dir}" in result.output
    assert "Traceback" not in result.output
    assert load_resume(run_dir / "checkpoints" / "resume.pt")["update"] == 1
    assert leftovers(run_dir) == []


GRID = ["grid", "navigation", "--gammas", "2", "--episodes", "1"]


def test_an_interrupted_grid_is_marked_until_a_rerun_finishes_it(tmp_path, monkeypatch):
    from asrl_cli.evaluation import cells

    out = tmp_path / "grid"
    real, ran = cells.execute_cell, []

    def second_cell_interrupted(*args, **kwargs):
        ran.append(args[1])
        if len(ran) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(cells, "execute_cell", second_cell_interrupted)
    result = run(*GRID, "--out", out)
    assert result.exit_code == 130, result.output
    assert f"{out} is marked incomplete" in result.output and "Traceback" not in result.output
    assert (out / outputs.INCOMPLETE).read_text().startswith("asrl grid")
    assert not (out / "results.csv").exists()
    assert [p.name for p in (out / "cells").iterdir()] == [ran[0]]  # the finished cell, whole
    refused = run("report", out, "--out", tmp_path / "report")
    assert refused.exit_code == 2 and "marked incomplete" in refused.output
    monkeypatch.undo()
    assert run(*GRID, "--out", out).exit_code == 0
    assert not (out / outputs.INCOMPLETE).exists() and (out / "results.csv").is_file()
    assert leftovers(out) == []


def test_a_full_disk_in_a_grid_cell_is_exit_2_and_leaves_no_half_cell(tmp_path, monkeypatch):
    out = tmp_path / "grid"
    _half_write_then_enospc(monkeypatch, lambda tmp: tmp.name.startswith(".episodes."))
    result = run(*GRID, "--out", out)
    assert result.exit_code == 2, result.output
    assert "no space left on device writing" in result.output
    assert "marked incomplete" in result.output and "Traceback" not in result.output
    assert list((out / "cells").glob("*/summary.json")) == [] and leftovers(out) == []


def test_a_full_disk_leaves_no_half_row_in_progress_csv(tmp_path, monkeypatch):
    from asrl_cli.rl import trainer

    progress = trainer._ProgressCSV(tmp_path / "progress.csv", keep_until=None)
    progress.append({"update": 1, "steps": 64})
    before = (tmp_path / "progress.csv").read_bytes()
    real_write = os.write

    def half(fd, data):
        real_write(fd, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(trainer.os, "write", half)
    with pytest.raises(OSError):
        progress.append({"update": 2, "steps": 128})
    monkeypatch.undo()
    assert (tmp_path / "progress.csv").read_bytes() == before


def test_atomic_writes_leave_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "results.csv"
    target.write_text("old\n")
    _half_write_then_enospc(monkeypatch)
    with pytest.raises(outputs.NoSpace, match="no space left on device writing"):
        outputs.write_text(target, "new\n" * 1000)
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["results.csv"]
    monkeypatch.undo()
    with pytest.raises(KeyboardInterrupt):
        with outputs.replacing(target) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert [p.name for p in tmp_path.iterdir()] == ["results.csv"]


def _strict_json(text: str):
    """Parse as a strict JSON reader (jq, JavaScript) would: no NaN / Infinity tokens."""

    def refuse(token: str):
        raise ValueError(f"{token} is not JSON")

    return json.loads(text, parse_constant=refuse)


def test_a_figure_with_no_value_is_written_as_null_and_read_back_as_nan(tmp_path):
    summary = {
        "success_rate": 0.0,
        "mean_time_to_arrival_s": float("nan"),
        "mean_time_to_arrival_s_ci95": (float("nan"), float("inf")),
        "nested": {"bound": float("-inf"), "values": [1.5, float("nan")]},
        "versions": {"asrl": "1"},
    }
    path = outputs.write_json(tmp_path / "summary.json", summary)
    data = _strict_json(path.read_text())
    assert data["mean_time_to_arrival_s"] is None
    assert data["mean_time_to_arrival_s_ci95"] == [None, None]
    assert data["nested"] == {"bound": None, "values": [1.5, None]}
    row = summary_row(data)
    assert math.isnan(row["mean_time_to_arrival_s"])
    assert math.isnan(row["mean_time_to_arrival_s_ci95_lo"])
    assert row["success_rate"] == 0.0


@pytest.mark.parametrize(
    "path",
    sorted(
        p.relative_to(ROOT)
        for folder in ("policies", "docs", "scenarios", "tracks")
        for p in (ROOT / folder).rglob("*.json")
    ),
    ids=str,
)
def test_every_shipped_json_file_is_strict_json(path):
    _strict_json((ROOT / path).read_text())


def _unshare_available() -> bool:
    if not shutil.which("unshare"):
        return False
    probe = "mkdir -p /tmp/.asrl-probe && mount -t tmpfs -o size=64k tmpfs /tmp/.asrl-probe"
    done = subprocess.run(["unshare", "-Urm", "sh", "-c", probe], capture_output=True)
    return done.returncode == 0


def _in_tiny_tmpfs(tmp_path: Path, size: str, script: str) -> subprocess.CompletedProcess:
    """Run `script` with $M a fresh tmpfs of `size` (its own mount namespace) and $ASRL the
    command line."""
    mount = tmp_path / "disk"
    mount.mkdir()
    asrl = shlex.join([sys.executable, "-m", "asrl_cli.cli"])
    text = f"set -u\nM={shlex.quote(str(mount))}\nASRL={shlex.quote(asrl)}\n"
    text += f"mount -t tmpfs -o size={size} tmpfs $M\n{script}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        ["unshare", "-Urm", "sh", "-c", text],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


needs_tmpfs = pytest.mark.skipif(
    not _unshare_available(), reason="needs `unshare -Urm` to mount a tiny tmpfs"
)


@needs_tmpfs
def test_a_full_tmpfs_is_refused_before_the_run(tmp_path):
    eval_args = shlex.join([*EVAL, "--episodes", "2", "--out"])
    script = (
        "dd if=/dev/zero of=$M/fill bs=4k 2>/dev/null\n"
        f"$ASRL {eval_args} $M/out >/dev/null\nrc=$?\nls -A $M\nexit $rc\n"
    )
    done = _in_tiny_tmpfs(tmp_path, "1m", script)
    assert done.returncode == 2, done
    assert "free on its file system" in done.stderr and "Traceback" not in done.stderr
    assert done.stdout.split() == ["fill"]  # no OUT, no temporary file


@needs_tmpfs
def test_a_disk_that_fills_during_the_run_keeps_the_old_results(tmp_path):
    eval_args = shlex.join([*EVAL, "--episodes", "40", "--out"])
    script = (
        "mkdir $M/out && echo old > $M/out/summary.json && echo old > $M/out/episodes.csv\n"
        f"$ASRL {eval_args} $M/out >/dev/null &\npid=$!\n"
        "while [ ! -e $M/out/INCOMPLETE ]; do sleep 0.05; done\n"
        "dd if=/dev/zero of=$M/fill bs=4k 2>/dev/null\n"
        "wait $pid\nrc=$?\ncat $M/out/summary.json $M/out/episodes.csv\nls -A $M/out\nexit $rc\n"
    )
    done = _in_tiny_tmpfs(tmp_path, "2m", script)
    assert done.returncode == 2, done
    assert "no space left on device writing" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stdout.split()
    assert lines[:2] == ["old", "old"]  # the earlier results, whole
    assert sorted(lines[2:]) == ["INCOMPLETE", "episodes.csv", "summary.json"]


# ------------------------------------------------------------------ Ctrl-C


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_of_eval_keeps_old_results_marked_and_holds_out_meanwhile(tmp_path):
    out = tmp_path / "out"
    assert run(*EVAL, "--episodes", "1", "--record", "1", "--out", out).exit_code == 0
    before = snapshot(out)
    # far more episodes than the test lasts: it is interrupted long before the end (500 once
    # finished first on a busy machine while the second command started)
    proc = cli_process(*EVAL, "--episodes", "20000", "--out", out)
    try:
        wait_for(lambda: (out / outputs.INCOMPLETE).exists(), 180, proc)
        second = run(*EVAL, "--episodes", "1", "--out", out)  # while the first one runs
        assert second.exit_code == 2, second.output
        assert f"being written by another asrl command (asrl eval, pid {proc.pid}" in (
            second.output
        )
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted: no results were written" in stderr
    assert f"{out} is marked incomplete" in stderr and "Traceback" not in stderr
    after = snapshot(out)
    assert after.pop(outputs.INCOMPLETE)
    assert after == before and leftovers(out) == []
    refused = run("report", out, "--out", tmp_path / "report")
    assert refused.exit_code == 2 and "is marked incomplete" in refused.output, refused.output


def _workers_of(pid: int) -> list[int]:
    """Live multiprocessing workers (spawn_main) whose parent is `pid`."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid and fields[0] != "Z" and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_ctrl_c_of_a_parallel_eval_stops_its_workers_at_once(tmp_path):
    """SIGINT to the command alone (not its process group): the workers are ended, not waited
    for until they finish their chunks."""
    out = tmp_path / "out"
    proc = cli_process(*EVAL, "--episodes", "100000", "--workers", "2", "--out", out)
    try:
        wait_for(lambda: len(_workers_of(proc.pid)) == 2, 180, proc)
        wait_for(lambda: (out / outputs.INCOMPLETE).exists(), 180, proc)
        workers = _workers_of(proc.pid)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted: no results were written" in stderr and "Traceback" not in stderr
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers)
    assert not out.exists()  # it was new: nothing of this run is left


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_of_train_prints_the_checkpoint_and_the_resume_command(tmp_path):
    runs = tmp_path / "runs"
    proc = cli_process("train", "navigation", "--steps", "1280", "--runs", runs, *TINY_TRAIN)
    try:
        wait_for(lambda: any(runs.glob("*/checkpoints/resume.pt")), 300, proc)
        (run_dir,) = runs.iterdir()
        second = run("train", "--resume", run_dir, "--no-progress")  # while it trains
        assert second.exit_code == 2, second.output
        assert f"run {run_dir} is being written by another asrl command (asrl train" in (
            second.output
        )
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert f"interrupted: the last checkpoint is {run_dir / 'checkpoints' / 'resume.pt'}" in stderr
    assert "Traceback" not in stderr and leftovers(run_dir) == []
    command = stderr.strip().splitlines()[-1].strip()
    assert command == shlex.join(["asrl", "train", "--resume", str(run_dir)])
    resumed = run(*shlex.split(command)[1:], "--no-progress")  # the printed command, as is
    assert resumed.exit_code == 0, resumed.output
    updates = (run_dir / "progress.csv").read_text().strip().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in updates] == list(range(1, 21))


def test_a_file_system_without_flock_writes_unlocked_not_refused(tmp_path, monkeypatch):
    import errno

    def flock_failing_with(code):
        def flock(fd, op):
            raise OSError(code, os.strerror(code))

        return flock

    monkeypatch.setattr(outputs.fcntl, "flock", flock_failing_with(errno.ENOLCK))  # some NFS
    with outputs.claim_dir(tmp_path / "nfs", command="asrl eval"):
        assert outputs.holder_of(tmp_path / "nfs") is None  # nothing can be told there
    monkeypatch.setattr(outputs.fcntl, "flock", flock_failing_with(errno.EBADF))
    with pytest.raises(outputs.OutputError, match="cannot lock it"):
        with outputs.claim_dir(tmp_path / "odd", command="asrl eval"):
            pass
