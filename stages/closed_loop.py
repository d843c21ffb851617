"""Stage `closed_loop`: DART demos for a few tasks, their LoRA experts, and base, reference rows
and expert in closed loop on official init states (`wizard_core/evaluate/closed_loop.py`); the table goes
to artifacts/report/closed-loop/."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    params: Path = PARAMS,
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="frozen backbone"),
    out: Path = typer.Option(Path("artifacts/closed-loop"), help="demos, experts, episodes and metrics"),
    report: Path = typer.Option(Path("artifacts/report/closed-loop"), help="table.md / table.csv"),
) -> None:
    from wizard_core.evaluate.closed_loop import ClosedLoopConfig, run_closed_loop
    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.experts import PolicyTrainConfig
    from wizard_core.io.config import load_params, load_section
    from wizard_core.params import lora_settings, sim_config, workers_config
    from wizard_core.sim.demos import DemosConfig

    p = load_params(params)
    m = run_closed_loop(load_section(ClosedLoopConfig, "closed_loop", p), load_section(DemosConfig, "demos", p),
                        load_section(PolicyTrainConfig, "experts", p), lora_settings(p),
                        load_section(EvalConfig, "evaluate", p), sim_config(p), backbone, out, report,
                        pool=workers_config(p))
    for meth in (k for k in m if k != "config"):
        s, e = m[meth]["success"]["avg"], m[meth]["action_error"]["avg"]
        typer.echo(f"closed_loop {meth:<14} success {('-' if s is None else f'{100 * s:.1f}%'):>7}  "
                   f"action error {e:.4f}")
    typer.echo((report / "table.md").read_text())


if __name__ == "__main__":
    run(app)
