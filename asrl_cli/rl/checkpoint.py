"""Policy files, resume checkpoints and atomic writes.

Policy file (``last.pt``, ``best.pt``; what ``LoadedPolicy.load`` reads) -- a ``torch.save``\\ d
dict of tensors and plain Python types only::

    {
      "format": "asrl-policy", "format_version": 1,
      "state_dict":     {name: Tensor}          # ActorCritic weights (actor heads and critics)
      "obs_normalizer": {"mean": f64 Tensor (obs_dim,), "var": f64 Tensor (obs_dim,),
                         "count": f64 Tensor (), "clip": float, "eps": float},
      "card": {
        "config": TrainConfig.to_dict(),
        "scenario": {"text": str, "sha256": str},
        "observation_space": space description (frame-stacked, what the network sees),
        "frame_observation_space": space description (one frame, what the env returns),
        "action_space": space description, "action_heads": {"action": n_a, "gamma": n_g},
        "versions": asrl_cli.provenance.provenance() (asrl, git commit, library versions),
        "seed": int, "update": int, "steps": int, "created_utc": str,
        "eval": last evaluation metrics (dict) or None,
      },
    }

A space description is ``{"type": "Box", "shape": [...], "dtype": str, "low": [...],
"high": [...]}``.

Resume checkpoint (``resume.pt``): ``{"format": "asrl-resume", "format_version": 1, "config",
"update", "global_step", "wall_s", "model", "optimizer", "pid", "obs_normalizer",
"reward_scaler", "rng": {"python", "numpy", "torch"}, "best", "last_eval", "scenario"}`` --
again tensors and plain types only.

Both are read with ``torch.load(path, weights_only=True)``: a file that needs anything else to
unpickle (a crafted pickle with ``__reduce__``, a pickled module object, a numpy array) is
refused with ``PolicyFileError`` before any of its code can run.

Both are sealed: ``torch.save``'s zip archive carries, as its archive comment (the last 76
bytes), ``asrl-sha256:`` and the hex sha256 of every byte before them -- the tensors, the card,
the zip's own records. ``torch.load`` reads a sealed file as any other; asrl checks the seal
first, so a flipped bit anywhere in the file is refused as corrupted and a cut-off file as
truncated (``PolicyFileError``), before anything is unpickled. The seal is an integrity check,
not a signature: anyone can seal a file, which is why ``weights_only=True`` stays. Files
written before asrl sealed them load with an ``UnsealedFileWarning``; ``seal_file`` seals one
in place without changing a byte of its payload.

All writes go to a temporary file in the same directory, are fsynced, then ``os.replace``\\ d
over the target (``asrl_cli.outputs``), so a kill at any moment leaves the previous complete
file in place, and a full disk is a ``NoSpace`` error.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import random
import struct
import warnings
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import gymnasium as gym
import numpy as np
import torch

from asrl_cli import outputs
from asrl_cli.provenance import provenance

POLICY_FORMAT = "asrl-policy"
RESUME_FORMAT = "asrl-resume"
FORMAT_VERSION = 1


class PolicyFileError(ValueError):
    """A policy or resume file is missing, unreadable, unsafe, corrupted, truncated, or not in
    the asrl format."""


class UnsealedFileWarning(UserWarning):
    """A policy or resume file without the checksum seal (written before asrl sealed them)."""


# --- atomic writes ---
def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Write a file atomically (``asrl_cli.outputs.write_with``).

    :param path: target file.
    :param write: writes the content to the open binary file.
    :return: the target path.
    :raises outputs.NoSpace: the disk is full (the previous file stays).
    """
    return outputs.write_with(path, write)


_PLAIN_SCALARS = (bool, int, float, str, bytes, type(None))


def check_plain(obj: Any, where: str = "checkpoint") -> None:
    """Raise ``TypeError`` unless ``obj`` is built only from tensors, dicts/lists/tuples and
    plain scalars (exact types: a ``str`` subclass such as ``torch.__version__`` or a numpy
    scalar would make the file unreadable with ``weights_only=True``)."""
    if isinstance(obj, torch.Tensor) or type(obj) in _PLAIN_SCALARS:
        return
    if type(obj) in (dict, OrderedDict):
        for key, value in obj.items():
            check_plain(key, f"{where} key")
            check_plain(value, f"{where}[{key!r}]")
        return
    if type(obj) in (list, tuple):
        for i, value in enumerate(obj):
            check_plain(value, f"{where}[{i}]")
        return
    kind = f"{type(obj).__module__}.{type(obj).__qualname__}"
    raise TypeError(f"{where} is a {kind}, not a plain type (tensor, dict, list, scalar)")


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """``torch.save``, sealed (``seal``), through ``atomic_write``, after ``check_plain``."""
    check_plain(obj, Path(path).name)
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return outputs.write_bytes(path, seal(buffer.getvalue()))


