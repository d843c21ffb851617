"""Synthetic inputs for stage tests: a tiny saved backbone, small demo datasets per suite with
recorded splits, embeddings, LoRA snapshots and a built meta-dataset — all made here, offline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from conftest import PROMPTS

SUITE_TASKS = {  # task id -> prompt (prompts from the small backbone's vocabulary)
    "libero_goal": {"libero_goal/00": PROMPTS[0], "libero_goal/01": PROMPTS[1]},
    "libero_object": {"libero_object/00": PROMPTS[2], "libero_object/01": PROMPTS[3]},
    "libero_spatial": {"libero_spatial/00": PROMPTS[0] + " " + PROMPTS[2].split()[0]},
}
EPISODES_PER_TASK = 5
RANK = 4


def make_demos(root: Path, suite: str, size: int = 32, length: int = 12, seed: int = 0) -> Path:
    from wizard_core.data.splits import SplitConfig, make_splits, write_splits
    from wizard_core.data.write import DemoWriter

    rng = np.random.default_rng(seed)
    out = root / suite
    with DemoWriter(out, suite, fps=20, image_size=size) as w:
        for task_id, prompt in SUITE_TASKS[suite].items():
            for _ in range(EPISODES_PER_TASK):
                base = rng.integers(0, 255, size=3)
                frames = {k: np.clip(base + rng.integers(-20, 20, size=(length, size, size, 3)), 0, 255).astype(np.uint8)
                          for k in ("image", "image2")}
                w.add_episode(frames, rng.normal(size=(length, 8)).astype(np.float32),
                              rng.uniform(-1, 1, size=(length, 7)).astype(np.float32), prompt, task_id,
                              seed=int(rng.integers(1e6)))
    from wizard_core.data.demos import DemoSet

    write_splits(out / "splits.json", make_splits(DemoSet(out).task_episodes(), SplitConfig(heldout=1, evidence=2, seed=0)))
    return out


def make_snapshots(root: Path, base_policy, n_per_task: int = 3, seed: int = 0) -> Path:
    """Random rank-4 LoRA snapshots of the tiny backbone, in PEFT's saved key format."""
    import copy

    from safetensors.torch import save_file

    from wizard_core.lora import LoraSettings, attach_lora, lora_state_dict

    pm = attach_lora(copy.deepcopy(base_policy), LoraSettings(rank=RANK, alpha=RANK))
    keys = {k: v.shape for k, v in lora_state_dict(pm).items()}
    g = torch.Generator().manual_seed(seed)
    for suite, tasks in SUITE_TASKS.items():
        for task_id in tasks:
            d = root / suite / task_id.split("/")[1]
            d.mkdir(parents=True, exist_ok=True)
            task_dir = {k: torch.randn(s, generator=g) * 0.02 for k, s in keys.items()}  # per-task direction
            snaps = []
            for j in range(n_per_task):
                sd = {k: (v + 0.002 * torch.randn(v.shape, generator=g)).contiguous() for k, v in task_dir.items()}
                name = f"step-{(j + 1) * 10:06d}.safetensors"
                save_file(sd, str(d / name), metadata={"task": task_id, "step": str((j + 1) * 10)})
                snaps.append({"step": (j + 1) * 10, "file": name})
            (d / "index.json").write_text(json.dumps({"task_id": task_id, "snapshots": snaps}))
    return root


def build_all(tmp: Path, backbone) -> dict:
    from wizard_core.embed.encoder import EmbedConfig
    from wizard_core.embed.stage import run_embed
    from wizard_core.metadataset import MetaDatasetConfig, build_metadataset, list_snapshots
    from wizard_core.tokenize.plans import plan_for_model

    out = {"demos": {}, "emb": {}}
    for suite in SUITE_TASKS:
        out["demos"][suite] = make_demos(tmp / "demos", suite)
        out["emb"][suite] = tmp / "embeddings" / suite
        run_embed(backbone, out["demos"][suite], out["emb"][suite], EmbedConfig(frames=2, cameras=["image", "image2"]),
                    suite, progress=False)
    make_snapshots(tmp / "snapshots", backbone.policy)
    plan = plan_for_model(backbone.policy, RANK, "tiny")
    out["plan"] = plan
    out["md"] = tmp / "metadataset"
    build_metadataset(plan, list_snapshots(tmp / "snapshots"), list(out["emb"].values()), out["md"],
                      MetaDatasetConfig(rows_per_shard=4), progress=False,
                      lora={"rank": RANK, "alpha": float(RANK), "dropout": 0.0, "targets": "all-linear", "init": "gaussian"})
    return out


def stand_in_experts(art: Path, backbone) -> None:
    """Each task's last snapshot under art/snapshots, written as its expert's adapter (art/experts)."""
    from safetensors.torch import load_file

    from wizard_core.lora import LoraSettings
    from wizard_core.metanet.generate import AdapterTemplate

    template = AdapterTemplate(backbone.policy, LoraSettings(rank=RANK, alpha=RANK))
    for d in sorted((art / "snapshots").glob("*/*")):
        last = sorted(d.glob("step-*.safetensors"))[-1]
        template.write(load_file(str(last)), art / "experts" / d.parent.name / d.name / "adapter")


def section_types() -> dict:
    """params.yaml section -> the config dataclass its stage loads it into."""
    from wizard_core.backbone import BackboneConfig
    from wizard_core.embed.encoder import EmbedConfig
    from wizard_core.evaluate.closed_loop import ClosedLoopConfig
    from wizard_core.evaluate.dataeff import DataEfficiencyConfig
    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.evaluate.warmstart import WarmStartConfig
    from wizard_core.experts import PolicyTrainConfig, SnapshotConfig
    from wizard_core.experts.stage import ExpertsStageConfig
    from wizard_core.io.workers import WorkersConfig
    from wizard_core.lora import LoraSettings
    from wizard_core.metadataset import EvidenceConfig, MetaDatasetConfig
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.sim.config import SimConfig
    from wizard_core.sim.demos import DemosConfig
    from wizard_core.train import TrainConfig

    return {"backbone": BackboneConfig, "lora": LoraSettings, "sim": SimConfig, "demos": DemosConfig,
            "pretrain": PolicyTrainConfig, "experts": PolicyTrainConfig, "experts_stage": ExpertsStageConfig,
            "snapshots": SnapshotConfig, "embed": EmbedConfig, "metadataset": MetaDatasetConfig,
            "evidence": EvidenceConfig, "metanet": MetaNetConfig, "loss": LossConfig, "train_meta": TrainConfig,
            "mt_vla": PolicyTrainConfig, "evaluate": EvalConfig, "closed_loop": ClosedLoopConfig,
            "warmstart": WarmStartConfig, "data_efficiency": DataEfficiencyConfig, "workers": WorkersConfig}
