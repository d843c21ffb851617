"""Streaming reader of the meta-dataset: `torch.utils.data.IterableDataset` over the token
shards, sharded across DataLoader workers and distributed ranks by shard file, each shard opened
once (safetensors mmap) and read row by row — no per-sample file opening.

Rows are chosen by fold (training: every task the fold does not hold out; heldout: the ones it
does, `wizard_core.io.folds`) by filtering the index, never by copying. Each sample is
  z        (L', D) task embedding: mean of |S| evidence embeddings of the task (task-level) or of
           every training task (dataset-level), sliced to language / vision / both, plus
           N(0, noise) on training samples
  tokens   (T, r, W) per-token normalised LoRA grid (zero on padding)
  scales   (T, 2) raw [mu, sigma]
  task_id, step
"""

from __future__ import annotations

import json
import random
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import torch
from torch.utils.data import IterableDataset, get_worker_info

from wizard_core.errors import UserError
from wizard_core.io.folds import FOLDS, is_heldout, is_scored
from wizard_core.tokenize import TokenPlan, normalize

SLICES = ("both", "language", "vision")
AVERAGING = ("task", "dataset")


@dataclass
class EvidenceConfig:
    """How task evidence becomes z (the paper's ablations: modality slice, averaging, |S|)."""

    slice: str = "both"
    averaging: str = "task"
    support: int = 1  # |S|
    noise: float = 0.05  # N(0, noise) on training embeddings

    def __post_init__(self):
        if self.slice not in SLICES:
            raise ValueError(f"evidence.slice must be one of {SLICES}, got {self.slice!r}")
        if self.averaging not in AVERAGING:
            raise ValueError(f"evidence.averaging must be one of {AVERAGING}, got {self.averaging!r}")
        if self.support <= 0:
            raise ValueError(f"evidence.support must be positive, got {self.support}")
        if self.noise < 0:
            raise ValueError(f"evidence.noise must be >= 0, got {self.noise}")


class MetaDataError(UserError, ValueError):
    pass


class MetaDataset:
    """Random access to a built meta-dataset folder (index, evidence, criterion, plan)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        for f in ("index.parquet", "index.json", "plan.json", "mask.safetensors", "evidence.safetensors"):
            if not (self.root / f).is_file():
                raise MetaDataError(f"meta-dataset {self.root} has no {f}")
        self.meta = json.loads((self.root / "index.json").read_text())["metadata"]

    @cached_property
    def index(self) -> list[dict]:
        import pyarrow.parquet as pq

        return pq.read_table(self.root / "index.parquet").to_pylist()

    @cached_property
    def evidence_index(self) -> list[dict]:
        import pyarrow.parquet as pq

        return pq.read_table(self.root / "evidence.parquet").to_pylist()

    @cached_property
    def evidence(self) -> torch.Tensor:
        return _load(self.root / "evidence.safetensors")["hidden"]  # (N, L, D)

    @cached_property
    def plan(self) -> TokenPlan:
        return TokenPlan.from_file(json.loads((self.root / "plan.json").read_text())["file"], str(self.root / "plan.json"))

    @cached_property
    def mask(self) -> torch.Tensor:
        valid = _load(self.root / "mask.safetensors")["valid"]  # (T, W)
        return valid[:, None, :].expand(valid.shape[0], self.plan.rank, valid.shape[1])

    def criterion(self, fold: str) -> dict[str, torch.Tensor]:
        p = self.root / f"criterion-{fold}.safetensors"
        if not p.is_file():
            raise MetaDataError(f"meta-dataset {self.root} has no criterion for fold {fold!r} ({p.name})")
        return _load(p)

    def rows(self, fold: str, split: str) -> list[dict]:
        if fold not in FOLDS:
            raise MetaDataError(f"unknown fold {fold!r}; known: {list(FOLDS)}")
        if split == "train":
            return [r for r in self.index if not is_heldout(fold, r["task_id"])]
        if split == "heldout":  # scored: a synthetic task of a held-out suite is in neither split
            return [r for r in self.index if is_scored(fold, r["task_id"])]
        raise MetaDataError(f"split must be train or heldout, got {split!r}")

    def _handle(self, shard: str):
        from safetensors import safe_open

        cache = self.__dict__.setdefault("_handles", {})
        if shard not in cache:
            path = self.root / shard
            try:
                f = safe_open(str(path), framework="pt")
                cache[shard] = (f, f.get_slice("tokens"), f.get_slice("scales"))
            except Exception as e:
                raise MetaDataError(f"{path}: truncated or corrupted shard ({e})") from e
        return cache[shard]

    def read_row(self, row: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw tokens (T, r, W) and scales (T, 2) of an index row (shard handles are cached)."""
        _, toks, scs = self._handle(row["shard"])
        o = row["offset"]
        try:
            return toks[o : o + 1][0], scs[o : o + 1][0]
        except Exception as e:
            raise MetaDataError(f"{self.root / row['shard']}: cannot read row {o} ({e})") from e

    def evidence_rows(self, task_id: str) -> list[int]:
        return [r["row"] for r in self.evidence_index if r["task_id"] == task_id]

    def slice_embedding(self, h: torch.Tensor, which: str) -> torch.Tensor:
        lay = self.meta["embedding_layout"]
        if which == "language":
            return h[..., lay["language"][0] : lay["language"][1], :]
        if which == "vision":
            return h[..., lay["vision"][0] : lay["vision"][1], :]
        return h

    def task_embedding(self, task_id: str, cfg: EvidenceConfig, rng: random.Random | None = None,
                       pool_tasks: list[str] | None = None) -> torch.Tensor:
        """z for a task: mean over |S| of its evidence episodes (first |S| without rng), or for
        dataset-level averaging the mean over all evidence of `pool_tasks`."""
        if cfg.averaging == "dataset":
            tasks = pool_tasks or sorted({r["task_id"] for r in self.evidence_index})
            rows = [i for t in tasks for i in self.evidence_rows(t)]
        else:
            rows = self.evidence_rows(task_id)
            if not rows:
                raise MetaDataError(f"no evidence embeddings for task {task_id}")
            if cfg.support > len(rows):  # clamping would make every |S| above it the same z
                raise MetaDataError(f"{self.root}: evidence.support is {cfg.support} but task {task_id} has "
                                    f"{len(rows)} evidence episode(s); record more (demos.evidence) or lower "
                                    f"evidence.support")
            rows = rng.sample(rows, cfg.support) if rng is not None else rows[:cfg.support]
        return self.slice_embedding(self.evidence[rows].mean(0), cfg.slice)


