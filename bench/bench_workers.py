"""The job pools' dispatch cost: N jobs of a fixed length on W workers through `run_jobs`, with the
local process pool and with a private Ray instance, side by side in this run. Reports each
backend's wall time against the ideal (N x length / W), the cost per job that the difference
comes to, and the Ray instance's start-up time (paid once per stage process).

Run: `.venv/bin/python bench/bench_workers.py [--jobs 40] [--seconds 0.25] [--workers 2]`
(part of `make bench`; writes bench/results/workers.json).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def busy(seconds: float) -> float:
    """A CPU-bound job of about `seconds` (sleeping would hide contention for the cores)."""
    t0 = time.perf_counter()
    x = 0
    while time.perf_counter() - t0 < seconds:
        x += 1
    return seconds


def timed(pool, jobs: list[float], workers: int) -> float:
    from wizard_core.io.workers import run_jobs

    t0 = time.perf_counter()
    assert sorted(run_jobs(busy, jobs, workers, pool=pool)) == sorted(jobs)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=0.25)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    from wizard_core.io.ray_pool import connect
    from wizard_core.io.workers import WorkersConfig

    jobs = [a.seconds] * a.jobs
    ideal = a.jobs * a.seconds / a.workers
    ray_cfg = WorkersConfig(backend="ray", max_retries=0)
    t0 = time.perf_counter()
    ray = connect(ray_cfg, num_cpus=a.workers)
    startup = time.perf_counter() - t0
    timed(ray_cfg, jobs[: a.workers], a.workers)  # warm the Ray workers (imports), as a stage's first jobs do
    res = {"jobs": a.jobs, "job_seconds": a.seconds, "workers": a.workers, "ideal_s": ideal,
           "ray_startup_s": round(startup, 2)}
    for name, pool in (("local", None), ("ray", ray_cfg)):
        wall = timed(pool, jobs, a.workers)
        res[f"{name}_s"] = round(wall, 2)
        res[f"{name}_overhead_ms_per_job"] = round(1000 * (wall - ideal) * a.workers / a.jobs, 1)
    ray.shutdown()
    res["ray_over_local"] = round(res["ray_s"] / res["local_s"], 3)
    out = ROOT / "bench" / "results" / "workers.json"
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
