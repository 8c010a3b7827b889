"""Where commands write: an output is checked before any work starts, held by one command at a
time, and written so that nobody reads half a file or takes old results for new ones.

- ``claim_dir(path)`` / ``claim_file(path)``, before any episode or update runs: the target is
  not a file where a directory is meant (nor a directory where a file is meant), nothing on
  the way to it is a file, it can be created and written, and its file system has room for the
  first write. Then an exclusive ``fcntl.flock`` on a lock file (``OUT/.asrl-lock``; beside a
  file output, ``.<name>.asrl-lock``) holds it until the command ends: a second command on the
  same output is refused with the first one's pid, and the kernel drops the lock of a process
  that died, so a stale lock file never blocks. ``holder_of(path)`` tells, without writing,
  which live command holds a directory.
- ``write_json`` writes strict JSON: a figure that has no value (NaN, an infinite bound) is
  ``null``, because Python's ``NaN`` token is not JSON and jq, JavaScript or a strict parser
  refuse the whole file. Readers take ``null`` in a number's place as "no value".
- ``write_text`` / ``write_bytes`` / ``write_with`` / ``replacing``: every file goes to a
  hidden temporary name beside its target, is fsynced, then ``os.replace``\\ d over it. A
  failure or an interrupt deletes the temporary file; a full disk (ENOSPC, EDQUOT) is a
  ``NoSpace`` error naming the file, and the previous file stays whole.
- ``Claim.begin`` writes ``OUT/INCOMPLETE`` before the long work starts and ``Claim.finish``
  removes it after the last output is in place: an interrupted or failed run leaves the
  marker, so whatever results OUT holds from an earlier run never look current (``asrl
  report`` refuses such a directory). Results can also be staged (``Claim.staging`` then
  ``Claim.publish``): the previous set stays whole until the new one has been written in full.
  A directory that the command created and that holds nothing but this bookkeeping when it
  fails is removed again.

Imports nothing of asrl's: every layer that writes files may use it.
"""

from __future__ import annotations

import errno
import json
import math
import os
import secrets
import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: outputs are checked but not locked
    fcntl = None  # type: ignore[assignment]

LOCK_NAME = ".asrl-lock"
INCOMPLETE = "INCOMPLETE"
STAGING = ".incoming"
MIN_FREE_BYTES = 1 << 20
"""Free space asked of every output's file system beyond the command's own estimate: a disk
this full fails on the next log line or checkpoint anyway."""
NO_SPACE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})


class OutputError(Exception):
    """An output that cannot be written, as a message for people (the CLI exits with 2)."""


class OutputBusy(OutputError):
    """Another command holds the output's lock."""


class NoSpace(OutputError):
    """The output's file system is full (or over quota)."""


def is_no_space(exc: BaseException) -> bool:
    """Whether an exception (or one it was raised from) is a full disk or quota."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, NoSpace) or (isinstance(exc, OSError) and exc.errno in NO_SPACE_ERRNOS):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _mib(n: int) -> str:
    return f"{n / (1 << 20):.1f} MiB"


def no_space(path: Path, exc: BaseException | None = None) -> NoSpace:
    """The NoSpace error of a write to ``path`` that hit a full disk."""
    quota = isinstance(exc, OSError) and exc.errno == errno.EDQUOT
    reason = "disk quota exceeded" if quota else "no space left on device"
    try:
        free = f" ({_mib(shutil.disk_usage(_nearest_existing(path)).free)} free)"
    except OSError:
        free = ""
    return NoSpace(f"{reason} writing {path}{free}: free some space and run the command again")


# ------------------------------------------------------------------------------ atomic writes


def _temporary(path: Path) -> Path:
    """A hidden sibling with the target's suffix (writers such as imageio choose the format by
    it), unique per call so that two writers never share one."""
    return path.with_name(f".{path.stem}.{secrets.token_hex(4)}.part{path.suffix}")


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write ``path``'s new content to; when the block succeeds it
    is fsynced and moved over ``path``, when it fails it is deleted.

    :param path: the target file (its directory is created).
    :raises NoSpace: the disk filled up (the previous file is left as it was).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if exc.errno in NO_SPACE_ERRNOS:
            raise no_space(path, exc) from None
        raise
    tmp = _temporary(path)
    try:
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if is_no_space(exc) and not isinstance(exc, NoSpace):
            raise no_space(path, exc) from None
        raise
    _fsync_dir(path.parent)


def _open_new(path: Path) -> IO[bytes]:
    return open(path, "xb")


def write_with(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Write a file atomically: ``write(f)`` into a temporary binary file, then replace.

    :param path: target file.
    :param write: writes the content to the open binary file.
    :return: the target path.
    """
    path = Path(path)
    with replacing(path) as tmp:
        with _open_new(tmp) as f:
            write(f)
            f.flush()
    return path


