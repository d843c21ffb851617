"""Adapter generation: task evidence embedding -> one forward pass -> tokens + scales ->
rescale -> detokenize -> a PEFT adapter (adapter_config.json + adapter_model.safetensors)
that `peft.PeftModel.from_pretrained` loads onto the backbone unchanged.
"""

from __future__ import annotations

import json
import resource
import time
from pathlib import Path

import torch

from wizard_core.io.atomic import atomic_dir, atomic_write_text
from wizard_core.metanet.model import MetaNetwork
from wizard_core.tokenize import TokenPlan, detokenize


class AdapterTemplate:
    """The experts' PEFT config for a backbone, to write generated tensors in PEFT's format."""

    def __init__(self, policy, lora_settings):
        from wizard_core.lora import lora_config

        self.peft_config = lora_config(policy, lora_settings)  # no copy of the policy needed
        self.rank = lora_settings.rank

    def write(self, state: dict[str, torch.Tensor], out: str | Path, meta: dict | None = None,
              files: dict[str, str] | None = None) -> Path:
        """The adapter folder, atomically; `files` (name -> text) go into it in the same swap."""
        from wizard_core.io.tensors import save_file

        out = Path(out)
        with atomic_dir(out) as tmp:
            self.peft_config.save_pretrained(str(tmp))
            save_file({k: v.contiguous() for k, v in state.items()}, str(tmp / "adapter_model.safetensors"),
                      metadata={"format": "pt", **{k: str(v) for k, v in (meta or {}).items()}})
            for name, text in (files or {}).items():
                (tmp / name).write_text(text)
        return out


@torch.no_grad()
def generate_state(net: MetaNetwork, target, plan: TokenPlan, z: torch.Tensor) -> dict[str, torch.Tensor]:
    """z (S, D) -> PEFT state dict of the generated LoRA (`target`: the checkpoint's
    `ChunkTarget` / `ResidualTarget`, which turns the outputs into raw grids)."""
    net.eval()
    pt, ps = net(z[None].float())  # (1, T, r, W), (1, T, 2)
    return detokenize(plan, target.decode(pt, ps, z[None].float())[0])  # (T, r, W) -> PEFT tensors


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def adapter_settings(md, lora_settings=None):
    """The experts' LoRA settings recorded in the meta-dataset (else the given ones, checked)."""
    from wizard_core.io.config import from_dict
    from wizard_core.lora import LoraSettings

    rec = md.meta.get("lora")
    s = from_dict(LoraSettings, rec, where=f"{md.root}/index.json:lora") if rec else lora_settings
    if s is None:
        raise ValueError(f"{md.root} records no LoRA settings; pass them")
    if s.rank != md.plan.rank:
        raise ValueError(f"lora.rank {s.rank} differs from the meta-dataset's token height {md.plan.rank}")
    return s


def run_generate(metanet_dir: str | Path, md_root: str | Path, backbone, lora_settings, out_dir: str | Path,
                  fold: str | None = None) -> dict:
    """One adapter per held-out task of the metanet's fold, under out_dir/<suite>/<NN>/."""
    from wizard_core.metadataset.loader import EvidenceConfig, MetaDataset
    from wizard_core.metanet.train import load_metanet

    md = MetaDataset(md_root)
    net, target, info = load_metanet(metanet_dir, md.mask)
    fold = fold or info["fold"]
    from wizard_core.io.folds import is_scored

    ev = EvidenceConfig(**{**info["evidence"], "noise": 0.0})
    tasks = sorted({r["task_id"] for r in md.evidence_index if is_scored(fold, r["task_id"])})
    if not tasks:
        raise ValueError(f"no evidence for the held-out tasks of fold {fold} in {md_root}")
    template = AdapterTemplate(backbone.policy, adapter_settings(md, lora_settings))
    report = {"fold": fold, "suite": info.get("heldout_suite"), "adapters": {}}
    out_dir = Path(out_dir)
    for task in tasks:
        z = md.task_embedding(task, ev, pool_tasks=info["train_tasks"])  # dataset-level: training tasks only
        t0 = time.perf_counter()
        state = generate_state(net, target, md.plan, z)
        dt = time.perf_counter() - t0
        path = template.write(state, out_dir / task,
                              {"task": task, "fold": fold, "generator": "wizard"})
        report["adapters"][task] = {"path": str(path), "seconds": dt,
                                    "parameters": sum(v.numel() for v in state.values())}
    secs = [a["seconds"] for a in report["adapters"].values()]
    report["mean_seconds"] = sum(secs) / len(secs)
    report["peak_rss_mb"] = peak_rss_mb()
    atomic_write_text(out_dir / "generate.json", json.dumps(report, indent=1))
    return report
