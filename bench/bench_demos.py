"""Demos throughput, one core, in one run: the whole demos pipeline for one task (the scripted
expert's episodes rendered as they run, state conversion, video encoding, dataset writing)
against the bare cost of stepping physics and rendering the same frames with nothing else
(same seeds, same action sequences). Target: pipeline within 1.25x of the bare cost. An
episode ends at the first step where the goal holds; an
untimed one-episode run first warms the process (imports, first env build), as a stage worker
is warm for all but its first task.

Run: `.venv/bin/python bench/bench_demos.py [--task libero_object/01] [--episodes 6]`.
"""

from __future__ import annotations

import os

os.environ["LP_NUM_THREADS"] = "1"
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="libero_object/01")
    ap.add_argument("--episodes", type=int, default=6)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from wizard_core.data.demos import DemoSet
    from wizard_core.io.config import load_section
    from wizard_core.libero.tasks import parse_task_id
    from wizard_core.params import sim_config
    from wizard_core.sim.demos import DemosConfig, generate_suite
    from wizard_core.sim.env import LiberoSim

    task = parse_task_id(args.task)
    p = ROOT / "params.yaml"
    sim = sim_config(p)
    cfg = load_section(DemosConfig, "demos", p)
    cfg = replace(cfg, tasks=[task.index], tasks_by_suite={}, episodes_by_suite={}, episodes_per_task=args.episodes,
                  heldout=0, evidence=0, workers=1)
    # steady state of a worker: one untimed 1-episode run first pays what a process pays once for
    # a whole suite (imports of the simulator and lerobot's dataset and video stack, the first
    # env build and GL context, the first encoder), then both timers run
    with tempfile.TemporaryDirectory() as tmp:
        generate_suite(task.suite, replace(cfg, episodes_per_task=1), Path(tmp) / task.suite, progress=False, sim_cfg=sim)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / task.suite
        t0 = time.perf_counter()
        rep = generate_suite(task.suite, cfg, out, progress=False, sim_cfg=sim)
        pipeline = time.perf_counter() - t0
        ds = DemoSet(out)
        seeds = [int(ds.sidecar["episode_seed"][str(e.index)]) for e in ds.episodes]
        actions = [ds.actions_states(e)[0] for e in ds.episodes]
    frames = sum(len(a) for a in actions)
    t0 = time.perf_counter()
    with LiberoSim(task, replace(sim, image_size=cfg.image_size, init_noise=cfg.init_noise)) as s:
        for seed, acts in zip(seeds, actions, strict=True):
            s.reset(seed=seed)
            for a in acts:
                s.render()
                s.step(a)
    bare = time.perf_counter() - t0
    res = {"task": args.task, "episodes": len(actions), "attempts": rep["tasks"][0]["attempts"], "frames": frames,
           "image_size": cfg.image_size, "cameras": list(sim.cameras), "reflections": sim.reflections,
           "pipeline_s": pipeline, "bare_s": bare, "pipeline_frames_per_s": frames / pipeline,
           "bare_frames_per_s": frames / bare, "ratio": pipeline / bare}
    print(f"{args.task}: demos pipeline {res['pipeline_frames_per_s']:.1f} recorded frames/s ({pipeline:.1f} s, "
          f"{res['attempts']} attempts for {len(actions)} episodes) vs bare step+render {res['bare_frames_per_s']:.1f} "
          f"frames/s ({bare:.1f} s) = {res['ratio']:.2f}x the bare cost (target <= 1.25x); both include one env build")
    (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench" / "results" / "demos.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
