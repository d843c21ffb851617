"""Seeded, recorded split of each task's demo episodes into train / evidence / heldout.

train     fits the experts (and the base / MT-VLA)
evidence  the videos the frozen encoder turns into task embeddings (never trains a policy)
heldout   offline action error only: never trains anything, never serves as evidence
"""

from __future__ import annotations

import json
import random
from dataclasses import dataclass
from pathlib import Path

from wizard_core.io.atomic import atomic_write_text

SPLITS = ("train", "evidence", "heldout")
SPLIT_FILE = "splits.json"


@dataclass
class SplitConfig:
    heldout: int = 2
    evidence: int = 2
    seed: int = 0

    def __post_init__(self):
        if self.heldout < 0 or self.evidence < 0:
            raise ValueError(f"split sizes must be >= 0, got heldout={self.heldout}, evidence={self.evidence}")


def split_task(episodes: list[int], cfg: SplitConfig, task_id: str) -> dict[int, str]:
    """Per task: heldout first, then evidence, rest train; the draw depends on (seed, task)."""
    need = cfg.heldout + cfg.evidence + 1
    if len(episodes) < need:
        raise ValueError(
            f"task {task_id} has {len(episodes)} episode(s); the split needs at least {need} "
            f"({cfg.heldout} heldout + {cfg.evidence} evidence + 1 train)"
        )
    order = sorted(episodes)
    random.Random(f"{cfg.seed}:{task_id}").shuffle(order)
    out = {}
    for i, ep in enumerate(order):
        out[ep] = "heldout" if i < cfg.heldout else "evidence" if i < cfg.heldout + cfg.evidence else "train"
    return out


def make_splits(task_episodes: dict[str, list[int]], cfg: SplitConfig) -> dict:
    return {"seed": cfg.seed, "heldout": cfg.heldout, "evidence": cfg.evidence,
            "tasks": {t: {str(k): v for k, v in sorted(split_task(eps, cfg, t).items())}
                      for t, eps in sorted(task_episodes.items())}}


def write_splits(path: str | Path, splits: dict) -> Path:
    return atomic_write_text(Path(path), json.dumps(splits, indent=1))


def meta_tasks(splits: dict) -> list[str]:
    """The meta-training-only tasks a pretraining suite's splits record (`demos.meta_tasks`)."""
    return sorted(splits.get("meta_tasks", []))


def expert_tasks(splits: dict, suite: str) -> list[str]:
    """The tasks of a suite that get experts: every split task of an evaluation suite, the
    recorded meta-training tasks of a pretraining suite (its other tasks pretrain the base)."""
    from wizard_core.io.folds import META_SUITES

    return meta_tasks(splits) if suite in META_SUITES else sorted(splits["tasks"])


def pretrain_tasks(splits: dict) -> list[str]:
    """The tasks of a demos dataset that pretrain the base: all but its meta-training tasks."""
    meta = set(meta_tasks(splits))
    return sorted(t for t in splits["tasks"] if t not in meta)


def read_splits(root: str | Path) -> dict:
    p = Path(root) / SPLIT_FILE
    if not p.is_file():
        raise FileNotFoundError(f"no {SPLIT_FILE} in {root} (the demos stage records it)")
    return json.loads(p.read_text())


def episodes_of(splits: dict, task_id: str, split: str) -> list[int]:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; one of {SPLITS}")
    if task_id not in splits["tasks"]:
        raise KeyError(f"task {task_id} is not in the recorded splits")
    return sorted(int(k) for k, v in splits["tasks"][task_id].items() if v == split)
