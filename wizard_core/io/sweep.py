"""Sweeps on DVC's experiment queue (`wizard sweep FILE`, `make sweep GRID=FILE`): every point of a
params grid is queued as a DVC experiment (`dvc exp run --queue --name NAME TARGET`), the
queue runs N at a time (`dvc queue start -j N`), and `dvc exp show` lists their metrics.

Each point's params.yaml is written in place, queued (the queue snapshots the workspace) and
restored. A sweep file (sweeps/*.yaml):

    target: train_meta@goal      # the stage(s) each experiment reproduces (space-separated)
    jobs: 2                      # experiments at once (--jobs overrides)
    grid:                        # the cartesian product of these values
      loss.cos: [true, false]
      train_meta.steps: [600, 1200]
    fixed:                       # optional: one value every experiment sets
      evaluate.methods: [wizard]

Every key must name a value that params.yaml has (a typo is an error naming it). Experiments are
named <file stem>-<index> and run in DVC's own temporary workspaces from the committed code; the
upstream comes from the DVC cache and run cache, so only what a point changes reruns.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.config import ConfigError, load_params


@dataclass
class Sweep:
    name: str
    targets: list[str]
    jobs: int
    points: list[dict[str, object]]  # one {key: value} per experiment
    fixed: dict[str, object] = field(default_factory=dict)  # set in every experiment, not a setting of the grid

    def values(self, point: dict[str, object]) -> dict[str, object]:
        """Everything an experiment sets: the fixed values and the point's."""
        return {**self.fixed, **point}

    def plan(self) -> list[str]:
        """One line per experiment: its name, what it sets and the stages it reproduces."""
        import json

        return [f"{self.name}-{i}: {json.dumps(self.values(p))} -> dvc exp run --queue {' '.join(self.targets)}"
                for i, p in enumerate(self.points)]


def load_sweep(path: str | Path, params: str | Path = "params.yaml") -> Sweep:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"sweep file not found: {path}")
    spec = yaml.safe_load(path.read_text()) or {}
    unknown = sorted(set(spec) - {"target", "jobs", "grid", "fixed"})
    if unknown:
        hint = " (a file of named grids is run by `wizard ablations --file`)" if "ablations" in unknown else ""
        raise ConfigError(f"{path}: unknown key(s) {unknown}; a sweep has target, jobs, grid and fixed{hint}")
    return make_sweep(path.stem, spec.get("target"), spec.get("jobs", 1), spec.get("grid"), params, where=str(path),
                      fixed=spec.get("fixed"))


def make_sweep(name: str, target, jobs, grid, params: str | Path = "params.yaml", where: str = "sweep",
               fixed: dict | None = None) -> Sweep:
    """A checked Sweep: `target` names stages, `jobs` >= 1, each grid and fixed key a value of
    params.yaml, no key both in the grid and fixed."""
    if not isinstance(target, str) or not target.split():
        raise ConfigError(f"{where}: target must name the stage(s) to reproduce, e.g. 'train_meta@goal', got {target!r}")
    if not isinstance(grid, dict) or not grid:
        raise ConfigError(f"{where}: grid must map params keys to lists of values, got {grid!r}")
    if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
        raise ConfigError(f"{where}: jobs must be a positive integer, got {jobs!r}")
    fixed = {} if fixed is None else fixed
    if not isinstance(fixed, dict):
        raise ConfigError(f"{where}: fixed must map params keys to one value each, got {fixed!r}")
    p = load_params(params)
    for key, values in grid.items():
        _check_key(p, key, f"{where}: grid key", params)
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}: grid key {key!r} must list its values, got {values!r}")
    for key in fixed:
        _check_key(p, key, f"{where}: fixed key", params)
        if key in grid:
            raise ConfigError(f"{where}: key {key!r} is both in the grid and fixed")
    keys = list(grid)
    points = [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))]
    return Sweep(name, target.split(), jobs, points, dict(fixed))


def _check_key(p: dict, key, what: str, params) -> None:
    node = p
    for part in str(key).split("."):
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"{what} {key!r} is not a value of {params}")
        node = node[part]
    if isinstance(node, dict):
        raise ConfigError(f"{what} {key!r} names a section of {params}, not a value")


def point_params(text: str, point: dict[str, object]) -> str:
    """params.yaml's text with the point's values set, written as the profiles render it, so
    every other value reads back unchanged. (`dvc exp run -S` rewrites the whole file with its own
    YAML writer, which leaves strings such as `'no'` unquoted: YAML 1.1 then reads them as false.)"""
    lines = text.splitlines(keepends=True)
    header = "".join(itertools.takewhile(lambda ln: ln.startswith("#"), lines))
    data = yaml.safe_load(text)
    for key, value in point.items():
        *path, last = key.split(".")
        node = data
        for part in path:
            node = node[part]
        node[last] = value
    return header + yaml.safe_dump(data, sort_keys=False, width=110)


