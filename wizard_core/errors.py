"""The project's user errors (bad input, a missing or stale artifact: each message names the
file, key or value) and the CLI runner that reports them without a traceback."""

from __future__ import annotations

import sys


def user_errors() -> tuple[type[BaseException], ...]:
    """The errors that mean bad input or a missing/stale artifact (each message names the file,
    key or value), as opposed to a bug, which keeps its traceback."""
    from wizard_core.backbone.build import BackboneError  # noqa: PLC0415
    from wizard_core.backbone.tokenizer import PromptError  # noqa: PLC0415
    from wizard_core.data.demos import DemoDataError  # noqa: PLC0415
    from wizard_core.evaluate.run import EvaluationError  # noqa: PLC0415
    from wizard_core.io.config import ConfigError  # noqa: PLC0415
    from wizard_core.io.folds import FoldError  # noqa: PLC0415
    from wizard_core.io.workers import WorkerDied  # noqa: PLC0415
    from wizard_core.lora.adapters import LoraConfigError  # noqa: PLC0415
    from wizard_core.metadataset.loader import MetaDataError  # noqa: PLC0415
    from wizard_core.metanet.adapt import EvidenceError  # noqa: PLC0415
    from wizard_core.sim.libero_setup import LiberoSetupError  # noqa: PLC0415
    from wizard_core.tokenize.rulebook import TokenizeError  # noqa: PLC0415
    from wizard_core.train.loop import TrainingError  # noqa: PLC0415

    return (BackboneError, PromptError, DemoDataError, EvaluationError, ConfigError, FoldError, WorkerDied,
            LoraConfigError, MetaDataError, EvidenceError, LiberoSetupError, TokenizeError, TrainingError,
            FileNotFoundError, FileExistsError)


def run_cli(app, name: str) -> None:
    """Run a typer app: a user error prints `<name>: <Error>: message` and exits 2 (a bug keeps
    its traceback)."""
    try:
        app()
    except Exception as e:  # noqa: BLE001 — filtered just below
        if not isinstance(e, user_errors()):
            raise
        print(f"{name}: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        sys.exit(2)
