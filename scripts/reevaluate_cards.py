"""Rerun the evaluation of shipped policy cards with the current code and rewrite their numbers
(table, "evaluated with" line, <name>_eval.json); training lines are kept.

    .venv/bin/python scripts/reevaluate_cards.py policies/navigation.pt [more.pt ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

from asrl_cli.evaluation.ship import reevaluate_card

if __name__ == "__main__":
    for name in sys.argv[1:] or sorted(str(p) for p in Path("policies").glob("*.pt")):
        print(f"wrote {reevaluate_card(Path(name))}", flush=True)