def run_dvc(args: list[str], capture: bool = False) -> subprocess.CompletedProcess:
    """DVC from this venv, with the venv first on PATH: the queue's workers spawn `dvc` and the
    stages' `python` from it."""
    bindir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": bindir + os.pathsep + os.environ.get("PATH", "")}
    r = subprocess.run([str(Path(bindir) / "dvc"), *args], text=True, capture_output=capture, env=env)
    if r.returncode:
        err = (r.stderr or r.stdout or "").strip() if capture else ""
        raise RuntimeError(f"dvc {' '.join(args)} failed (exit {r.returncode}){': ' + err if err else ''}")
    return r


def queue_status() -> tuple[list[dict], int]:
    """`dvc queue status` read back -> ([{'task', 'name', 'status'}], active + idle workers)."""
    out = run_dvc(["queue", "status"], capture=True).stdout
    rows = []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[-1] in ("Queued", "Running", "Success", "Failed"):
            rows.append({"task": parts[0], "name": parts[1], "status": parts[-1]})
    m = re.search(r"Worker status: (\d+) active, (\d+) idle", out)
    return rows, (int(m.group(1)) + int(m.group(2))) if m else 0


def run_sweep(sweep: Sweep, jobs: int | None = None, poll_s: float = 5.0, log=print) -> dict:
    """Queue every point, run the queue, wait for it -> {experiment name: status}."""
    t0 = time.time()
    names = [f"{sweep.name}-{i}" for i in range(len(sweep.points))]
    old = [r["task"] for r in queue_status()[0] if r["name"] in names]
    if old:  # a rerun of the sweep replaces it: its earlier queue entries and experiments go
        run_dvc(["queue", "remove", *old], capture=True)
    existing = set(run_dvc(["exp", "list", "--name-only"], capture=True).stdout.split())
    if existing & set(names):  # (`exp run --force` would rename nothing and rerun every stage)
        run_dvc(["exp", "remove", *sorted(existing & set(names))], capture=True)
    params = Path("params.yaml")
    original = params.read_text()
    try:  # the queue snapshots the workspace: each experiment keeps the params.yaml it was queued with
        for name, point in zip(names, sweep.points, strict=True):
            atomic_write_text(params, point_params(original, sweep.values(point)))
            run_dvc(["exp", "run", "--queue", "--name", name, *sweep.targets], capture=True)
            log(f"sweep {sweep.name}: queued {name} {json.dumps(point)}"
                + (f" (fixed {json.dumps(sweep.fixed)})" if sweep.fixed else ""))
    finally:
        atomic_write_text(params, original)
    run_dvc(["queue", "start", "-j", str(jobs or sweep.jobs)], capture=True)
    idle_polls = 0
    while True:
        rows, workers = queue_status()
        mine = {r["name"]: r["status"] for r in rows if r["name"] in names}
        if mine and all(s in ("Success", "Failed") for s in mine.values()) and len(mine) == len(names):
            break
        idle_polls = idle_polls + 1 if workers == 0 else 0
        if idle_polls >= 6:  # nothing left to run what is still queued
            waiting = sorted(n for n, s in mine.items() if s in ("Queued", "Running"))
            raise RuntimeError(f"sweep {sweep.name}: the queue has no worker and {waiting} wait; the workers' logs "
                               "are .dvc/tmp/exps/celery/dvc-exp-worker-*.out (`dvc queue start -j N` restarts them)")
        time.sleep(poll_s)
    log(f"sweep {sweep.name}: {sum(s == 'Success' for s in mine.values())}/{len(names)} succeeded "
        f"in {(time.time() - t0) / 60:.1f} min")
    failed = [n for n, s in mine.items() if s == "Failed"]
    if failed:
        for n in failed:
            log(run_dvc(["queue", "logs", n], capture=True).stdout[-2000:])
        raise RuntimeError(f"sweep {sweep.name}: experiment(s) {failed} failed (their logs are above; "
                           "`dvc queue logs NAME` shows them again)")
    return mine


def exp_show() -> dict[str, dict]:
    """`dvc exp show --json` read back -> {experiment name: {"rev", "params", "metrics"}}, where
    params is params.yaml's content and metrics maps each metrics file to its content."""
    rows = json.loads(run_dvc(["exp", "show", "--json", "--no-pager"], capture=True).stdout or "[]")
    out = {}

    def data_of(entry: dict) -> dict:
        d = entry.get("data") or {}
        files = lambda kind: {f: (v or {}).get("data") for f, v in (d.get(kind) or {}).items()}  # noqa: E731
        return {"rev": entry.get("rev"), "params": files("params").get("params.yaml") or {}, "metrics": files("metrics")}

    for baseline in rows:
        for group in baseline.get("experiments") or []:
            for rev in group.get("revs") or []:
                if rev.get("name"):
                    out[rev["name"]] = data_of(rev)
    return out
