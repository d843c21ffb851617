"""Stage `metadataset`: expert snapshots + evidence embeddings -> the tokenized meta-dataset."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    params: Path = PARAMS,
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="backbone the snapshots adapt"),
    snapshots: Path = typer.Option(Path("artifacts/snapshots"), help="<suite>/<NN>/ snapshot folders"),
    embeddings: Path = typer.Option(Path("artifacts/embeddings"), help="<suite>/ embedding folders"),
    out: Path = typer.Option(Path("artifacts/metadataset"), help="output folder"),
) -> None:
    """Tokenize every snapshot with the backbone's rulebook and join it with the evidence."""
    from wizard_core.metadataset import MetaDatasetConfig
    from wizard_core.metadataset.build import run_metadataset
    from wizard_core.params import load_section, lora_settings

    cfg = load_section(MetaDatasetConfig, "metadataset", params)
    meta = run_metadataset(backbone, snapshots, embeddings, out, cfg, lora_settings(params))
    typer.echo(f"metadataset: {meta['rows']} rows in {meta['shards']} shard(s), {meta['tokens']} tokens "
               f"of {meta['rank']}x{meta['width']} -> {out}")


if __name__ == "__main__":
    run(app)
