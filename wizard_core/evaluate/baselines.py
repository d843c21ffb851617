"""Baselines per fold: nearest-neighbour expert (by task-embedding cosine) and MT-VLA (the base
fine-tuned on the three training suites together, LoRA of the experts' rank, shared loop)."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from wizard_core.io.atomic import atomic_write_text
from wizard_core.sim.libero_setup import EVAL_SUITES, FOLD_TO_SUITE


def task_embeddings(md) -> dict[str, torch.Tensor]:
    """Mean evidence embedding per task, flattened."""
    out: dict[str, list[int]] = {}
    for r in md.evidence_index:
        out.setdefault(r["task_id"], []).append(r["row"])
    return {t: md.evidence[rows].mean(0).flatten() for t, rows in out.items()}


def nearest_neighbours(md, fold: str, experts_root: Path) -> dict:
    held = FOLD_TO_SUITE[fold]
    emb = task_embeddings(md)
    train_tasks = [t for t in emb if not t.startswith(held) and (experts_root / t.split("/")[0] / t.split("/")[1]
                                                                  / "adapter" / "adapter_model.safetensors").is_file()]
    if not train_tasks:
        raise ValueError(f"fold {fold}: no training-suite expert to choose from under {experts_root}")
    out = {}
    for t in sorted(x for x in emb if x.startswith(held)):
        sims = {u: float(torch.nn.functional.cosine_similarity(emb[t], emb[u], dim=0)) for u in train_tasks}
        best = max(sims, key=sims.get)
        out[t] = {"neighbour": best, "cosine": sims[best], "distance": 1 - sims[best]}
    return out


def run_baselines(fold: str, md_root: Path, experts_root: Path, demos_root: Path, backbone, lora, cfg,
                  out_dir: Path, progress: bool = True) -> dict:
    from wizard_core.metadataset import MetaDataset  # noqa: PLC0415

    md = MetaDataset(md_root)
    out_dir.mkdir(parents=True, exist_ok=True)
    nn = nearest_neighbours(md, fold, experts_root)
    atomic_write_text(out_dir / "nearest.json", json.dumps(nn, indent=1))
    info = mt_vla(fold, demos_root, backbone, lora, cfg, out_dir / "mt-vla", progress)
    return {"nearest": nn, "mt_vla": info}


def mt_vla(fold: str, demos_root: Path, backbone, lora, cfg, out_dir: Path, progress: bool = True) -> dict:
    """LoRA on the frozen base over every training episode of the fold's three training suites."""
    from wizard_core.experts import train_lora, training_sets  # noqa: PLC0415

    held = FOLD_TO_SUITE[fold]
    roots = [demos_root / s for s in EVAL_SUITES if s != held and (demos_root / s / "splits.json").is_file()]
    sets = training_sets(roots, None, "train", cfg.max_episodes_per_task)
    assert all(not ds.episode(i).task_id.startswith(held) for ds, eps in sets for i in eps)
    buf, res = train_lora(backbone, lora, sets, cfg, out_dir, f"mt-vla[{fold}]", progress)
    info = {"fold": fold, "suites": [r.name for r in roots], "episodes": len(buf.episodes), "steps": res.steps,
            "final_loss": res.final_loss, "seconds": res.seconds}
    atomic_write_text(out_dir / "mt_vla.json", json.dumps(info, indent=1))
    return info
