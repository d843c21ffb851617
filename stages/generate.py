"""Stage `generate`: one adapter per held-out task of a fold, from its evidence, in one pass."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import FOLD, PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    fold: str = FOLD,
    params: Path = PARAMS,
    metanet: Path = typer.Option(Path("artifacts/metanet"), help="trained meta-networks (per fold)"),
    metadataset: Path = typer.Option(Path("artifacts/metadataset"), help="built meta-dataset (evidence, plan)"),
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="the frozen backbone"),
    out: Path = typer.Option(Path("artifacts/generated"), help="output folder (per fold inside)"),
) -> None:
    """Generate PEFT adapters under OUT/<fold>/<suite>/<NN>/."""
    from wizard_core.backbone import load_backbone
    from wizard_core.metanet.generate import run_generate
    from wizard_core.params import lora_settings

    rep = run_generate(metanet / fold, metadataset, load_backbone(backbone), lora_settings(params), out / fold, fold)
    typer.echo(f"generate {fold}: {len(rep['adapters'])} adapters, {rep['mean_seconds'] * 1e3:.1f} ms each, "
               f"peak RSS {rep['peak_rss_mb']:.0f} MB -> {out / fold}")


if __name__ == "__main__":
    run(app)
