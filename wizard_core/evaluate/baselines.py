"""Baselines per fold: nearest-neighbour expert (by task-embedding cosine), MT-VLA (the base
fine-tuned on the fold's training tasks together, LoRA of the experts' rank, shared loop) and
the mean adapter (the element-wise mean of the training suites' experts: every expert starts
from one A0, so this is close to the mean update)."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.folds import EXPERT_SUITES, is_heldout, is_scored


def task_embeddings(md) -> dict[str, torch.Tensor]:
    """Mean evidence embedding per task, flattened."""
    out: dict[str, list[int]] = {}
    for r in md.evidence_index:
        out.setdefault(r["task_id"], []).append(r["row"])
    return {t: md.evidence[rows].mean(0).flatten() for t, rows in out.items()}


def nearest_neighbours(md, fold: str, experts_root: Path) -> dict:
    emb = task_embeddings(md)
    train_tasks = [t for t in emb if not is_heldout(fold, t) and (experts_root / t / "adapter"
                                                                   / "adapter_model.safetensors").is_file()]
    if not train_tasks:
        raise ValueError(f"fold {fold}: no training-suite expert to choose from under {experts_root}")
    out = {}
    for t in sorted(x for x in emb if is_scored(fold, x)):
        sims = {u: float(torch.nn.functional.cosine_similarity(emb[t], emb[u], dim=0)) for u in train_tasks}
        best = max(sims, key=sims.get)
        out[t] = {"neighbour": best, "cosine": sims[best], "distance": 1 - sims[best]}
    return out


def run_baselines(fold: str, md_root: Path, experts_root: Path, demos_root: Path, backbone, lora, cfg,
                  out_dir: Path, progress: bool = True) -> dict:
    from wizard_core.metadataset import MetaDataset

    md = MetaDataset(md_root)
    out_dir.mkdir(parents=True, exist_ok=True)
    nn = nearest_neighbours(md, fold, experts_root)
    atomic_write_text(out_dir / "nearest.json", json.dumps(nn, indent=1))
    mean = mean_adapter(fold, experts_root, out_dir / "mean-adapter")
    info = mt_vla(fold, demos_root, backbone, lora, cfg, out_dir / "mt-vla", progress)
    return {"nearest": nn, "mt_vla": info, "mean_adapter": mean}


def training_experts(fold: str, experts_root: Path) -> list[Path]:
    """Adapter folders of the fold's training experts (meta-training-only tasks included), sorted by task."""
    return sorted(p.parent for s in EXPERT_SUITES for p in (experts_root / s).glob("*/adapter/adapter_model.safetensors")
                  if not is_heldout(fold, f"{s}/{p.parent.parent.name}"))


def suite_training_experts(fold: str, experts_root: Path, suite: str) -> list[Path]:
    """The fold's training experts of one suite (none for a suite fold's held-out suite)."""
    return [p for p in training_experts(fold, experts_root) if p.parent.parent.name == suite]


def mean_adapter(fold: str, experts_root: Path, out_dir: Path) -> dict:
    """The element-wise mean of the training experts' LoRA tensors, as a PEFT adapter folder
    (`out_dir/adapter`) with the experts' own adapter_config.json."""
    paths = training_experts(fold, experts_root)
    if not paths:
        raise ValueError(f"fold {fold}: no training-suite expert under {experts_root}")
    average_adapters(paths, out_dir / "adapter", {"generator": "mean-adapter", "fold": fold})
    info = {"fold": fold, "experts": [str(p.parent.relative_to(experts_root)) for p in paths]}
    atomic_write_text(out_dir / "mean_adapter.json", json.dumps(info, indent=1))
    return info


def _write_adapter(tensors: dict[str, torch.Tensor], config_from: Path, out: Path, meta: dict) -> Path:
    """A PEFT folder at `out` (atomically): `tensors`, with `config_from`'s adapter_config.json."""
    from wizard_core.io.atomic import atomic_dir
    from wizard_core.io.tensors import save_file

    with atomic_dir(out) as tmp:
        (tmp / "adapter_config.json").write_text((config_from / "adapter_config.json").read_text())
        save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp / "adapter_model.safetensors"),
                  metadata={"format": "pt", **{k: str(v) for k, v in meta.items()}})
    return out


def average_adapters(paths: list[Path], out: Path, meta: dict) -> Path:
    """The element-wise mean of the adapters at `paths` (same keys), written as a PEFT folder."""
    from safetensors.torch import load_file

    acc: dict[str, torch.Tensor] = {}
    for p in paths:
        sd = load_file(str(p / "adapter_model.safetensors"))
        if acc and set(sd) != set(acc):
            raise ValueError(f"{p}: adapter keys differ from {paths[0]}'s")
        for k, v in sd.items():
            acc[k] = acc.get(k, 0) + v.double()
    return _write_adapter({k: (v / len(paths)).float() for k, v in acc.items()}, paths[0], out, meta)


def scale_adapter(path: Path, scale: float, out: Path) -> Path:
    """The adapter at `path` with every lora_B multiplied by `scale` (so its update dW = s*B*A
    scales by `scale`), written as a PEFT folder."""
    from safetensors.torch import load_file

    sd = load_file(str(path / "adapter_model.safetensors"))
    if not any(".lora_B." in k for k in sd):
        raise ValueError(f"{path / 'adapter_model.safetensors'}: no lora_B tensor to scale")
    return _write_adapter({k: v * scale if ".lora_B." in k else v for k, v in sd.items()}, path, out,
                          {"generator": "scaled-expert", "scale": scale, "expert": path})


def mt_vla(fold: str, demos_root: Path, backbone, lora, cfg, out_dir: Path, progress: bool = True) -> dict:
    """LoRA on the frozen base over every training episode of the fold's training tasks."""
    from wizard_core.data.splits import expert_tasks, read_splits
    from wizard_core.experts import train_lora, training_sets

    roots = [demos_root / s for s in EXPERT_SUITES if (demos_root / s / "splits.json").is_file()]
    tasks = [t for r in roots for t in expert_tasks(read_splits(r), r.name) if not is_heldout(fold, t)]
    roots = [r for r in roots if any(t.startswith(f"{r.name}/") for t in tasks)]
    sets = training_sets(roots, tasks, "train", cfg.max_episodes_per_task)
    assert not any(is_heldout(fold, ds.episode(i).task_id) for ds, eps in sets for i in eps)
    buf, res = train_lora(backbone, lora, sets, cfg, out_dir, f"mt-vla[{fold}]", progress)
    info = {"fold": fold, "suites": [r.name for r in roots], "episodes": len(buf.episodes), "steps": res.steps,
            "final_loss": res.final_loss, "seconds": res.seconds}
    atomic_write_text(out_dir / "mt_vla.json", json.dumps(info, indent=1))
    return info
