"""Stage `pretrain`: the base VLA. Embedded default: train the tiny pi0.5 on the pretraining
suite's demos; paper profile: load a local pi0.5 checkpoint. Writes artifacts/backbone/."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    params: Path = PARAMS,
    demos: Path = typer.Option(Path("artifacts/demos"), help="folder of per-suite demo datasets"),
    suite: list[str] = typer.Option(["libero_90"], help="pretraining suite(s)"),
    out: Path = typer.Option(Path("artifacts/backbone"), help="output backbone folder"),
) -> None:
    from wizard_core.experts import PolicyTrainConfig, run_pretrain
    from wizard_core.io.config import load_params, load_section
    from wizard_core.params import backbone_config

    p = load_params(params)
    info = run_pretrain(backbone_config(p), [demos / s for s in suite], out, load_section(PolicyTrainConfig, "pretrain", p))
    if "copied" in info:  # the paper profile: a real checkpoint, no training here
        typer.echo(f"pretrain: copied pretrained backbone {info['copied']} -> {out}")
        return
    typer.echo(f"pretrain: {info['steps']} steps on {info['episodes']} episodes, final loss {info['final_loss']:.4f}, "
               f"{info['seconds']:.0f}s ({info['samples_per_s']:.1f} samples/s) -> {out}")


if __name__ == "__main__":
    run(app)
