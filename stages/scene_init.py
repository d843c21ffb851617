"""Stage `scene_init`: a multi-task LoRA per synthetic suite that its scene's experts start from
(`experts_stage.scene_init`; disabled, it writes only scene_init.json and the experts start from B = 0)."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    params: Path = PARAMS,
    demos: Path = typer.Option(Path("artifacts/demos"), help="folder of per-suite demo datasets"),
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="frozen backbone"),
    out: Path = typer.Option(Path("artifacts/scene_init"), help="output folder"),
) -> None:
    """Train each synthetic suite's scene adapter on its clean tasks' training episodes."""
    from wizard_core.experts import PolicyTrainConfig
    from wizard_core.experts.scene import run_scene_init
    from wizard_core.experts.stage import ExpertsStageConfig
    from wizard_core.params import load_section, lora_settings

    cfg = load_section(ExpertsStageConfig, "experts_stage", params)
    rec = run_scene_init(cfg, load_section(PolicyTrainConfig, "experts", params), lora_settings(params), demos,
                         backbone, out)
    if not rec["scenes"]:
        typer.echo(f"scene_init: {'no synthetic suite with clean tasks' if cfg.scene_init else 'disabled'}; "
                   f"the experts start from B = 0 -> {out}")
    for suite, s in rec["scenes"].items():
        typer.echo(f"scene_init {suite} ({len(s['tasks'])} tasks, for {s['parent']} too): {s['steps']} steps, "
                   f"loss {s['final_loss']:.4f}, {s['seconds']:.0f}s")


if __name__ == "__main__":
    run(app)