def _load(path: Path) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(str(path))
    except (SafetensorError, OSError) as e:
        raise MetaDataError(f"{path}: truncated or corrupted safetensors file ({e})") from e


class StreamingMetaDataset(IterableDataset):
    """Iterates the rows of one fold/split; each DataLoader worker (and distributed rank) reads
    a disjoint set of shard files, each opened once."""

    def __init__(self, root: str | Path, fold: str, split: str = "train", evidence: EvidenceConfig | None = None,
                 seed: int = 0, shuffle: bool = True, rank: int = 0, world: int = 1, epochs: int | None = 1):
        self.md = MetaDataset(root)
        self.fold, self.split = fold, split
        self.ev = evidence or EvidenceConfig()
        self.seed, self.shuffle, self.rank, self.world = seed, shuffle, rank, world
        self.epochs = epochs
        rows = self.md.rows(fold, split)
        if not rows:
            raise MetaDataError(f"meta-dataset {root}: no {split} rows for fold {fold!r}")
        self.by_shard: dict[str, list[dict]] = {}
        for r in rows:
            self.by_shard.setdefault(r["shard"], []).append(r)
        self.train_tasks = sorted({r["task_id"] for r in self.md.rows(fold, "train")})

    def __len__(self) -> int:
        return sum(len(v) for v in self.by_shard.values())

    def _my_shards(self, epoch: int) -> list[str]:
        shards = sorted(self.by_shard)
        if self.shuffle:
            random.Random(self.seed * 1000 + epoch).shuffle(shards)
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info else (0, 1)
        k, n = self.rank * nw + wid, self.world * nw
        return shards[k::n]  # fewer shards than readers: some readers get none (no duplicates)

    def __iter__(self):
        mask = self.md.mask
        epoch = 0
        while self.epochs is None or epoch < self.epochs:
            info = get_worker_info()
            rng = random.Random(f"{self.seed}:{epoch}:{self.rank}:{info.id if info else 0}")
            for shard in self._my_shards(epoch):
                rows = list(self.by_shard[shard])
                if self.shuffle:
                    rng.shuffle(rows)
                for r in rows:
                    t, s = self.md.read_row(r)  # (T, r, W), (T, 2); the shard is opened once
                    z = self.md.task_embedding(r["task_id"], self.ev, rng if self.split == "train" else None,
                                               pool_tasks=self.train_tasks)
                    if self.split == "train" and self.ev.noise:
                        g = torch.Generator().manual_seed(rng.getrandbits(31))
                        z = z + self.ev.noise * torch.randn(z.shape, generator=g)
                    yield {"z": z, "tokens": normalize(t, s, mask), "scales": s, "task_id": r["task_id"],
                           "step": r["step"], "row": r["row"]}
            epoch += 1


def collate(samples: list[dict]) -> dict:
    return {"z": torch.stack([s["z"] for s in samples]), "tokens": torch.stack([s["tokens"] for s in samples]),
            "scales": torch.stack([s["scales"] for s in samples]), "task_id": [s["task_id"] for s in samples],
            "step": [s["step"] for s in samples], "row": [s["row"] for s in samples]}