def write_bytes(path: str | Path, data: bytes) -> Path:
    """``data`` as the whole new content of ``path``, atomically."""
    return write_with(path, lambda f: f.write(data))


def write_text(path: str | Path, text: str) -> Path:
    """UTF-8 ``text`` as the whole new content of ``path``, atomically."""
    return write_bytes(path, text.encode("utf-8"))


def json_ready(value: object) -> object:
    """``value`` with every non-finite float (NaN, ±inf) replaced by ``None``, recursively
    through dicts, lists and tuples: what JSON can hold."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value


def write_json(path: str | Path, value: object, *, indent: int | None = 2) -> Path:
    """``value`` as strict JSON (non-finite floats as ``null``), atomically."""
    text = json.dumps(json_ready(value), indent=indent, allow_nan=False)
    return write_text(path, text + "\n")


def copy_file(source: str | Path, path: str | Path) -> Path:
    """A copy of ``source`` at ``path``, atomically."""
    with replacing(path) as tmp:
        shutil.copyfile(source, tmp)
    return Path(path)


def save_figure(fig, path: str | Path, **savefig_kwargs) -> Path:
    """``fig.savefig`` to ``path`` (format from its suffix), atomically."""
    path = Path(path)
    fmt = path.suffix.lstrip(".") or "png"
    return write_with(path, lambda f: fig.savefig(f, format=fmt, **savefig_kwargs))


# ------------------------------------------------------------------------------ checks


def _nearest_existing(path: Path) -> Path:
    p = Path(os.path.abspath(path))
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _check_route(path: Path, label: str) -> Path:
    """Nothing on the way to ``path`` is a file, and its nearest existing ancestor is a
    writable directory; returns that ancestor."""
    existing = _nearest_existing(path)
    if not existing.is_dir():
        raise OutputError(
            f"{label} {path}: {existing} is a file, not a directory, so nothing can be "
            "created under it"
        )
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{label} {path}: {existing} is not writable")
    return existing


def _check_space(path: Path, label: str, need_bytes: int) -> None:
    """The file system of ``path`` (or of its nearest existing ancestor) has room for
    ``need_bytes`` plus MIN_FREE_BYTES."""
    existing = _nearest_existing(path)
    try:
        usage = shutil.disk_usage(existing)
    except OSError as exc:
        raise OutputError(
            f"{label} {path}: cannot read the free space of {existing}: {exc}"
        ) from None
    if usage.total == 0:  # a pseudo file system (/proc, /sys) tells nothing
        return
    need = int(need_bytes) + MIN_FREE_BYTES
    if usage.free < need:
        raise NoSpace(
            f"{label} {path}: only {_mib(usage.free)} free on its file system, this command "
            f"needs about {_mib(need)}: free some space or choose another {label}"
        )


def _make_dir(path: Path, label: str) -> bool:
    """Create ``path`` (and its parents); True if this call created it."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.mkdir()
        return True
    except FileExistsError:
        if not path.is_dir():
            raise OutputError(
                f"{label} {path} is a file, not a directory: give a directory"
            ) from None
        return False
    except OSError as exc:
        if exc.errno in NO_SPACE_ERRNOS:
            raise no_space(path, exc) from None
        raise OutputError(
            f"{label} {path}: cannot create a directory there ({exc.strerror})"
        ) from None


def check_dir(
    path: str | Path, need_bytes: int = 0, label: str = "--out", create: bool = False
) -> None:
    """Refuse, before any work, a directory output that cannot be written.

    :param path: the output directory (it need not exist yet).
    :param need_bytes: what the command expects to write first (MIN_FREE_BYTES is added).
    :param label: the option's name, for messages.
    :param create: also create it (the sure test that it can be).
    :raises OutputError: with the reason.
    """
    path = Path(path)
    if os.path.lexists(path) and not path.is_dir():
        raise OutputError(f"{label} {path} is a file, not a directory: give a directory")
    _check_route(path, label)
    if create:
        _make_dir(path, label)
    _check_space(path, label, need_bytes)