def atomic_write_text(text: str, path: str | Path) -> Path:
    """UTF-8 text through ``atomic_write``."""
    return outputs.write_text(path, text)


# --- the seal: a sha256 of the whole file in its zip archive comment ---
SEAL_PREFIX = b"asrl-sha256:"
SEAL_LENGTH = len(SEAL_PREFIX) + 64
_ZIP_START = b"PK\x03\x04"  # a local file header: every torch.save archive begins with one
_ZIP_END = b"PK\x05\x06"  # the end of central directory record
_ZIP_END_SIZE = 22  # its fixed part; the archive comment and its length close it
_HEX = frozenset(b"0123456789abcdef")


def seal(data: bytes) -> bytes:
    """``torch.save``'s archive with its seal: the comment length in the end record set to
    SEAL_LENGTH, then ``asrl-sha256:<hex>`` of everything before the comment.

    :param data: a zip archive without a comment (what ``torch.save`` writes).
    """
    if len(data) < _ZIP_END_SIZE or data[-_ZIP_END_SIZE:][:4] != _ZIP_END or data[-2:] != b"\0\0":
        raise ValueError("not a zip archive without a comment, as torch.save writes it")
    head = data[:-2] + struct.pack("<H", SEAL_LENGTH)
    return head + SEAL_PREFIX + hashlib.sha256(head).hexdigest().encode()


def check_seal(data: bytes, path: Path, what: str = "policy file") -> bool:
    """Check a file's seal: True if it is sealed and intact, False if it has none (an
    archive written before asrl sealed files).

    :param data: the file's bytes.
    :param path: the file, for messages.
    :param what: noun for messages.
    :raises PolicyFileError: corrupted (the sha256 does not match, the seal or the archive's
        end is damaged), truncated, or not a zip archive at all.
    """
    tail = data[-SEAL_LENGTH:]
    digest = tail[len(SEAL_PREFIX) :]
    if len(data) > SEAL_LENGTH + _ZIP_END_SIZE and tail.startswith(SEAL_PREFIX):
        if set(digest) <= _HEX:
            if hashlib.sha256(data[:-SEAL_LENGTH]).hexdigest().encode() != digest:
                raise _corrupted(path, what, "its bytes do not match the sha256 it carries")
            return True
    size = len(data)
    if size == 0:
        raise _truncated(path, what, "it is empty (0 bytes)")
    if _ZIP_START.startswith(data):
        raise _truncated(path, what, f"its {size} bytes end inside the first zip header")
    if not data.startswith(_ZIP_START):
        raise PolicyFileError(
            f"refusing to load {what} {path}: it is not a zip archive written by torch.save "
            "(asrl writes no other kind), so it is not unpickled at all, not even with "
            "weights_only=True"
        )
    # the end record sits within the last 64 KiB (its comment is at most 65535 bytes)
    end = data.rfind(_ZIP_END, max(0, size - _ZIP_END_SIZE - 0xFFFF))
    if end < 0 or end + _ZIP_END_SIZE > size:
        raise _truncated(path, what, f"its {size} bytes end before the end of its zip archive")
    (comment,) = struct.unpack("<H", data[end + _ZIP_END_SIZE - 2 : end + _ZIP_END_SIZE])
    stop = end + _ZIP_END_SIZE + comment
    if stop > size:
        raise _truncated(path, what, f"its zip archive needs {stop} bytes, the file has {size}")
    if stop < size:
        raise _corrupted(path, what, f"{size - stop} bytes follow the end of its zip archive")
    if comment == SEAL_LENGTH or data[end + _ZIP_END_SIZE :].startswith(SEAL_PREFIX[:4]):
        raise _corrupted(path, what, "its checksum seal is damaged")
    return False


def _corrupted(path: Path, what: str, reason: str) -> PolicyFileError:
    return PolicyFileError(
        f"refusing to load {what} {path}: it is corrupted ({reason}); a byte has changed "
        "since asrl wrote it: copy it again from where it came from"
    )


def _truncated(path: Path, what: str, reason: str) -> PolicyFileError:
    return PolicyFileError(
        f"refusing to load {what} {path}: it is truncated ({reason}): an interrupted write, "
        "copy or download; copy it again from where it came from"
    )


def _read(path: Path, what: str) -> bytes:
    if not path.is_file():
        raise PolicyFileError(f"{what} {path} does not exist")
    try:
        return path.read_bytes()
    except OSError as err:
        raise PolicyFileError(f"cannot read {what} {path}: {err.strerror}") from None


