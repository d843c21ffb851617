"""Stage `baselines`: per fold, the nearest-neighbour expert choice, the mean adapter and MT-VLA."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import FOLD, PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    fold: str = FOLD,
    params: Path = PARAMS,
    metadataset: Path = typer.Option(Path("artifacts/metadataset"), help="built meta-dataset (evidence)"),
    experts: Path = typer.Option(Path("artifacts/experts"), help="experts folder"),
    demos: Path = typer.Option(Path("artifacts/demos"), help="demos folder"),
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="frozen backbone"),
    out: Path = typer.Option(Path("artifacts/baselines"), help="output folder (per fold inside)"),
) -> None:
    from wizard_core.backbone import load_backbone
    from wizard_core.evaluate.baselines import run_baselines
    from wizard_core.experts import PolicyTrainConfig
    from wizard_core.io.config import load_params, load_section
    from wizard_core.params import lora_settings

    p = load_params(params)
    res = run_baselines(fold, metadataset, experts, demos, load_backbone(backbone), lora_settings(p),
                        load_section(PolicyTrainConfig, "mt_vla", p), out / fold)
    nn = ", ".join(f"{t.split('/')[1]}->{v['neighbour']}" for t, v in res["nearest"].items())
    typer.echo(f"baselines {fold}: nearest {nn}; mean adapter of {len(res['mean_adapter']['experts'])} experts; "
               f"mt-vla {res['mt_vla']['steps']} steps, loss {res['mt_vla']['final_loss']:.4f}")


if __name__ == "__main__":
    run(app)