def check_file(path: str | Path, need_bytes: int = 0, label: str = "--out") -> None:
    """Refuse, before any work, a file output that cannot be written (see ``check_dir``)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{label} {path} is a directory: give a file name")
    if not path.name or path.name in (".", ".."):
        raise OutputError(f"{label} {path}: give a file name")
    _check_route(path.parent, label)  # the file itself may exist: it is replaced whole
    _check_space(path, label, need_bytes)


# ------------------------------------------------------------------------------ the lock


class _Lock:
    """An exclusive flock on ``file``, created if missing and deleted on release."""

    def __init__(self, file: Path, target: Path, label: str, command: str):
        self.file = file
        self.fd: int | None = None
        if fcntl is None:  # pragma: no cover
            return
        while True:
            try:
                fd = os.open(file, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                if exc.errno in NO_SPACE_ERRNOS:
                    raise no_space(file, exc) from None
                raise OutputError(
                    f"{label} {target}: cannot write there ({exc.strerror})"
                ) from None
            try:
                taken = _flock_soon(fd)
            except OSError as exc:
                os.close(fd)
                raise OutputError(f"{label} {target}: cannot lock it ({exc.strerror})") from None
            if not taken:
                holder = _read_holder(fd)
                os.close(fd)
                raise OutputBusy(
                    f"{label} {target} is being written by another asrl command ({holder}); "
                    f"wait for it to finish or choose another {label}"
                ) from None
            # The holder before us may have deleted the file between our open and our flock:
            # then we hold a lock on a file nobody else will open; take the new one.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(file))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self.fd = fd
        started = time.strftime("%Y-%m-%d %H:%M:%S")  # runs last days: the date too
        info = {"pid": os.getpid(), "command": command, "started": started}
        try:
            os.ftruncate(fd, 0)
            os.write(fd, (json.dumps(info) + "\n").encode())
        except OSError as exc:
            self.release()
            if exc.errno in NO_SPACE_ERRNOS:
                raise no_space(file, exc) from None
            raise OutputError(f"{label} {target}: cannot write there ({exc.strerror})") from None

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.file.unlink(missing_ok=True)  # while still holding it (see __init__)
        except OSError:
            pass
        os.close(self.fd)  # drops the lock
        self.fd = None


def _flock_soon(fd: int, tries: int = 5) -> bool:
    """An exclusive flock, retried for a few milliseconds: ``holder_of`` takes a shared lock
    for an instant to look, and that look must not refuse a command that starts meanwhile.
    A file system without flock (some NFS and FUSE mounts) counts as taken: the output is
    written unlocked rather than refused."""
    for attempt in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if attempt + 1 < tries:
                time.sleep(0.01)
        except OSError as exc:
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                return True
            raise
    return False


def holder_of(path: str | Path) -> str | None:
    """Who holds output directory ``path`` now ("asrl train, pid 123, since 2026-12-24
    10:41:11"), or None if no live command does. Only reads: it creates no lock file."""
    if fcntl is None:  # pragma: no cover
        return None
    try:
        fd = os.open(Path(path) / LOCK_NAME, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:  # no lock file: nobody has held it, or the last holder ended cleanly
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read_holder(fd)
        except OSError:  # no flock on this file system: nothing can be told
            return None
        fcntl.flock(fd, fcntl.LOCK_UN)  # free: a stale file of a process that died
        return None
    finally:
        os.close(fd)


def _read_holder(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        info = json.loads(os.read(fd, 4096).decode() or "{}")
    except (OSError, ValueError):
        info = {}
    if not info:
        return "its pid is not recorded yet"
    command, pid = info.get("command", "asrl"), info.get("pid", "?")
    return f"{command}, pid {pid}, since {info.get('started', '?')}"


# ------------------------------------------------------------------------------ claims


class Claim:
    """An output held by this command: see the module docstring."""

    def __init__(self, path: Path, kind: str, created: bool, command: str):
        self.path = path
        self.kind = kind
        self.created = created
        self.command = command
        self.outcome = "untouched"
        """After the claim ends: ``untouched`` (it failed before ``begin``), ``incomplete``
        (failed after: OUT/INCOMPLETE stays), ``removed`` (a directory it had created, with
        nothing else in it, deleted again) or ``complete``."""

    @property
    def marker(self) -> Path:
        return self.path / INCOMPLETE

    def begin(self, what: str = "") -> None:
        """Mark the directory incomplete until ``finish``: call it just before the long work.

        :param what: what a reader should know about the files present meanwhile.
        """
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        text = (
            f"{self.command} (pid {os.getpid()}) started writing here at {stamp} and has not "
            "finished: it is running, was interrupted, or failed.\n"
        )
        if what:
            text += what.rstrip("\n") + "\n"
        write_text(self.marker, text)
        self.outcome = "incomplete"

    def finish(self) -> None:
        """Every output is in place: drop the INCOMPLETE marker."""
        self.marker.unlink(missing_ok=True)
        _fsync_dir(self.path)
        self.outcome = "complete"

    def staging(self) -> Path:
        """A fresh hidden directory in OUT to write a result set into (see ``publish``)."""
        stage = self.path / STAGING
        if stage.exists():
            shutil.rmtree(stage)  # left by a run that was killed
        stage.mkdir()
        return stage

    def publish(self, replaces: Iterable[str] = ()) -> list[Path]:
        """Move everything in the staging directory into OUT, replacing entries of the same
        name; entries named in ``replaces`` that the new set lacks are removed, so OUT never
        mixes two runs' results. Under the INCOMPLETE marker, so a reader never takes the
        moment in between for a result.

        :return: the published paths.
        """
        stage = self.path / STAGING
        new = sorted(p.name for p in stage.iterdir())
        for name in sorted(set(replaces) - set(new)):
            _remove(self.path / name)
        published = []
        for name in new:
            target = self.path / name
            if (stage / name).is_dir() and target.exists():
                _remove(target)  # a directory cannot be replaced over a non-empty one
            os.replace(stage / name, target)
            published.append(target)
        stage.rmdir()
        _fsync_dir(self.path)
        return published

    def _abandon(self) -> None:
        """After a failure: drop the staging directory; a directory this command created and
        that holds nothing but the claim's bookkeeping goes too."""
        stage = self.path / STAGING
        if self.kind == "dir" and stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
        if self.kind != "dir" or not self.created:
            return
        try:
            left = {p.name for p in self.path.iterdir()}
        except OSError:
            return
        if left <= {INCOMPLETE, LOCK_NAME, STAGING}:
            self.marker.unlink(missing_ok=True)
            self.outcome = "removed"

    def describe(self) -> str:
        """What a failure left in the output, for the command's last message."""
        if self.outcome == "incomplete":
            return f"{self.path} is marked incomplete ({self.marker})"
        if self.outcome == "removed":
            return f"{self.path} was new and is removed again"
        return f"{self.path} is untouched"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


@contextmanager
def claim_dir(
    path: str | Path, *, command: str, need_bytes: int = 0, label: str = "--out"
) -> Iterator[Claim]:
    """Check, create and lock an output directory for the life of the block.

    :param path: the directory.
    :param command: what holds it, for the other command's message (``asrl eval``).
    :param need_bytes: the command's estimate of its first write.
    :param label: the option's name, for messages.
    :raises OutputError: the directory cannot be written, has no room, or is held by another
        command.
    """
    path = Path(path)
    if os.path.lexists(path) and not path.is_dir():
        raise OutputError(f"{label} {path} is a file, not a directory: give a directory")
    _check_route(path, label)
    _check_space(path, label, need_bytes)
    created = _make_dir(path, label)
    try:
        lock = _Lock(path / LOCK_NAME, path, label, command)
    except OutputError:
        if created:
            _rmdir_quietly(path)
        raise
    claim = Claim(path, "dir", created, command)
    try:
        yield claim
    except BaseException as exc:
        claim._abandon()
        if isinstance(exc, OutputError) and claim.outcome != "untouched":
            exc.args = (f"{exc.args[0]}; {claim.describe()}", *exc.args[1:])
        raise
    finally:
        lock.release()
        if claim.created and claim.outcome in ("untouched", "removed"):
            _rmdir_quietly(path)  # only if empty: nothing of value is ever deleted here


@contextmanager
def claim_file(
    path: str | Path, *, command: str, need_bytes: int = 0, label: str = "--out"
) -> Iterator[Claim]:
    """Check and lock a file output (its directory is created) for the life of the block; the
    lock file is ``.<name>.asrl-lock`` beside it. Write the file with ``write_*`` or
    ``replacing``, so that it is replaced whole or not at all."""
    path = Path(path)
    check_file(path, need_bytes, label)
    if not path.parent.is_dir():
        _make_dir(path.parent, label)
    lock = _Lock(path.with_name(f".{path.name}{LOCK_NAME}"), path, label, command)
    claim = Claim(path, "file", False, command)
    try:
        yield claim
    finally:
        lock.release()


def _rmdir_quietly(path: Path) -> None:
    try:
        path.rmdir()
    except OSError:
        pass
