"""Seal policy or resume files written before asrl sealed them (see asrl_cli/rl/checkpoint.py).

    .venv/bin/python scripts/seal_policy.py runs/navigation-*/checkpoints/best.pt

The seal (the file's sha256, as its zip archive comment) is appended; the tensors and the card
stay byte for byte, so the policy evaluates exactly as before. Seal only files you trust: the
seal says that the file has not changed since it was sealed, not who wrote it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from asrl_cli.rl.checkpoint import PolicyFileError, seal_file


def main(paths: list[str]) -> int:
    if not paths:
        sys.stderr.write(__doc__)
        return 2
    failed = 0
    for name in paths:
        try:
            sealed = seal_file(Path(name))
        except PolicyFileError as exc:
            sys.stderr.write(f"error: {exc}\n")
            failed += 1
            continue
        print(f"{'sealed' if sealed else 'already sealed'}: {name}")
    return 2 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