def payload_sha256(path: str | Path) -> str:
    """sha256 of a file's ``torch.save`` archive without its seal: a file and its sealed copy
    (``seal_file``) have the same one, so results keyed on a policy keep their key. The seal
    is checked first.

    :raises PolicyFileError: see ``check_seal``.
    """
    path = Path(path)
    data = _read(path, "policy file")
    if check_seal(data, path):
        data = data[: -SEAL_LENGTH - 2] + b"\0\0"
    return hashlib.sha256(data).hexdigest()


def seal_file(path: str | Path) -> bool:
    """Seal a policy or resume file written before asrl sealed them, in place; its payload
    stays byte for byte. False if it was sealed already.

    :raises PolicyFileError: the file is not a readable asrl policy or resume file.
    """
    path = Path(path)
    data = _read(path, "file")
    if check_seal(data, path, "file"):
        return False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsealedFileWarning)
        loaded = safe_torch_load(path, "file")
    if not isinstance(loaded, dict) or loaded.get("format") not in (POLICY_FORMAT, RESUME_FORMAT):
        raise PolicyFileError(f"{path} is not an asrl policy or resume file")
    outputs.write_bytes(path, seal(data))
    return True


# --- descriptions for the card ---
def describe_space(space: gym.Space) -> dict[str, Any]:
    """Plain-type description of a Box space (type, shape, dtype, low, high)."""
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"asrl policies need Box spaces, got {space}")
    return {
        "type": "Box",
        "shape": [int(s) for s in space.shape],
        "dtype": str(space.dtype),
        "low": [float(x) for x in np.asarray(space.low, dtype=np.float64).reshape(-1)],
        "high": [float(x) for x in np.asarray(space.high, dtype=np.float64).reshape(-1)],
    }


def software_versions() -> dict[str, str | bool | None]:
    """What software writes the card: ``asrl_cli.provenance.provenance()`` (asrl's version, the
    git commit and whether the tree was dirty, python, torch, numpy, casadi, osqp, gymnasium)."""
    return provenance()


def scenario_record(text: str) -> dict[str, str]:
    """``{"text", "sha256"}`` of the scenario source (sha256 of its UTF-8 bytes)."""
    return {"text": text, "sha256": hashlib.sha256(text.encode("utf-8")).hexdigest()}


def make_card(
    *,
    config: dict[str, Any],
    scenario_text: str,
    observation_space: gym.Space,
    frame_observation_space: gym.Space,
    action_space: gym.Space,
    action_heads: dict[str, int],
    seed: int,
    update: int,
    steps: int,
    eval_metrics: dict[str, Any] | None,
) -> dict[str, Any]:
    """The training card stored in every policy file (see the module docstring).

    :param config: ``TrainConfig.to_dict()``.
    :param scenario_text: scenario source given by the caller (may be empty).
    :param observation_space: frame-stacked observation space (network input).
    :param frame_observation_space: the env's own (single-frame) observation space.
    :param action_space: the env's action space.
    :param action_heads: ordered head sizes.
    :param seed: run seed.
    :param update: completed updates.
    :param steps: env steps so far (all envs).
    :param eval_metrics: metrics of the evaluation this file relates to, or None.
    """
    return {
        "config": dict(config),
        "scenario": scenario_record(scenario_text),
        "observation_space": describe_space(observation_space),
        "frame_observation_space": describe_space(frame_observation_space),
        "action_space": describe_space(action_space),
        "action_heads": {str(k): int(v) for k, v in action_heads.items()},
        "versions": software_versions(),
        "seed": int(seed),
        "update": int(update),
        "steps": int(steps),
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "eval": None if eval_metrics is None else dict(eval_metrics),
    }


# --- policy files ---
def save_policy(
    path: str | Path,
    state_dict: dict[str, torch.Tensor],
    obs_normalizer: dict[str, Any],
    card: dict[str, Any],
) -> Path:
    """Write a policy file atomically.

    :param path: target ``.pt`` path.
    :param state_dict: ``ActorCritic.state_dict()``.
    :param obs_normalizer: ``ObsNormalizer.state_dict()``.
    :param card: ``make_card(...)``.
    """
    payload = {
        "format": POLICY_FORMAT,
        "format_version": FORMAT_VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()},
        "obs_normalizer": obs_normalizer,
        "card": card,
    }
    return atomic_torch_save(payload, path)


