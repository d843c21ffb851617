"""Stage `train_meta`: fit the meta-network on a fold's three training suites."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS

app = typer.Typer(add_completion=False)


@app.command()
def main(
    fold: str = typer.Option(..., help="held-out suite: spatial | object | goal | 10"),
    params: Path = PARAMS,
    metadataset: Path = typer.Option(Path("artifacts/metadataset"), help="built meta-dataset"),
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="backbone (recorded for `wizard adapt`)"),
    out: Path = typer.Option(Path("artifacts/metanet"), help="output folder (per fold inside)"),
) -> None:
    """Train the meta-network of FOLD; writes weights, curve.csv and metrics.json."""
    from dataclasses import asdict

    from wizard_core.embed.encoder import EmbedConfig
    from wizard_core.io.config import load_params, load_section
    from wizard_core.metadataset import EvidenceConfig
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.metanet.train import train_metanet
    from wizard_core.sim.libero_setup import FOLD_TO_SUITE
    from wizard_core.train import TrainConfig

    if fold not in FOLD_TO_SUITE:
        raise typer.BadParameter(f"unknown fold {fold!r}; one of {sorted(FOLD_TO_SUITE)}")
    p = load_params(params)
    m = train_metanet(
        metadataset, fold, out / fold, load_section(MetaNetConfig, "metanet", p), load_section(LossConfig, "loss", p),
        load_section(TrainConfig, "train_meta", p), load_section(EvidenceConfig, "evidence", p),
        extra_info={"backbone": str(backbone), "embed": asdict(load_section(EmbedConfig, "embed", p))},
    )
    typer.echo(f"train_meta {fold}: loss {m['final_loss']:.4f}, train cosine {m['train'].get('cosine', float('nan')):.3f}, "
               f"held-out cosine {(m['heldout'] or {}).get('summary', {}).get('cosine', float('nan')):.3f} -> {out / fold}")


if __name__ == "__main__":
    app()
