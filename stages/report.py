"""Stage `report`: the fold's Table 1 (md, tex, csv), per-task success plot and t-SNE maps."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import FOLD, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    fold: str = FOLD,
    eval_dir: Path = typer.Option(Path("artifacts/eval"), help="evaluate outputs (per fold inside)"),
    metanet_dir: Path = typer.Option(Path("artifacts/metanet"), help="meta-networks (per fold inside)"),
    metadataset: Path = typer.Option(Path("artifacts/metadataset"), help="the meta-dataset (its evidence)"),
    out: Path = typer.Option(Path("artifacts/report"), help="output folder (per fold inside)"),
) -> None:
    from wizard_core.evaluate.report import run_report
    from wizard_core.evaluate.tsne import run_tsne

    res = run_report(eval_dir / fold, fold, out / fold)
    tsne = run_tsne(metadataset, metanet_dir / fold, fold, out / fold)
    typer.echo(f"t-SNE {fold} ({tsne['episodes']} episodes): suite silhouette z {tsne['z']['suite_silhouette']}, "
               f"latent {tsne['latent']['suite_silhouette']}")
    typer.echo(f"report {fold}: {res['table']}")
    typer.echo((out / fold / "table.md").read_text())


if __name__ == "__main__":
    run(app)
