"""`make sweep` on the smoke DAG (after `make smoke`): a 2-point grid queued as DVC experiments,
both run by the queue and listed by `dvc exp show` with their params; a rerun replaces them.
`wizard ablations` on the same DAG: a 2-point grid through the fold's evaluation, collected
into the ablations table from `dvc exp show`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
pytestmark = pytest.mark.dag


def run(*args: str) -> str:
    env = {**os.environ, "PATH": str(BIN) + os.pathsep + os.environ.get("PATH", "")}
    p = subprocess.run(list(args), cwd=ROOT, capture_output=True, text=True, env=env, timeout=1200)
    out = p.stdout + p.stderr
    assert p.returncode == 0, f"{' '.join(args)} failed ({p.returncode}):\n{out[-4000:]}"
    return out


@pytest.fixture()
def smoke_params():
    from wizard_core.io.profiles import use_profile

    params = ROOT / "params.yaml"
    saved = params.read_text()
    use_profile("smoke", ROOT)
    yield
    params.write_text(saved)
    names = set(run(str(BIN / "dvc"), "exp", "list", "--name-only").split())
    mine = sorted(names & {"smoke-0", "smoke-1", "abl-goal-shrink-0", "abl-goal-shrink-1"})
    if mine:
        run(str(BIN / "dvc"), "exp", "remove", "-q", *mine)
    run(str(BIN / "dvc"), "queue", "remove", "-q", "--all")


def test_a_two_point_grid_runs_on_the_queue_and_lists_in_exp_show(smoke_params):
    out = run(str(BIN / "wizard"), "sweep", "sweeps/smoke.yaml")
    assert "2/2 succeeded" in out, out[-3000:]
    shown = json.loads(run(str(BIN / "dvc"), "exp", "show", "--json"))
    exps = {}
    for commit in shown:
        for e in commit.get("experiments") or []:
            for rev in e.get("revs", []):
                if rev.get("name") in ("smoke-0", "smoke-1"):
                    exps[rev["name"]] = rev["data"]["params"]["params.yaml"]["data"]["train_meta"]["steps"]
    assert exps == {"smoke-0": 10, "smoke-1": 20}, json.dumps(shown)[-3000:]


def test_ablations_run_through_the_evaluation_and_collect_into_one_table(smoke_params, tmp_path):
    import csv

    grid = tmp_path / "ablations.yaml"
    grid.write_text("target: evaluate@{fold}\njobs: 2\nablations:\n  shrink: {metanet.shrink: [inner, none]}\n")
    out = run(str(BIN / "wizard"), "ablations", "--fold", "goal", "--file", str(grid), "--out", str(tmp_path / "out"))
    assert "2/2 succeeded" in out, out[-3000:]
    rows = list(csv.DictReader((tmp_path / "out" / "goal" / "ablations.csv").open()))
    assert [(r["experiment"], r["setting"]) for r in rows] == [("abl-goal-shrink-0", "shrink inner"),
                                                                ("abl-goal-shrink-1", "shrink none")]
    assert all(float(r["action_error"]) > 0 and float(r["base_error"]) > 0 for r in rows), rows
    # each row is its own experiment's evaluation (the smoke inner fold picks lambda 0: the mean adapter)
    assert rows[0]["action_error"] != rows[1]["action_error"]
