"""Stage `experts` (phase 1) and, with --phase 2, `snapshots`: one LoRA expert per task of a
suite, tasks in parallel worker processes (one per core, one torch thread each)."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS, run

app = typer.Typer(add_completion=False)


@app.command()
def main(
    suite: str = typer.Option(..., help="LIBERO suite whose tasks get experts"),
    params: Path = PARAMS,
    phase: int = typer.Option(1, help="1: experts, 2: variance snapshots"),
    demos: Path = typer.Option(Path("artifacts/demos"), help="folder of per-suite demo datasets"),
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="frozen backbone"),
    experts: Path = typer.Option(Path("artifacts/experts"), help="experts folder (per suite/task)"),
    snapshots: Path = typer.Option(Path("artifacts/snapshots"), help="snapshots folder (phase 2)"),
    workers: int = typer.Option(0, help="parallel tasks (0: from params experts.workers)"),
    scene_init: Path = typer.Option(Path("artifacts/scene_init"), help="scene adapters the experts start from "
                                    "(phase 1; the scene_init stage's folder)"),
) -> None:
    from wizard_core.experts.stage import run_experts

    res = run_experts(suite, params, phase, demos, backbone, experts, snapshots, workers,
                      scene_init if phase == 1 else None)
    for r in res:
        typer.echo(f"{'expert' if phase == 1 else 'snapshots'} {r['task_id']}: {r['summary']}")


if __name__ == "__main__":
    run(app)
