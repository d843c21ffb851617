"""Run experts / snapshots for every task of a suite in parallel worker processes."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


@dataclass
class ExpertsStageConfig:
    """The `experts_stage` section: parallel tasks, which tasks, and where experts start
    (`scene_init`: from their scene's multi-task adapter, the scene_init stage's, else B = 0)."""

    workers: int = 2
    tasks: list[int] | None = None
    scene_init: bool = False
    scene_init_steps: int = 3000  # the scene adapter's budget; the experts' loop settings otherwise

    def __post_init__(self):
        if self.scene_init_steps <= 0:
            raise ValueError(f"experts_stage.scene_init_steps must be positive, got {self.scene_init_steps}")


@dataclass(frozen=True)
class ExpertJob:
    """One task's phase 1 (expert) or phase 2 (snapshots), as handed to a worker process."""

    phase: int
    task_id: str
    params: str
    demos_root: str
    backbone_dir: str
    expert_dir: str
    snapshots_dir: str
    init: str | None = None  # phase 1: the scene adapter the expert starts from (None: B = 0)


def _job(job: ExpertJob) -> dict:
    phase, task_id, params, demos_root = job.phase, job.task_id, job.params, job.demos_root
    backbone_dir, exp_dir, snap_dir = job.backbone_dir, job.expert_dir, job.snapshots_dir
    os.environ.setdefault("LP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from wizard_core.backbone import load_backbone
    from wizard_core.experts import PolicyTrainConfig, SnapshotConfig, train_expert, train_snapshots
    from wizard_core.io.config import load_params, load_section
    from wizard_core.params import lora_settings

    p = load_params(params)
    bb = load_backbone(backbone_dir)
    if phase == 1:
        cfg = load_section(PolicyTrainConfig, "experts", p)
        info = train_expert(bb, lora_settings(p), task_id, Path(demos_root), Path(exp_dir), cfg, progress=False,
                            init=None if job.init is None else Path(job.init))
        e = info["heldout_action_error"]
        return {"task_id": task_id, "summary": f"{info['steps']} steps, loss {info['final_loss']:.4f}, {info['seconds']:.0f}s, "
                f"held-out action error {e['expert']:.4f} (base {e['base']:.4f})", **info}
    cfg = load_section(SnapshotConfig, "snapshots", p)
    shift = load_section(PolicyTrainConfig, "experts", p).image_shift
    idx = train_snapshots(bb, task_id, Path(demos_root), Path(exp_dir), Path(snap_dir), cfg, shift, progress=False)
    return {"task_id": task_id, "summary": f"{len(idx['snapshots'])} snapshots, {idx['seconds']:.0f}s", **idx}


def run_experts(suite: str, params: Path, phase: int, demos: Path, backbone: Path, experts: Path,
              snapshots: Path, workers: int = 0, scene_init: Path | None = None) -> list[dict]:
    """Every expert task of `suite` (phase 1: experts, 2: snapshots). `scene_init`: the
    scene_init stage's folder; phase 1 starts each expert from its scene's adapter there, if
    any (`experts/scene.py`). -> the per-task results."""
    from wizard_core.data.splits import expert_tasks, read_splits
    from wizard_core.io.config import load_section
    from wizard_core.io.workers import run_jobs
    from wizard_core.libero.tasks import check_suite
    from wizard_core.params import workers_config

    if phase not in (1, 2):
        raise ValueError(f"phase must be 1 or 2, got {phase}")
    check_suite(suite)
    cfg = load_section(ExpertsStageConfig, "experts_stage", params)
    task_ids = expert_tasks(read_splits(demos / suite), suite)  # a pretraining suite's: its meta-training tasks
    if cfg.tasks is not None:
        task_ids = [t for t in task_ids if int(t.split("/")[1]) in cfg.tasks]
    init = None
    if phase == 1 and scene_init is not None:
        from wizard_core.experts.scene import scene_init_for

        init = scene_init_for(scene_init, suite)
    jobs = [ExpertJob(phase, t, str(params), str(demos / suite), str(backbone), str(experts / suite / t.split("/")[1]),
                      str(snapshots / suite / t.split("/")[1]), None if init is None else str(init)) for t in task_ids]
    n = workers or cfg.workers
    if n > 1 and len(jobs) > 1 and phase == 1:  # longest first: with a per-frame step budget the long tasks set the wall time
        frames = _train_frames(demos / suite)
        jobs.sort(key=lambda j: -frames.get(j.task_id, 0))
    res = sorted(run_jobs(_job, jobs, n, describe=lambda j: f"{suite} task {j.task_id} (phase {phase})",
                          pool=workers_config(params), stage="experts" if phase == 1 else "snapshots"),
                 key=lambda r: r["task_id"])
    if phase == 1:  # a suite without tasks to adapt (no meta-training tasks) still gets its folder
        write_summary(res, experts / suite / "summary.json")
    else:
        write_snapshot_summary(res, snapshots / suite / "summary.json")
    return res


def _train_frames(demos_root: Path) -> dict[str, int]:
    """Frames of each task's training episodes, from the dataset's episode table
    (LeRobotDataset v3 `meta/episodes/*/*.parquet`, columns episode_index and length), read with
    pyarrow: lerobot's `load_episodes` would import torch and datasets into the stage's parent,
    ~10 s before the first worker starts."""
    import pyarrow.parquet as pq

    from wizard_core.data.splits import episodes_of, read_splits

    files = sorted((demos_root / "meta" / "episodes").glob("*/*.parquet"))
    rows = pq.read_table(files, columns=["episode_index", "length"]).to_pydict() if files else {}
    length = dict(zip(rows.get("episode_index", []), rows.get("length", []), strict=True))
    splits = read_splits(demos_root)
    return {t: sum(length.get(i, 0) for i in episodes_of(splits, t, "train")) for t in splits["tasks"]}


def write_summary(res: list[dict], path: Path) -> dict:
    """Per-task and mean train time and held-out action error (expert vs base) of a suite."""
    import json

    from wizard_core.io.atomic import atomic_write_text

    tasks = {r["task_id"]: {"seconds": r["seconds"], "final_loss": r["final_loss"], "samples_per_s": r["samples_per_s"],
                            **r["heldout_action_error"]} for r in res}
    n = len(tasks)
    mean = {k: sum(t[k] for t in tasks.values()) / n if n else None for k in ("seconds", "samples_per_s", "base", "expert")}
    out = {"tasks": tasks, "mean": mean, "expert_over_base": mean["expert"] / mean["base"] if mean["base"] else None}
    atomic_write_text(path, json.dumps(out, indent=1))
    return out


def write_snapshot_summary(res: list[dict], path: Path) -> dict:
    """Snapshots per task of a suite, and their train time."""
    import json

    from wizard_core.io.atomic import atomic_write_text

    out = {"tasks": {r["task_id"]: {"snapshots": len(r["snapshots"]), "seconds": r["seconds"]} for r in res}}
    atomic_write_text(path, json.dumps(out, indent=1))
    return out
