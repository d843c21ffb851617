"""Foundation benchmark, one core, everything measured in this one run:

- tiny pi0.5 (params.yaml `backbone`): training step (forward + backward + AdamW) and
  select_action (one chunk: prefix + `num_inference_steps` denoising steps) times;
- LIBERO control step: physics only; physics + render of both cameras with MSAA on / off /
  off with reflections and skybox off (frames of `sim.image_size`).

Run: `make bench` (or `.venv/bin/python bench/bench_foundation.py [--steps N]`).
Writes bench/results/foundation.json.
"""

from __future__ import annotations

import os

os.environ["LP_NUM_THREADS"] = "1"  # Mesa llvmpipe: one thread = one core
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import argparse
import json
from pathlib import Path

import torch
from common import median_time

ROOT = Path(__file__).resolve().parents[1]


def bench_backbone(steps: int, batch: int) -> dict:
    from wizard_core.backbone import IMAGE_KEYS, build_backbone
    from wizard_core.params import backbone_config

    cfg = backbone_config(ROOT / "params.yaml")
    bb = build_backbone(cfg)
    pre, _ = bb.make_processors()
    s = cfg.image_size
    obs = {k: torch.rand(3, s, s) for k in IMAGE_KEYS}
    obs["observation.state"] = torch.zeros(8)
    obs["task"] = "put the bowl on the stove"
    one = pre(dict(obs))
    b = {k: (v.repeat(batch, *[1] * (v.dim() - 1)) if torch.is_tensor(v) else v) for k, v in one.items()}
    b["action"] = torch.randn(batch, cfg.chunk_size, 7)
    policy = bb.policy
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)

    def train_step():
        policy.train()
        loss, _ = policy(b)
        opt.zero_grad()
        loss.backward()
        opt.step()

    def select():
        policy.reset()
        policy.select_action(pre(dict(obs)))

    return {
        "parameters": bb.num_parameters,
        "batch": batch,
        "train_step_s": median_time(train_step, steps, warmup=2),
        "select_action_s": median_time(select, steps, warmup=2),
    }


def bench_sim(steps: int) -> dict:
    from dataclasses import replace

    from wizard_core.libero.tasks import parse_task_id
    from wizard_core.params import sim_config
    from wizard_core.sim.env import LiberoSim

    base = sim_config(ROOT / "params.yaml")
    task = parse_task_id("libero_goal/01")
    out = {"task": task.task_id, "image_size": base.image_size, "cameras": list(base.cameras)}
    action = [0.05, 0, 0, 0, 0, 0, -1]
    variants = {
        "msaa_on": replace(base, msaa=True, reflections=True, render_mesh_faces=0),
        "msaa_off": replace(base, msaa=False, reflections=True, render_mesh_faces=0),
        "msaa_off_noreflect": replace(base, msaa=False, reflections=False, render_mesh_faces=0),
        "msaa_off_noreflect_mesh2k": replace(base, msaa=False, reflections=False, render_mesh_faces=2000),
    }
    for name, cfg in variants.items():
        with LiberoSim(task, cfg) as sim:
            sim.reset(seed=0)
            if name == "msaa_on":
                out["physics_step_s"] = median_time(lambda: sim.step(action), steps * 5, warmup=2)

            def step_render(sim=sim):
                sim.step(action)
                sim.render()

            out[f"step_render_{name}_s"] = median_time(step_render, steps, warmup=2)
    out["physics_steps_per_s"] = 1.0 / out["physics_step_s"]
    for name in variants:
        out[f"render_only_{name}_s"] = out[f"step_render_{name}_s"] - out["physics_step_s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(1)
    res = {"threads": 1, "backbone": bench_backbone(args.steps, args.batch), "sim": bench_sim(args.steps)}
    b, s = res["backbone"], res["sim"]
    print(f"tiny pi0.5 ({b['parameters']:,} params), 1 thread:")
    print(f"  train step (batch {b['batch']}): {b['train_step_s'] * 1e3:8.1f} ms")
    print(f"  select_action (one chunk):  {b['select_action_s'] * 1e3:8.1f} ms")
    print(f"LIBERO {s['task']}, {s['image_size']}px x {len(s['cameras'])} cameras, 1 core:")
    print(f"  physics-only step:          {s['physics_step_s'] * 1e3:8.1f} ms "
          f"({s['physics_steps_per_s']:.0f} steps/s)")
    for name in ("msaa_on", "msaa_off", "msaa_off_noreflect", "msaa_off_noreflect_mesh2k"):
        v = s[f"step_render_{name}_s"]
        print(f"  step + render ({name:<25}): {v * 1e3:8.1f} ms "
              f"({v / s['physics_step_s']:.1f}x physics)")
    out = ROOT / "bench" / "results" / "foundation.json"
    out.write_text(json.dumps(res, indent=2))
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
