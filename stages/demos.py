"""Stage `demos`: a suite's demonstrations as a LeRobotDataset (scripted expert, or an existing
LeRobot-format LIBERO dataset), with recorded seeds, splits and a per-task report."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    suite: str = typer.Option(..., help="LIBERO suite, e.g. libero_goal"),
    params: Path = PARAMS,
    out: Path = typer.Option(Path("artifacts/demos"), help="output folder (per suite inside)"),
) -> None:
    """Generate (or import) SUITE's demonstrations into OUT/<suite>/."""
    from wizard_core.io.config import load_section
    from wizard_core.params import sim_config, workers_config
    from wizard_core.sim.demos import DemosConfig, run_demos

    rep = run_demos(suite, load_section(DemosConfig, "demos", params), out / suite, sim_cfg=sim_config(params),
                    pool=workers_config(params))
    short = ", ".join(t["task"].split("/")[1] + f":{t['kept']}" for t in rep["tasks"])
    typer.echo(f"demos {suite}: {rep['episodes']} episodes ({short}) in {rep['seconds']:.0f} s -> {out / suite}")
    if rep.get("tasks_without_enough_demos"):
        typer.echo(f"  too few demos to split (excluded downstream): {', '.join(rep['tasks_without_enough_demos'])}")


if __name__ == "__main__":
    run(app)
