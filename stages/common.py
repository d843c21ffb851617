"""Shared bits of the stage CLIs: environment defaults, the params file option, and `run`,
which ends a stage on one of the project's errors with its message instead of a traceback."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

from wizard_core.errors import run_cli

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("MUJOCO_GL", "egl")

PARAMS = typer.Option(Path("params.yaml"), "--params", help="params file (a profile's params.yaml)")


def _check_fold(fold: str) -> str:
    from wizard_core.io.folds import FOLDS

    if fold not in FOLDS:
        raise typer.BadParameter(f"unknown fold {fold!r}; one of {list(FOLDS)}")
    return fold


FOLD = typer.Option(..., "--fold", callback=_check_fold,
                    help="fold: spatial | object | goal | 10 (a held-out suite) | tasks")


def run(app: typer.Typer) -> None:
    """Run a stage CLI: a user error prints `<stage>: <Error>: message` and exits 2."""
    run_cli(app, Path(sys.argv[0]).stem if sys.argv and sys.argv[0] else "stage")
