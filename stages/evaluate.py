"""Stage `evaluate`: every method on the held-out suite's tasks (rollouts + offline error), then
the oracle ladder (offline, held-out and training tasks)."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import FOLD, PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    fold: str = FOLD,
    params: Path = PARAMS,
    artifacts: Path = typer.Option(Path("artifacts"), help="root of the pipeline's artifacts"),
    out: Path = typer.Option(Path("artifacts/eval"), help="output folder (per fold inside)"),
) -> None:
    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.evaluate.stage import run_evaluate
    from wizard_core.io.config import load_section
    from wizard_core.params import sim_config, workers_config

    cfg = load_section(EvalConfig, "evaluate", params)
    m = run_evaluate(fold, cfg, artifacts, out / fold, sim_cfg=sim_config(params), pool=workers_config(params))
    for meth, v in m.items():
        s, e = v["success"]["avg"], v["action_error"]["avg"]
        typer.echo(f"evaluate {fold} {meth:<18} success {('-' if s is None else f'{100 * s:.1f}%'):>7}  "
                   f"action error {('-' if e is None else f'{e:.4f}'):>8}")


if __name__ == "__main__":
    run(app)
