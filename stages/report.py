"""Stage `report`: the fold's Table 1 (md, tex, csv) and per-task success plot."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import FOLD, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    fold: str = FOLD,
    eval_dir: Path = typer.Option(Path("artifacts/eval"), help="evaluate outputs (per fold inside)"),
    out: Path = typer.Option(Path("artifacts/report"), help="output folder (per fold inside)"),
) -> None:
    from wizard_core.evaluate.report import run_report

    res = run_report(eval_dir / fold, fold, out / fold)
    typer.echo(f"report {fold}: {res['table']}")
    typer.echo((out / fold / "table.md").read_text())


if __name__ == "__main__":
    run(app)