def safe_torch_load(path: str | Path, what: str = "policy file") -> Any:
    """Check the file's seal (``check_seal``), then ``torch.load(weights_only=True)`` with
    every failure turned into ``PolicyFileError``; nothing in the file can execute code. A file
    without a seal loads with an ``UnsealedFileWarning``.

    :param path: file to read.
    :param what: noun for error messages.
    """
    path = Path(path)
    data = _read(path, what)
    if not check_seal(data, path, what):
        warnings.warn(
            f"{what} {path} carries no checksum (written before asrl sealed its files), so a "
            "damaged copy would go unnoticed; seal it with `python scripts/seal_policy.py "
            f"{path}` once you trust it",
            UnsealedFileWarning,
            stacklevel=3,
        )
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # UnpicklingError, RuntimeError (bad zip), EOFError, ...
        lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
        detail = next((ln for ln in lines if "WeightsUnpickler error" in ln), None)
        detail = detail or (lines[0] if lines else type(err).__name__)
        raise PolicyFileError(
            f"refusing to load {what} {path}: it is not a plain tensors-and-Python-types "
            f"file readable with torch.load(weights_only=True) ({type(err).__name__}: "
            f"{detail[:300]}). Only load files written by asrl from sources you trust."
        ) from None


def _require(condition: bool, path: Path, message: str) -> None:
    if not condition:
        raise PolicyFileError(f"{path} is not a valid asrl policy file: {message}")


def load_policy_file(path: str | Path) -> dict[str, Any]:
    """Read and validate a policy file (see the module docstring for the layout).

    :param path: ``.pt`` policy file.
    :raises PolicyFileError: unsafe, unreadable or malformed file.
    """
    path = Path(path)
    data = safe_torch_load(path, "policy file")
    _require(isinstance(data, dict), path, f"top level is {type(data).__name__}, not dict")
    if data.get("format") == RESUME_FORMAT:
        raise PolicyFileError(
            f"{path} is a resume checkpoint, not a policy; load last.pt or best.pt instead"
        )
    _require(data.get("format") == POLICY_FORMAT, path, f"format is {data.get('format')!r}")
    version = data.get("format_version")
    _require(
        isinstance(version, int) and version <= FORMAT_VERSION,
        path,
        f"format_version {version!r} is not supported by this asrl (<= {FORMAT_VERSION})",
    )
    sd = data.get("state_dict")
    _require(
        isinstance(sd, dict) and all(isinstance(v, torch.Tensor) for v in sd.values()),
        path,
        "state_dict must map names to tensors",
    )
    norm = data.get("obs_normalizer")
    _require(
        isinstance(norm, dict)
        and all(isinstance(norm.get(k), torch.Tensor) for k in ("mean", "var", "count")),
        path,
        "obs_normalizer must hold mean/var/count tensors",
    )
    card = data.get("card")
    _require(isinstance(card, dict), path, "missing card")
    for key in ("config", "observation_space", "action_space", "action_heads"):
        _require(key in card, path, f"card has no {key!r}")
    return data


# --- resume checkpoints ---
def save_resume(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``resume.pt`` atomically (``payload`` without the format keys)."""
    return atomic_torch_save(
        {"format": RESUME_FORMAT, "format_version": FORMAT_VERSION, **payload}, path
    )


def load_resume(path: str | Path) -> dict[str, Any]:
    """Read and check a resume checkpoint.

    :raises PolicyFileError: unsafe, unreadable or not a resume checkpoint.
    """
    path = Path(path)
    data = safe_torch_load(path, "resume checkpoint")
    if not isinstance(data, dict) or data.get("format") != RESUME_FORMAT:
        raise PolicyFileError(f"{path} is not an asrl resume checkpoint")
    if not isinstance(data.get("format_version"), int) or data["format_version"] > FORMAT_VERSION:
        raise PolicyFileError(f"{path}: unsupported resume format {data.get('format_version')!r}")
    return data


# --- RNG states as tensors / plain types ---
def capture_rng_state() -> dict[str, Any]:
    """States of python ``random``, numpy's global RNG and torch's CPU RNG."""
    py_version, py_state, py_gauss = random.getstate()
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state(legacy=True)
    return {
        "python": {
            "version": int(py_version),
            "state": torch.tensor(py_state, dtype=torch.int64),
            "gauss_next": py_gauss,
        },
        "numpy": {
            "name": str(np_name),
            "keys": torch.from_numpy(np.asarray(np_keys, dtype=np.int64)),
            "pos": int(np_pos),
            "has_gauss": int(np_has_gauss),
            "cached_gaussian": float(np_gauss),
        },
        "torch": torch.get_rng_state(),
    }


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of ``capture_rng_state``."""
    py = state["python"]
    random.setstate((py["version"], tuple(int(x) for x in py["state"].tolist()), py["gauss_next"]))
    npst = state["numpy"]
    np.random.set_state(
        (
            npst["name"],
            npst["keys"].numpy().astype(np.uint32),
            npst["pos"],
            npst["has_gauss"],
            npst["cached_gaussian"],
        )
    )
    torch.set_rng_state(state["torch"])
