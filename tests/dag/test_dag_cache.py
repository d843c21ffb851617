"""The DVC caching story on the smoke DAG, asserted from DVC's own output.

Run after `make smoke` (CI does: `make test-dag`); deselected from `make test` because it drives
the real pipeline. A meta-network param change reruns exactly train_meta -> generate ->
evaluate -> report of the fold and nothing upstream; a no-op repro runs nothing; switching the
param back and deleting an output both restore from DVC's cache without recomputing.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
DVC = str(Path(sys.executable).parent / "dvc")
pytestmark = pytest.mark.dag
TARGET = "report@goal"


def dvc(*args: str) -> str:
    env_path = str(Path(sys.executable).parent)
    import os

    env = {**os.environ, "PATH": env_path + os.pathsep + os.environ.get("PATH", "")}
    p = subprocess.run([DVC, *args], cwd=ROOT, capture_output=True, text=True, env=env)
    out = p.stdout + p.stderr
    assert p.returncode == 0, f"dvc {' '.join(args)} failed ({p.returncode}):\n{out[-4000:]}"
    return out


ALWAYS = {"sources"}  # always_changed: fingerprints the files behind path params (a stat walk)


def ran(out: str) -> set[str]:
    """The stages DVC ran, less the always-run `sources` (checked to have run, and to have
    changed nothing downstream, by every caller: an unchanged output reruns nothing)."""
    got = set(re.findall(r"Running stage '([^']+)'", out))
    assert ALWAYS <= got, out[-3000:]
    return got - ALWAYS


def tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(path)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def smoke_dag():
    from wizard_core.io.profiles import use_profile

    params = ROOT / "params.yaml"
    saved = params.read_text()
    use_profile("smoke", ROOT)
    dvc("repro", TARGET)  # up to date (restored from the cache where it can be)
    yield params
    params.write_text(saved)


def test_metanet_param_change_reruns_exactly_its_downstream(smoke_dag):
    params = smoke_dag
    original = params.read_text()
    header = "".join(line + "\n" for line in original.splitlines() if line.startswith("#"))
    p = yaml.safe_load(original)
    p["metanet"]["dropout"] = round(float(p["metanet"]["dropout"]) + 0.05, 4)
    params.write_text(header + yaml.safe_dump(p, sort_keys=False))
    try:
        out = dvc("repro", "--no-run-cache", TARGET)
        assert ran(out) == {"train_meta@goal", "generate@goal", "evaluate@goal", "report@goal"}, out[-3000:]
        assert "didn't change, skipping" in out  # the upstream stages were checked, not rerun
        # a log a user can read: no traceback, and no encoder banner (third-party noise)
        assert "Traceback (most recent call last)" not in out and "Svt[info]" not in out, out[-3000:]
        assert "No private macro file found" not in out, out[-3000:]  # robosuite's import banner
        again = dvc("repro", TARGET)
        assert ran(again) == set(), again[-3000:]
    finally:
        params.write_text(original)
    back = dvc("repro", TARGET)  # the original param values: every output comes back from the run cache
    assert ran(back) == set(), back[-3000:]


def test_deleted_output_is_restored_from_cache_without_recomputing(smoke_dag):
    target = ROOT / "artifacts" / "metanet" / "goal"
    before = tree_digest(target)
    shutil.rmtree(target)
    out = dvc("repro", TARGET)
    assert ran(out) == set(), out[-3000:]
    assert target.is_dir() and tree_digest(target) == before


@pytest.mark.parametrize("stage,output", [("demos@libero_goal", "demos/libero_goal"),
                                          ("embed@libero_goal", "embeddings/libero_goal")])
def test_a_data_stage_rerun_on_the_same_inputs_changes_nothing_downstream(smoke_dag, stage, output):
    """Its output is the same bytes (no wall time, key order independent of the hash seed), so
    DVC sees every stage below it unchanged: a wiped cache or a fresh clone trains nothing again."""
    target = ROOT / "artifacts" / output
    before = tree_digest(target)
    forced = dvc("repro", "--force", "--single-item", stage)
    assert f"Running stage '{stage}'" in forced, forced[-3000:]
    assert tree_digest(target) == before
    out = dvc("repro", TARGET)
    assert ran(out) == set(), out[-3000:]
