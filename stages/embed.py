"""Stage `embed`: a suite's evidence episodes -> sequence-aligned embeddings (frozen G_enc)."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    suite: str = typer.Option(..., help="LIBERO suite, e.g. libero_goal"),
    params: Path = PARAMS,
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="frozen backbone directory"),
    demos: Path = typer.Option(Path("artifacts/demos"), help="folder of per-suite demo datasets"),
    out: Path = typer.Option(Path("artifacts/embeddings"), help="output folder (per suite inside)"),
) -> None:
    """Embed every evidence episode of SUITE."""
    from wizard_core.backbone import load_backbone
    from wizard_core.embed.encoder import EmbedConfig
    from wizard_core.embed.stage import run_embed
    from wizard_core.io.config import load_section
    from wizard_core.libero.tasks import check_suite

    cfg = load_section(EmbedConfig, "embed", params)
    meta = run_embed(load_backbone(backbone), demos / check_suite(suite), out / suite, cfg, suite)
    if not meta["episodes"]:
        typer.echo(f"embed {suite}: no evidence episodes (no meta-training tasks) -> {out / suite}")
        return
    typer.echo(f"embed {suite}: {meta['episodes']} episodes -> {out / suite} "
               f"(length {meta['length']}, width {meta['width']}, {meta['seconds']:.1f}s)")


if __name__ == "__main__":
    run(app)
