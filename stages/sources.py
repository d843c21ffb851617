"""Stage `sources`: fingerprints of the data that params name by path (`demos.root`,
`backbone.checkpoint`), for the stages that read them. Always run (a stat walk); writes
artifacts/sources/{demos,backbone}.json (wizard_core/io/sources.py)."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(params: Path = PARAMS,
         out: Path = typer.Option(Path("artifacts/sources"), help="output folder")) -> None:
    from wizard_core.io.config import load_params
    from wizard_core.io.sources import run_sources

    got = run_sources(load_params(params), out)
    typer.echo("sources: " + ", ".join(f"{k} {'-' if v is None else f'{v['files']} files'}" for k, v in got.items()))


if __name__ == "__main__":
    run(app)
