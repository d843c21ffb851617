"""Policy training throughput, eager vs torch.compile (`wizard_core.backbone.compile`), side by
side in this one run on the tiny pi0.5 of params.yaml:

- expert step: LoRA (params `lora`) on the frozen backbone, `experts.train.batch_size`, one
  thread (as each expert worker runs);
- pretrain step: every weight, `pretrain.train.batch_size`, two threads.

Each step is forward + backward + fused AdamW, as in the training loop. The first compiled step
(the compile, or a load from inductor's on-disk cache) is reported apart. Target: compiled
steps >= 1.5x eager steps per second on the expert step.

Run: `make bench` (or `.venv/bin/python bench/bench_train.py [--steps N]`).
Writes bench/results/train.json.
"""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

import argparse
import copy
import json
import time
from pathlib import Path

import torch
from common import median_time

ROOT = Path(__file__).resolve().parents[1]


def _batch(cfg, n: int) -> dict:
    from wizard_core.backbone import IMAGE_KEYS

    s = cfg.image_size
    g = torch.Generator().manual_seed(0)
    return {**{k: torch.rand(n, 3, s, s, generator=g) for k in IMAGE_KEYS},
            "observation.state": torch.rand(n, 8, generator=g) * 2 - 1,
            "action": torch.randn(n, cfg.chunk_size, 7, generator=g) * 0.3,
            "task": ["put the bowl on the stove"] * n}


def _measure(policy, pre, batch, compile: bool, steps: int) -> dict:
    from wizard_core.backbone.compile import compiled_forward

    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-5, fused=True)
    policy.train()

    def step():
        loss, _ = policy(pre(dict(batch)))
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    with compiled_forward(policy, compile) as on:
        t0 = time.perf_counter()
        step()
        first = time.perf_counter() - t0
        t = median_time(step, steps, warmup=2)
    return {"compiled": on, "first_step_s": first, "step_s": t, "samples_per_s": len(batch["task"]) / t}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args()
    from wizard_core.backbone import build_backbone
    from wizard_core.io.config import load_params
    from wizard_core.lora import attach_lora
    from wizard_core.params import backbone_config, lora_settings

    params = load_params(ROOT / "params.yaml")
    cfg = backbone_config(ROOT / "params.yaml")
    bb = build_backbone(cfg)
    pre, _ = bb.make_processors()
    res = {"parameters": bb.num_parameters}

    torch.set_num_threads(1)
    b = _batch(cfg, params["experts"]["train"]["batch_size"])
    for mode in ("eager", "compiled"):  # a fresh LoRA copy per mode, the same batch
        torch.manual_seed(0)
        pm = attach_lora(copy.deepcopy(bb.policy), lora_settings(params))
        res[f"expert_{mode}"] = _measure(pm, pre, b, mode == "compiled", args.steps)
    torch.set_num_threads(2)
    b = _batch(cfg, params["pretrain"]["train"]["batch_size"])
    for mode in ("eager", "compiled"):
        policy = copy.deepcopy(bb.policy)
        for p in policy.parameters():
            p.requires_grad_(True)
        res[f"pretrain_{mode}"] = _measure(policy, pre, b, mode == "compiled", args.steps)

    for kind, threads in (("expert", 1), ("pretrain", 2)):
        e, c = res[f"{kind}_eager"], res[f"{kind}_compiled"]
        res[f"{kind}_speedup"] = e["step_s"] / c["step_s"]
        print(f"{kind} step ({threads} thread(s)): eager {e['step_s'] * 1e3:6.1f} ms, compiled {c['step_s'] * 1e3:6.1f} ms"
              f" -> {res[f'{kind}_speedup']:.2f}x (first compiled step {c['first_step_s']:.1f} s,"
              f" compiled={c['compiled']})")
    res["target_expert_speedup"] = 1.5
    out = ROOT / "bench" / "results" / "train.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
