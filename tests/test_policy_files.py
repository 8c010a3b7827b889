"""Policy files carry a sha256 seal: a flipped bit anywhere is refused as corrupted, a cut file
as truncated, before anything is unpickled; a sealed file that would run code is still refused;
the shipped policies are sealed without a byte of their payload changed."""

from __future__ import annotations

import hashlib
import io
import pickle
import warnings
import zipfile
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.rl import LoadedPolicy
from asrl_cli.rl.checkpoint import (
    SEAL_LENGTH,
    PolicyFileError,
    UnsealedFileWarning,
    check_seal,
    load_policy_file,
    payload_sha256,
    safe_torch_load,
    seal,
    seal_file,
)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "policies").glob("*.pt"))
POLICY = ROOT / "policies" / "navigation.pt"
runner = CliRunner()


def unsealed(data: bytes) -> bytes:
    """The torch.save archive inside a sealed file (as asrl wrote files before sealing)."""
    return data[: -SEAL_LENGTH - 2] + b"\0\0"


def member_offsets(data: bytes) -> dict[str, int]:
    """Byte offset of each zip member's data (after its local header)."""
    offsets = {}
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        for info in archive.infolist():
            start = info.header_offset
            name_len = int.from_bytes(data[start + 26 : start + 28], "little")
            extra_len = int.from_bytes(data[start + 28 : start + 30], "little")
            offsets[info.filename] = start + 30 + name_len + extra_len
    return offsets


def eval_policy(path: Path):
    args = ["eval", "--policy", str(path), "--scenario", "navigation", "--episodes", "1"]
    return runner.invoke(app, args)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_policies_are_sealed_and_load_without_warning(path):
    assert check_seal(path.read_bytes(), path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnsealedFileWarning)
        policy = LoadedPolicy.load(path)
    assert policy.card["action_heads"]


def test_sealing_changes_no_byte_of_the_payload(tmp_path):
    data = POLICY.read_bytes()
    legacy = tmp_path / "legacy.pt"
    legacy.write_bytes(unsealed(data))
    with pytest.warns(UnsealedFileWarning, match="carries no checksum"):
        before = load_policy_file(legacy)
    assert seal_file(legacy) is True and seal_file(legacy) is False
    assert legacy.read_bytes() == data  # the same bytes as the shipped file
    assert legacy.read_bytes()[: -SEAL_LENGTH - 2] == unsealed(data)[:-2]
    after = load_policy_file(legacy)
    assert after["card"] == before["card"]
    for name, tensor in before["state_dict"].items():
        assert torch.equal(tensor, after["state_dict"][name])
    # results keyed on the policy (grid cell ids) keep their key
    assert payload_sha256(legacy) == hashlib.sha256(unsealed(data)).hexdigest()


def test_a_flipped_bit_anywhere_is_refused_as_corrupted():
    data = POLICY.read_bytes()
    offsets = member_offsets(data)
    tensor = offsets["archive/data/0"]
    # every 61st byte, and every byte of the first header, of a tensor's first bytes, and of
    # the archive's end (central directory, end records, the seal)
    positions = set(range(0, len(data), 61)) | set(range(64)) | set(range(tensor, tensor + 64))
    positions |= set(range(len(data) - 400, len(data)))
    for pos in sorted(positions):
        flipped = bytearray(data)
        flipped[pos] ^= 1 << (pos % 8)
        with pytest.raises(PolicyFileError, match="is corrupted"):
            check_seal(bytes(flipped), POLICY)


@pytest.mark.parametrize("where", ["archive/data.pkl", "archive/data/0", "end"])
def test_eval_refuses_a_bit_flipped_policy(where, tmp_path):
    data = bytearray(POLICY.read_bytes())
    pos = len(data) - 30 if where == "end" else member_offsets(bytes(data))[where] + 17
    data[pos] ^= 0x04
    bad = tmp_path / "flipped.pt"
    bad.write_bytes(bytes(data))
    result = eval_policy(bad)
    assert result.exit_code == 2, result.output
    assert "is corrupted" in result.output and "Traceback" not in result.output


def test_a_truncated_policy_is_reported_as_truncated(tmp_path):
    data = POLICY.read_bytes()
    for size in (0, 1, 3, 4, 30, 1000, len(data) // 2, len(data) - SEAL_LENGTH - 23):
        with pytest.raises(PolicyFileError, match="is truncated"):
            check_seal(data[:size], POLICY)
    for size in (len(data) - SEAL_LENGTH - 1, len(data) - 40, len(data) - 1):
        with pytest.raises(PolicyFileError, match="is truncated"):
            check_seal(data[:size], POLICY)
    legacy = unsealed(data)
    for size in (len(legacy) // 3, len(legacy) - 1):
        with pytest.raises(PolicyFileError, match="is truncated"):
            check_seal(legacy[:size], POLICY)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) - 1000])
    result = eval_policy(cut)
    assert result.exit_code == 2, result.output
    assert "is truncated" in result.output and "Traceback" not in result.output


def test_an_unsealed_policy_still_evaluates_with_a_warning(tmp_path):
    legacy = tmp_path / "legacy.pt"
    legacy.write_bytes(unsealed(POLICY.read_bytes()))
    with pytest.warns(UnsealedFileWarning, match="seal_policy.py"):
        result = eval_policy(legacy)
    assert result.exit_code == 0, result.output


class _Payload:
    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")
def test_a_sealed_file_that_would_run_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    payload = _Payload()
    payload.marker = marker
    buffer = io.BytesIO()
    torch.save({"format": "asrl-policy", "card": payload}, buffer)
    bad = tmp_path / "evil.pt"
    bad.write_bytes(seal(buffer.getvalue()))  # a valid seal says nothing about the content
    with pytest.raises(PolicyFileError, match=r"weights_only=True"):
        safe_torch_load(bad)
    result = eval_policy(bad)
    assert result.exit_code == 2 and "Traceback" not in result.output
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(payload))  # not even a zip: refused before unpickling
    with pytest.raises(PolicyFileError, match="not a zip archive"):
        safe_torch_load(raw)
    assert not marker.exists()


def test_a_grid_with_a_damaged_policy_is_refused_before_any_cell(tmp_path):
    data = bytearray(POLICY.read_bytes())
    data[len(data) // 2] ^= 0x10
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(data))
    out = tmp_path / "grid"
    args = ["grid", "navigation", "--gammas", "1", "--episodes", "1", "--policy", str(bad)]
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert "is corrupted" in result.output and "Traceback" not in result.output
    assert not out.exists()  # nothing ran, nothing was written
