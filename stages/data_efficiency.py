"""Stage `data_efficiency` (`make data-efficiency FOLD=...`): the meta-network trained on seeded
fractions of a fold's training tasks, scored on its held-out tasks offline and in closed loop
(`wizard_core/evaluate/dataeff.py`); table and plot go to artifacts/report/data-efficiency/<fold>/."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import FOLD, PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    fold: str = FOLD,
    params: Path = PARAMS,
    artifacts: Path = typer.Option(Path("artifacts"), help="root of the built pipeline (backbone, demos, experts, metadataset)"),
    out: Path = typer.Option(Path("artifacts/report/data-efficiency"), help="output folder (per fold inside)"),
) -> None:
    from wizard_core.evaluate.dataeff import DataEfficiencyConfig, run_data_efficiency, write_outputs
    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.io.config import load_section
    from wizard_core.params import sim_config, workers_config

    cfg = load_section(DataEfficiencyConfig, "data_efficiency", params)
    rec = run_data_efficiency(fold, artifacts, params, out / fold, cfg, evaluate=load_section(EvalConfig, "evaluate", params),
                              sim_cfg=sim_config(params), pool=workers_config(params))
    typer.echo(write_outputs(rec, out / fold))


if __name__ == "__main__":
    run(app)
