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
    from wizard_core.io.folds import SUITES
    from wizard_core.metadataset import MetaDatasetConfig, build_metadataset, list_snapshots
    from wizard_core.metadataset.build import rulebook_for
    from wizard_core.params import load_section, lora_settings
    from wizard_core.tokenize.plans import plan_for_model

    cfg = load_section(MetaDatasetConfig, "metadataset", params)
    lora = lora_settings(params)
    from wizard_core.backbone import load_backbone

    bb = load_backbone(backbone)
    plan = plan_for_model(bb.policy, lora.rank, rulebook_for(bb))
    dirs = sorted(p for p in embeddings.iterdir() if p.name in SUITES and (p / "meta.json").is_file())
    from dataclasses import asdict

    meta = build_metadataset(plan, list_snapshots(snapshots), dirs, out, cfg, lora=asdict(lora))
    typer.echo(f"metadataset: {meta['rows']} rows in {meta['shards']} shard(s), {meta['tokens']} tokens "
               f"of {meta['rank']}x{meta['width']} -> {out}")


if __name__ == "__main__":
    run(app)
