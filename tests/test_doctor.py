"""`wizard doctor` passes on this machine and names what is wrong when something is."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from wizard_core.cli import app


@pytest.mark.sim
def test_doctor_cli_passes_for_one_suite():
    r = CliRunner().invoke(app, ["doctor", "--suite", "libero_goal"])
    assert r.exit_code == 0, r.output
    assert "ok   versions" in r.output and "ok   env:libero_goal" in r.output
    assert "ok   backbone" in r.output and "all 4 checks passed" in r.output


def test_doctor_names_a_failing_check(monkeypatch):
    import wizard_core.doctor as d

    monkeypatch.setitem(d.PINNED, "lerobot", "9.9.9")
    checks = {c.name: c for c in [d._run("versions", d.check_versions)]}
    assert not checks["versions"].ok and "lerobot" in checks["versions"].detail
    assert "9.9.9 required" in checks["versions"].detail


def test_doctor_exit_code_on_failure(monkeypatch):
    import wizard_core.doctor as d

    monkeypatch.setattr(d, "run_doctor", lambda params, suites=None: [d.Check("versions", False, "boom", 0.0)])
    r = CliRunner().invoke(app, ["doctor"])
    assert r.exit_code == 1 and "FAIL versions" in r.output and "failed: versions" in r.output
