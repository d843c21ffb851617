"""What a meta-network needs at inference, saved beside its weights in
`artifacts/metanet/<fold>/inference/`: the token plan, the validity mask, the meta-dataset's
embedding layout and LoRA settings, the pooled evidence of the fold's training tasks (for
dataset-level averaging) and the identity of the backbone it was trained with. `wizard adapt`
then needs only the meta-network folder and that backbone, as a lerobot policy folder carries
its own config.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch

from wizard_core.backbone.build import backbone_id
from wizard_core.io.atomic import atomic_dir

BUNDLE = "inference"


@dataclass
class Bundle:
    root: Path
    meta: dict  # embedding_layout, lora, metadataset_sha256, backbone_id

    @property
    def plan(self):
        from wizard_core.tokenize import TokenPlan

        f = self.root / "plan.json"
        return TokenPlan.from_file(json.loads(f.read_text())["file"], str(f))

    @property
    def mask(self) -> torch.Tensor:
        from safetensors.torch import load_file

        valid = load_file(str(self.root / "mask.safetensors"))["valid"]  # (T, W)
        return valid[:, None, :].expand(valid.shape[0], self.plan.rank, valid.shape[1])

    @property
    def pooled_evidence(self) -> torch.Tensor:
        """The mean evidence embedding of the fold's training tasks (L, D)."""
        from safetensors.torch import load_file

        return load_file(str(self.root / "pool.safetensors"))["hidden"]

    def slice_embedding(self, h: torch.Tensor, which: str) -> torch.Tensor:
        lay = self.meta["embedding_layout"]
        if which in ("language", "vision"):
            return h[..., lay[which][0] : lay[which][1], :]
        return h


def write_bundle(out_dir: Path, md, train_tasks: list[str], backbone_dir: str | Path | None) -> Path:
    """`md`: the MetaDataset the meta-network was trained on."""
    from wizard_core.io.tensors import save_file

    rows = [i for t in train_tasks for i in md.evidence_rows(t)]
    meta = {"embedding_layout": md.meta["embedding_layout"], "lora": md.meta.get("lora"),
            "metadataset_sha256": md.meta["sha256"], "train_tasks": train_tasks,
            "backbone_id": backbone_id(backbone_dir) if backbone_dir and Path(backbone_dir).is_dir() else None}
    with atomic_dir(Path(out_dir) / BUNDLE) as tmp:
        shutil.copyfile(md.root / "plan.json", tmp / "plan.json")
        shutil.copyfile(md.root / "mask.safetensors", tmp / "mask.safetensors")
        save_file({"hidden": md.evidence[rows].mean(0).contiguous()}, str(tmp / "pool.safetensors"))
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    return Path(out_dir) / BUNDLE


def load_bundle(metanet_dir: str | Path) -> Bundle:
    root = Path(metanet_dir) / BUNDLE
    for f in ("meta.json", "plan.json", "mask.safetensors", "pool.safetensors"):
        if not (root / f).is_file():
            raise FileNotFoundError(f"meta-network {metanet_dir} has no {BUNDLE}/{f} (trained before checkpoints "
                                    "carried their inference bundle: retrain it)")
    return Bundle(root, json.loads((root / "meta.json").read_text()))
