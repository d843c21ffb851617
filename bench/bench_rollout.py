"""Rollout throughput, one core, in one run: env steps/s of closed-loop rollouts (tiny pi0.5
policy from params, replanning every `replan_every` steps, rendering only when it observes)
against physics-only stepping of the very same action sequences. Target: >= 50%.

Run: `.venv/bin/python bench/bench_rollout.py [--episodes 2] [--steps 150]`.
"""

from __future__ import annotations

import os

os.environ["LP_NUM_THREADS"] = "1"
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import argparse
import json
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--task", default="libero_goal/01")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from dataclasses import replace

    from wizard_core.backbone import build_backbone
    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.io.config import load_section
    from wizard_core.libero.tasks import load_init_states, parse_task_id
    from wizard_core.params import backbone_config, sim_config
    from wizard_core.sim.env import LiberoSim
    from wizard_core.sim.rollout import ChunkPolicy, run_episode

    ecfg = load_section(EvalConfig, "evaluate", ROOT / "params.yaml")
    bb = build_backbone(backbone_config(ROOT / "params.yaml"))
    task = parse_task_id(args.task)
    states = load_init_states(task)
    pol = ChunkPolicy(bb, replan_every=ecfg.replan_every)
    with LiberoSim(task, replace(sim_config(ROOT / "params.yaml"), image_size=ecfg.image_size)) as sim:
        run_episode(sim, pol, max_steps=5, init_state=states[0])  # warm-up (renderer, caches)
        t0, n, actions = time.perf_counter(), 0, []
        for k in range(args.episodes):
            r = run_episode(sim, pol, max_steps=args.steps, init_state=states[k])
            n += r.steps
            actions.append(r.actions)
        rollout = time.perf_counter() - t0
        t0, m = time.perf_counter(), 0
        for k, acts in enumerate(actions):
            sim.reset(init_state=states[k])
            for a in acts:
                sim.step(a)
                m += 1
        physics = time.perf_counter() - t0
    res = {"task": args.task, "episodes": args.episodes, "replan_every": ecfg.replan_every,
           "image_size": ecfg.image_size, "rollout_steps_per_s": n / rollout, "physics_steps_per_s": m / physics}
    res["ratio"] = res["rollout_steps_per_s"] / res["physics_steps_per_s"]
    print(f"{args.task}: closed loop {res['rollout_steps_per_s']:.1f} steps/s (policy + rendering every "
          f"{ecfg.replan_every} steps) vs physics-only {res['physics_steps_per_s']:.1f} steps/s (incl. resets) "
          f"= {100 * res['ratio']:.0f}% (target >= 50%)")
    (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench" / "results" / "rollout.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
