"""Shared bits of the stage CLIs: environment defaults and the params file option."""

from __future__ import annotations

import os
from pathlib import Path

import typer

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("MUJOCO_GL", "egl")

PARAMS = typer.Option(Path("params.yaml"), "--params", help="params file (a profile's params.yaml)")
