"""The project's user errors and the CLI runner that reports them without a traceback.

A `UserError` means bad input or a missing or stale artifact, and its message names the file,
key or value; each module's error class (ConfigError, DemoDataError, BackboneError, ...) derives
from it. This module imports nothing of the project, so the stages that use it do not depend
on every module that defines an error.
"""

from __future__ import annotations

import sys


class UserError(Exception):
    """Bad input or a missing / stale artifact (as opposed to a bug)."""


class WorkerDied(RuntimeError):
    """A worker process ended abruptly (killed for memory, or a native crash)."""


def run_cli(app, name: str) -> None:
    """Run a typer app: a user error (or a missing / existing file) prints `<name>: <Error>:
    message` and exits 2; a bug keeps its traceback."""
    try:
        app()
    except (UserError, WorkerDied, FileNotFoundError, FileExistsError) as e:
        print(f"{name}: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        sys.exit(2)
