"""Stage `warmstart` (`make warmstart FOLD=...`): fine-tune each held-out task of a fold from its
generated adapter and from the standard init with the same budget (`wizard_core/evaluate/warmstart.py`);
learning curves and steps to the expert go to artifacts/report/warmstart/<fold>/."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import FOLD, PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    fold: str = FOLD,
    params: Path = PARAMS,
    artifacts: Path = typer.Option(Path("artifacts"), help="root of the built pipeline (backbone, demos, experts)"),
    generated: Path = typer.Option(Path("artifacts/generated"), help="generated adapters (per fold inside)"),
    out: Path = typer.Option(Path("artifacts/report/warmstart"), help="output folder (per fold inside)"),
) -> None:
    from wizard_core.evaluate.warmstart import WarmStartConfig, run_warmstart, write_outputs
    from wizard_core.io.config import load_section
    from wizard_core.params import workers_config

    cfg = load_section(WarmStartConfig, "warmstart", params)
    rec = run_warmstart(fold, artifacts, generated / fold, params, out / fold, cfg.steps, cfg.every,
                        workers=cfg.workers, pool=workers_config(params))
    typer.echo(write_outputs(rec, out / fold))


if __name__ == "__main__":
    run(app)
