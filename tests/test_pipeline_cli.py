"""`wizard pipeline --pull` runs `dvc repro --pull` (restores from the default remote's run cache)
and, without a default remote, stops before it renders params.yaml, naming the fix."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
DVC = str(Path(sys.executable).parent / "dvc")


def _repo(tmp_path, monkeypatch):
    shutil.copy(ROOT / "dvc.yaml", tmp_path / "dvc.yaml")
    subprocess.run([DVC, "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    monkeypatch.chdir(tmp_path)
    calls, rendered = [], []

    def repro(cmd, **kw):  # `dvc repro` recorded, not run
        calls.append(cmd)
        return 0

    monkeypatch.setattr(subprocess, "call", repro)
    monkeypatch.setattr("wizard_core.io.profiles.use_profile", lambda name, force=False: rendered.append(name))
    return calls, rendered


def test_pull_passes_through_to_dvc_repro_and_needs_a_default_remote(tmp_path, monkeypatch):
    from wizard_core.cli import app

    calls, rendered = _repo(tmp_path, monkeypatch)
    res = CliRunner().invoke(app, ["pipeline", "--profile", "smoke", "--fold", "goal", "--pull"])
    assert res.exit_code == 2 and "--pull needs a DVC default remote" in res.output
    assert calls == [] and rendered == []  # nothing rendered, nothing run

    subprocess.run([DVC, "remote", "add", "-q", "--local", "-d", "ci", str(tmp_path / "remote")], check=True)
    res = CliRunner().invoke(app, ["pipeline", "--profile", "smoke", "--fold", "goal", "--pull"])
    assert res.exit_code == 0, res.output
    assert rendered == ["smoke"] and [c[1:] for c in calls] == [["repro", "--pull", "report@goal"]]
    res = CliRunner().invoke(app, ["closed-loop", "--profile", "smoke"])  # without --pull: a plain repro
    assert res.exit_code == 0, res.output
    assert [c[1:] for c in calls][1:] == [["repro", "closed_loop"]]
