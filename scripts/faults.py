"""Fault injection on the smoke profile: kill each long stage with SIGKILL at a random point,
rerun it, and check that its outputs equal an uninterrupted run's; then change one param after
a finished run in the same folder and check that the output changes (no stale resume).

    .venv/bin/python scripts/faults.py [--kills N] [--seed S] [--work DIR] [--stages a,b] [--rotate N]

`--rotate N` runs N of the stages, picked by the seed (CI: two per run, the day of the year as
seed, so consecutive days cover all four).

Needs the smoke DAG's artifacts (`make smoke`): its libero_90 demos, backbone, experts,
baselines, meta-network and generated adapters are the stages' inputs. Every stage writes
into DIR, never into artifacts/. Files are compared byte for byte, except the fields that
time a run (seconds, samples/s), which each stage's comparison drops, named below. Writes
DIR/faults.json and DIR/faults.md; exits 1 on any mismatch.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wizard_core.io.profiles import render_profile  # noqa: E402

TIMING = {"seconds", "samples_per_s", "train_seconds"}  # keys that time a run, dropped before comparing


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in TIMING}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def digest(root: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """Relative path -> sha256 of every file under root (JSON files without their timing keys);
    hidden work files and `skip` patterns left out."""
    out = {}
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = str(f.relative_to(root))
        if any(part.startswith(".") for part in Path(rel).parts) or any(Path(rel).match(s) for s in skip):
            continue
        data = f.read_bytes()
        if f.suffix == ".json":
            data = json.dumps(_strip(json.loads(data)), sort_keys=True).encode()
        out[rel] = hashlib.sha256(data).hexdigest()
    return out


def params_file(path: Path, overrides: dict) -> Path:
    p = render_profile("smoke", ROOT)
    for key, value in overrides.items():
        d = p
        *parts, last = key.split(".")
        for q in parts:
            d = d[q]
        d[last] = value
    path.write_text(yaml.safe_dump(p, sort_keys=False))
    return path


def stages(work: Path) -> dict[str, dict]:
    """name -> command (given params file and output dir), what to compare, the param to change."""
    art = ROOT / "artifacts"
    py = [sys.executable, "-m"]
    return {
        "demos": dict(
            cmd=lambda p, o: [*py, "stages.demos", "--suite", "libero_goal", "--params", str(p), "--out", str(o)],
            outs=lambda o: o / "libero_goal", change=("demos.seed", 1), skip=()),
        "pretrain": dict(  # checkpoints every 10 of 40 steps, so a kill resumes mid-run
            cmd=lambda p, o: [*py, "stages.pretrain", "--params", str(p), "--demos", str(art / "demos"),
                              "--out", str(o / "backbone")],
            outs=lambda o: o / "backbone", change=("pretrain.train.lr", 5e-4), skip=()),
        "experts": dict(
            cmd=lambda p, o: [*py, "stages.experts", "--suite", "libero_goal", "--phase", "1", "--params", str(p),
                              "--backbone", str(art / "backbone"), "--demos", str(art / "demos"),
                              "--experts", str(o / "experts")],
            outs=lambda o: o / "experts", change=("experts.train.lr", 1e-3), skip=("*/checkpoint/*",)),
        "evaluate": dict(
            cmd=lambda p, o: [*py, "stages.evaluate", "--fold", "goal", "--params", str(p), "--artifacts", str(art),
                              "--out", str(o / "eval")],
            outs=lambda o: o / "eval" / "goal", change=("evaluate.seed", 1), skip=("videos/*", "logs/*")),
    }


BASE = {"pretrain.train.steps": 40, "pretrain.train.checkpoint_every": 10,  # a kill resumes mid-run
        "experts.train.checkpoint_every": 2, "experts.min_steps": 8,
        "demos.tasks_by_suite.libero_goal": [1],  # one task: the demos stage is the slowest to repeat
        "evaluate.methods": ["base", "wizard"]}  # two methods: the resume path is the same for all six


def run(cmd: list[str], log: Path, kill_after: float | None = None) -> tuple[int, float, bool]:
    """-> (exit code, seconds, killed). `kill_after`: SIGKILL the process group after that long."""
    t0 = time.monotonic()
    with open(log, "a") as f:
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                             env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            p.wait(timeout=kill_after)
            return p.returncode, time.monotonic() - t0, False
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            return p.returncode, time.monotonic() - t0, True


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kills", type=int, default=1, help="kills per stage")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=ROOT / "artifacts" / ".faults")
    ap.add_argument("--stages", default="demos,pretrain,experts,evaluate")
    ap.add_argument("--rotate", type=int, default=0, help="run only this many of the stages, picked by the seed")
    a = ap.parse_args()
    names = a.stages.split(",")
    unknown = sorted(set(names) - set(stages(a.work)))
    if unknown:
        ap.error(f"--stages: unknown {unknown}; known {','.join(stages(a.work))}")
    if a.rotate:
        start = (a.seed * a.rotate) % len(names)
        names = [names[(start + i) % len(names)] for i in range(min(a.rotate, len(names)))]
        print(f"faults: seed {a.seed}, rotating {a.rotate} of {a.stages}: {','.join(names)}", flush=True)
    rng = random.Random(a.seed)
    shutil.rmtree(a.work, ignore_errors=True)
    a.work.mkdir(parents=True)
    base = params_file(a.work / "params.yaml", BASE)
    results = []
    for name in names:
        st = stages(a.work)[name]
        d = a.work / name
        d.mkdir()
        log = d / "log.txt"
        rc, t_ref, _ = run(st["cmd"](base, d / "ref"), log)
        if rc != 0:
            print(f"faults: {name}: the uninterrupted run failed (exit {rc}); see {log}", file=sys.stderr)
            return 1
        ref = digest(st["outs"](d / "ref"), st["skip"])
        for k in range(a.kills):
            at = rng.uniform(0.15, 0.85) * t_ref
            out = d / f"kill{k}"
            _, t_kill, killed = run(st["cmd"](base, out), log, kill_after=at)
            rc, t_rerun, _ = run(st["cmd"](base, out), log)
            got = digest(st["outs"](out), st["skip"]) if rc == 0 else {}
            diff = sorted(f for f in set(ref) | set(got) if ref.get(f) != got.get(f))
            results.append({"stage": name, "check": "kill + rerun", "killed_at_s": round(t_kill, 1), "killed": killed,
                            "ref_s": round(t_ref, 1), "rerun_s": round(t_rerun, 1), "rerun_rc": rc,
                            "files": len(ref), "differing": diff, "ok": rc == 0 and not diff})
        # a finished run's folder, then one param changed: the stage must redo its work
        key, value = st["change"]
        changed = params_file(a.work / f"params-{name}.yaml", {**BASE, key: value})
        out = d / "kill0" if a.kills else d / "ref"
        rc, t_ch, _ = run(st["cmd"](changed, out), log)
        got = digest(st["outs"](out), st["skip"]) if rc == 0 else {}
        moved = sorted(f for f in set(ref) & set(got) if ref[f] != got[f])
        results.append({"stage": name, "check": f"{key} -> {value} after a finished run", "rc": rc,
                        "seconds": round(t_ch, 1), "files_changed": len(moved), "ok": rc == 0 and bool(moved)})
        print(f"faults: {name}: " + "; ".join(f"{r['check']}: {'ok' if r['ok'] else 'FAILED'}"
                                              for r in results if r["stage"] == name), flush=True)
    (a.work / "faults.json").write_text(json.dumps(results, indent=1))
    md = ["| stage | check | result | details |", "|---|---|---|---|"]
    for r in results:
        det = (f"killed at {r['killed_at_s']} s of {r['ref_s']} s{'' if r['killed'] else ' (had finished)'}, "
               f"{r['files']} files, {len(r['differing'])} differ" if "killed_at_s" in r
               else f"{r['files_changed']} output files changed")
        md.append(f"| {r['stage']} | {r['check']} | {'ok' if r['ok'] else 'FAILED'} | {det} |")
    (a.work / "faults.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    bad = [r for r in results if not r["ok"]]
    for r in bad:
        print(f"faults: FAILED {r['stage']} {r['check']}: {json.dumps(r)[:600]}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
