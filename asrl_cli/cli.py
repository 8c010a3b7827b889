"""The `asrl` entry point (`asrl_cli.cli:main`, `python -m asrl_cli.cli`): the app lives in
`asrl_cli.commands`, one file per command group."""

from __future__ import annotations

from asrl_cli.commands.app import app, main

__all__ = ["app", "main"]

if __name__ == "__main__":
    main()
