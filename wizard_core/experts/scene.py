"""Scene adapters (`scene_init`): one multi-task LoRA per synthetic suite whose tasks share one
scene with their whole parent suite (LIBERO-Goal's; not LIBERO-Spatial's, a layout per task),
trained on its tasks' training episodes, that every expert of that scene (the parent suite's
tasks and the synthetic suite's own) starts from instead of B = 0. A task's expert is then its
scene's shared update plus the task's own part (measured: docs/results/scene-init-run3.md).

Clean by construction: a synthetic task trains the scene adapter only where it trains in every
fold that trains its scene's official tasks (`trains_every_fold_of_its_scene`); a
cross-validation part that would hold out one of them is refused (`check_scene_init`).
Output: `<out>/scene_init.json` and, when enabled, `<out>/<synthetic suite>/adapter`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

SCENE_FILE = "scene_init.json"


def trains_every_fold_of_its_scene(task_id: str) -> bool:
    """Whether a synthetic task trains in every fold whose training tasks include its parent
    suite's (all but the fold that holds that suite out)."""
    from wizard_core.io.folds import FOLD_TO_SUITE, FOLDS, SYNTHETIC_SUITES, is_heldout

    parent = SYNTHETIC_SUITES[task_id.split("/")[0]]
    return all(not is_heldout(f, task_id) for f in FOLDS if FOLD_TO_SUITE.get(f) != parent)


def scene_init_tasks(task_ids: list[str]) -> list[str]:
    """The synthetic tasks of `task_ids` that may train their scene's adapter."""
    return sorted(t for t in task_ids if trains_every_fold_of_its_scene(t))


def run_scene_init(cfg, expert_cfg, lora, demos: Path, backbone_dir: Path, out: Path, progress: bool = True) -> dict:
    """The scene_init stage: a scene adapter per synthetic suite with demos under `demos` (when
    `cfg.scene_init`; cfg is an ExpertsStageConfig), with the experts' settings `expert_cfg` (a
    PolicyTrainConfig) at `cfg.scene_init_steps` steps. -> the scene_init.json record."""
    from wizard_core.data.splits import expert_tasks, read_splits
    from wizard_core.experts.train import train_lora, training_sets
    from wizard_core.io.atomic import atomic_write_text
    from wizard_core.io.digest import adapter_digest
    from wizard_core.io.folds import SYNTHETIC_SUITES
    from wizard_core.io.synthetic_catalogue import CATALOGUE

    rec = {"enabled": cfg.scene_init, "steps": cfg.scene_init_steps, "lora": asdict(lora), "scenes": {}}
    out.mkdir(parents=True, exist_ok=True)
    if cfg.scene_init:
        from wizard_core.backbone import load_backbone
        from wizard_core.train import TrainConfig

        bb = None
        for suite, parent in SYNTHETIC_SUITES.items():
            if not (demos / suite).is_dir() or not CATALOGUE[suite].shared_scene:
                continue  # a suite of per-task layouts has no one scene to share
            tasks = scene_init_tasks(expert_tasks(read_splits(demos / suite), suite))
            if not tasks:
                continue
            bb = bb or load_backbone(backbone_dir)
            tc = TrainConfig(**{**asdict(expert_cfg.train), "steps": cfg.scene_init_steps, "checkpoint_every": 0})
            run_cfg = replace(expert_cfg, train=tc, epochs=None, min_steps=0)
            sets = training_sets([demos / suite], tasks, "train", expert_cfg.max_episodes_per_task)
            _, res = train_lora(bb, lora, sets, run_cfg, out / suite, f"scene[{suite}]", progress)
            rec["scenes"][suite] = {"parent": parent, "tasks": tasks, "adapter": f"{suite}/adapter",
                                    "hash": adapter_digest(out / suite / "adapter"), "steps": res.steps,
                                    "final_loss": res.final_loss, "seconds": res.seconds}
    atomic_write_text(out / SCENE_FILE, json.dumps(rec, indent=1))
    return rec


def read_scene_init(root: Path) -> dict:
    f = Path(root) / SCENE_FILE
    if not f.is_file():
        raise FileNotFoundError(f"{f} is missing: the scene_init stage writes it (`dvc repro scene_init`)")
    return json.loads(f.read_text())


def scene_init_for(root: Path, suite: str) -> Path | None:
    """The adapter the experts of `suite` start from: its scene's (the synthetic suite's own, or
    the one whose parent `suite` is), or None (B = 0) when disabled or the scene has none."""
    rec = read_scene_init(root)
    for syn, s in rec["scenes"].items():
        if suite in (syn, s["parent"]):
            return Path(root) / s["adapter"]
    return None


def check_scene_init(root: Path, fold: str, left_out: set[str]) -> None:
    """Refuse a cross-validation part (the training tasks `left_out`) that a scene adapter would
    leak into: one trained on a synthetic task that does not train beside the part."""
    from wizard_core.io.folds import trains_beside

    root = Path(root)
    if not (root / SCENE_FILE).is_file():
        return
    for syn, s in read_scene_init(root)["scenes"].items():
        bad = [t for t in s["tasks"] if not trains_beside(fold, t, left_out)]
        if bad:
            raise ValueError(f"cv: the {syn} scene adapter ({root / SCENE_FILE}) learnt from {bad[:3]}, which do not "
                             f"train beside the part {sorted(left_out)}: its experts would carry them into the "
                             "part; cross-validate without scene_init, or with parts that keep their scenes")
