"""Scripted demonstrations: the scripted expert runs each episode from a freshly sampled layout
(the env's own reset randomisation, seeded and recorded — never an official init state) and
the frames the policy would see are rendered before each of its actions, the episode ending at
the first step where the goal holds. While the expert fails more often than not, episodes are
planned physics-only instead and only the successful plans are replayed with rendering (kept
if the replay succeeds too), so failed attempts cost no frames.

Per task, episodes are cached under `<work>/<task>-<key>.npz` (plain numpy arrays, no pickle) so
a killed run resumes with the tasks already done. The key hashes everything a task's recording
depends on (the demos and sim settings, the task, the recorder's code), so a rerun with other
settings records afresh; a cache that cannot be read is recorded again. Every file is written
atomically.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import time
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from wizard_core.io.atomic import atomic_write_bytes, atomic_write_text
from wizard_core.libero.tasks import TaskInfo, load_init_states
from wizard_core.sim.config import SimConfig

if TYPE_CHECKING:
    from wizard_core.io.workers import WorkersConfig


@dataclass
class DemosConfig:
    """The `demos` section of params.yaml."""

    source: str = "scripted"  # scripted | lerobot (an existing LeRobot LIBERO dataset at `root`)
    root: str | None = None
    tasks: list[int] | None = None  # task indices of the suite (default: all; a synthetic suite: none)
    tasks_by_suite: dict[str, list[int]] = field(default_factory=dict)  # per-suite override of `tasks`; a
    # synthetic suite's tasks (`wizard_core/io/synthetic_catalogue.py`) are recorded only where it names them
    episodes_per_task: int = 10
    episodes_by_suite: dict[str, int] = field(default_factory=dict)  # per-suite override of `episodes_per_task`
    max_attempts_factor: int = 3  # attempts per wanted episode before giving up on a task
    fps: int = 20
    image_size: int = 64  # recorded frame size (the embedded backbone's input; paper profile 224)
    init_noise: float = 0.01  # rad; official init states carry ~1 cm of joint noise
    action_noise: float = 0.0  # DART: std of noise on the executed arm actions; labels stay the expert's
    max_steps: int = 600
    seed: int = 0
    workers: int = 2
    heldout: int = 2  # per task: held-out episodes (offline action error only)
    evidence: int = 2  # per task: evidence episodes (task embeddings only)
    # (the pretraining suite, libero_90, is never evaluated: all its episodes pretrain the base,
    # except those of its meta-training tasks)
    meta_tasks: list[int] = field(default_factory=list)  # libero_90 tasks recorded like an evaluation
    # suite's (episodes_per_task, heldout / evidence split) whose experts train meta-networks only
    min_official_distance: float = 1e-3  # a demo's initial state must differ from every official one
    give_up_after: int = 4  # stop a task whose first this-many attempts all failed (0: never)

    def __post_init__(self):
        if self.source not in ("scripted", "lerobot"):
            raise ValueError(f"demos.source must be scripted or lerobot, got {self.source!r}")
        if self.source == "lerobot" and not self.root:
            raise ValueError("demos.root is required when demos.source is 'lerobot'")
        if self.episodes_per_task <= self.heldout + self.evidence:
            raise ValueError(f"demos.episodes_per_task ({self.episodes_per_task}) must exceed heldout + evidence "
                             f"({self.heldout} + {self.evidence})")
        if self.workers <= 0 or self.fps <= 0 or self.image_size <= 0:
            raise ValueError("demos.workers / fps / image_size must be positive")
        from wizard_core.io.folds import ALL_SUITES

        for key in ("tasks_by_suite", "episodes_by_suite"):
            bad = [k for k in getattr(self, key) if k not in ALL_SUITES]
            if bad:
                raise ValueError(f"demos.{key}: unknown suite(s) {bad}; one of {list(ALL_SUITES)}")
        for suite, ids in self.tasks_by_suite.items():
            if not isinstance(ids, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
                raise ValueError(f"demos.tasks_by_suite[{suite!r}] must be a list of task indices, got {ids!r}")
        for suite, n in self.episodes_by_suite.items():
            if not isinstance(n, int) or n <= 0:
                raise ValueError(f"demos.episodes_by_suite[{suite!r}] must be a positive integer, got {n!r}")
        if not isinstance(self.meta_tasks, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                                            for i in self.meta_tasks):
            raise ValueError(f"demos.meta_tasks must be a list of libero_90 task indices, got {self.meta_tasks!r}")
        if len(set(self.meta_tasks)) != len(self.meta_tasks):
            raise ValueError(f"demos.meta_tasks lists a task twice: {self.meta_tasks}")
        if self.meta_tasks:
            pre = self.tasks_by_suite.get("libero_90", self.tasks)
            if pre is None:
                raise ValueError("demos.meta_tasks needs demos.tasks_by_suite.libero_90 (the pretraining tasks): "
                                 "with every libero_90 task pretraining the base, none is left for meta-training")
            both = sorted(set(pre) & set(self.meta_tasks))
            if both:
                raise ValueError(f"demos.meta_tasks {both} also pretrain the base (demos.tasks_by_suite.libero_90); "
                                 "a meta-training task must be new to the base")
        if not 0 <= self.action_noise <= 1:
            raise ValueError(f"demos.action_noise must be in [0, 1] (action units), got {self.action_noise}")
        if self.give_up_after < 0:
            raise ValueError(f"demos.give_up_after must be >= 0, got {self.give_up_after}")


def is_meta_task(cfg: DemosConfig, suite: str, index: int | None) -> bool:
    """Whether task `index` of `suite` is a meta-training-only task: one of libero_90's
    `demos.meta_tasks`, or any task of a synthetic suite."""
    from wizard_core.io.folds import SYNTHETIC_SUITES

    return suite in SYNTHETIC_SUITES or (suite == "libero_90" and index in cfg.meta_tasks)


def chosen_tasks(cfg: DemosConfig, suite: str) -> list[int] | None:
    """The task indices the demos stage records for `suite` (None: all of them): the suite's
    `tasks_by_suite` entry, else `tasks`; a synthetic suite records only what `tasks_by_suite`
    names; libero_90 adds its meta-training tasks to its pretraining ones."""
    from wizard_core.io.folds import SYNTHETIC_SUITES

    if suite in SYNTHETIC_SUITES:
        return list(cfg.tasks_by_suite.get(suite, []))
    chosen = cfg.tasks_by_suite.get(suite, cfg.tasks)
    if chosen and suite == "libero_90" and cfg.meta_tasks:  # pretraining + meta-training tasks
        chosen = sorted([*chosen, *cfg.meta_tasks])
    return chosen


def split_sizes(cfg: DemosConfig, suite: str, index: int | None = None) -> tuple[int, int]:
    """(heldout, evidence) episodes of task `index` of `suite`: none for a pretraining task."""
    from wizard_core.io.folds import EVAL_SUITES

    return (cfg.heldout, cfg.evidence) if suite in EVAL_SUITES or is_meta_task(cfg, suite, index) else (0, 0)


def episodes_wanted(cfg: DemosConfig, suite: str, index: int | None = None) -> int:
    n = cfg.episodes_per_task if is_meta_task(cfg, suite, index) else cfg.episodes_by_suite.get(suite, cfg.episodes_per_task)
    if n <= sum(split_sizes(cfg, suite, index)):
        raise ValueError(f"demos: {n} episodes per task of {suite} must exceed heldout + evidence "
                         f"({cfg.heldout} + {cfg.evidence})")
    return n


def write_suite_splits(path: Path, cfg: DemosConfig, suite: str, ds_tasks: dict[str, list[int]]) -> list[str]:
    """splits.json of a suite's recorded episodes (task id -> episode indices), each task split by
    its own sizes (`split_sizes`); a pretraining suite's also lists its meta-training tasks.
    -> the tasks with too few episodes to split (left out of splits.json)."""
    from wizard_core.data.splits import SplitConfig, make_splits, write_splits

    groups: dict[tuple[int, int], dict[str, list[int]]] = {}
    for t, eps in ds_tasks.items():
        size = split_sizes(cfg, suite, int(t.split("/")[1]))
        if len(eps) > sum(size):
            groups.setdefault(size, {})[t] = eps
    parts = [make_splits(g, SplitConfig(h, e, cfg.seed)) for (h, e), g in sorted(groups.items())]
    base = split_sizes(cfg, suite)
    splits = {"seed": cfg.seed, "heldout": base[0], "evidence": base[1],
              "tasks": dict(sorted(kv for p in parts for kv in p["tasks"].items()))}
    meta = sorted(t for t in splits["tasks"] if is_meta_task(cfg, suite, int(t.split("/")[1])))
    if meta:
        splits["meta_tasks"] = meta
        splits["meta_split"] = {"heldout": cfg.heldout, "evidence": cfg.evidence}
    write_splits(path, splits)
    return sorted(set(ds_tasks) - set(splits["tasks"]))


def write_report(path: Path, summary: dict) -> None:
    """demos_report.json without the wall times (`seconds`, the log has them): the same inputs
    write the same bytes, so a rerun's output hash equals the cached one and DVC's run cache
    still restores everything downstream."""
    timeless = {k: v for k, v in summary.items() if k != "seconds"}
    timeless["tasks"] = [{k: v for k, v in t.items() if k != "seconds"} for t in summary["tasks"]]
    atomic_write_text(path, json.dumps(timeless, indent=1))


def _stable_seed(cfg: DemosConfig, task: TaskInfo, attempt: int) -> int:
    import zlib

    return zlib.crc32(f"{cfg.seed}:{task.task_id}:{attempt}".encode()) & 0x7FFFFFFF


def official_distance(state: np.ndarray, official: np.ndarray) -> float:
    """Smallest L-inf distance between a sim state and any official init state (time excluded)."""
    a = np.asarray(state)[1:]
    b = np.asarray(official)[:, 1:]
    n = min(a.shape[0], b.shape[1])
    return float(np.abs(b[:, :n] - a[None, :n]).max(axis=1).min())


class _Recorder:
    """What the policy sees before each action: both frames (180-degree convention) and the
    8-D state; the sim state before the first action is the episode's initial layout."""

    def __init__(self, sim):
        from wizard_core.sim.env import state_vector

        self.sim, self._state_vector = sim, state_vector
        self.images, self.wrist, self.states = [], [], []
        self.start_state = None

    def __call__(self, raw_obs: dict) -> None:
        if self.start_state is None:
            self.start_state = self.sim.sim_state()
        f = self.sim.render()
        self.images.append(f["agentview"][::-1, ::-1])  # the policy's convention (180 degrees)
        self.wrist.append(f["robot0_eye_in_hand"][::-1, ::-1])
        self.states.append(self._state_vector(raw_obs))


def _replay(sim, seed: int, actions: list, rec: _Recorder) -> bool:
    """Replay a physics-only plan from the same seeded layout, recording; True if it succeeds."""
    raw = sim.reset(seed=seed)
    for a in actions:
        rec(raw)
        res = sim.step(a)
        raw = res.obs
        if res.success:
            return True
    return False


def record_task(task: TaskInfo, cfg: DemosConfig, sim_cfg: SimConfig | None = None, progress=None,
                layout_seed: int | None = None) -> dict:
    """Record episodes of one task (module docstring); returns arrays per kept episode and a report.
    `sim_cfg` is the shared `sim` section (rendering switches); size and start noise come from `cfg`.
    `layout_seed`: record every episode from this one layout (then only `cfg.action_noise` makes
    them differ); by default each attempt draws its own."""
    from dataclasses import replace

    from wizard_core.sim.env import LiberoSim
    from wizard_core.sim.scripted import ScriptedExpert

    sim_cfg = replace(sim_cfg or SimConfig(), image_size=cfg.image_size, init_noise=cfg.init_noise)
    official = load_init_states(task) if task.init_states_file is not None else None  # None: synthetic
    want = episodes_wanted(cfg, task.suite, task.index)
    episodes, attempts, failures = [], 0, Counter()
    t0 = time.perf_counter()
    with LiberoSim(task, sim_cfg) as sim:
        while len(episodes) < want and attempts < want * cfg.max_attempts_factor:
            if cfg.give_up_after and attempts >= cfg.give_up_after and not episodes:
                failures["gave up"] = 1  # the scripted expert does not solve this task (docs/scripted_expert.md)
                break
            noise_seed = _stable_seed(cfg, task, attempts)
            seed = noise_seed if layout_seed is None else layout_seed
            # while at least half the plans succeed, render during the plan (one physics pass);
            # otherwise plan physics-only and replay only the plans that succeed
            live = 2 * len(episodes) >= attempts
            attempts += 1
            rec = _Recorder(sim) if live else None
            tr = ScriptedExpert(sim, max_steps=cfg.max_steps, stop_on_success=True, before_step=rec,
                                action_noise=cfg.action_noise).run(seed=seed, noise_seed=noise_seed)
            if not tr.success:
                failures[tr.reason] += 1
                continue
            if rec is None:
                rec = _Recorder(sim)
                if not _replay(sim, seed, tr.executed, rec):
                    failures["replay diverged"] += 1
                    continue
            n = len(rec.images)  # a replay may reach the goal a step or two early
            if n == 0:
                failures["no steps recorded"] += 1
                continue
            dist = official_distance(rec.start_state, official) if official is not None else -1.0  # -1: none
            if 0 <= dist < cfg.min_official_distance:
                failures["layout equals an official init state"] += 1
                continue
            episodes.append({"image": np.stack(rec.images), "image2": np.stack(rec.wrist), "state": np.stack(rec.states),
                             "action": np.stack(tr.actions[:n]).astype(np.float32), "seed": seed,
                             "official_distance": dist})
            if progress is not None:
                progress(task, len(episodes))
    report = {"task": task.task_id, "prompt": task.language, "kept": len(episodes), "attempts": attempts,
              "scripted_success": len(episodes) / attempts if attempts else 0.0,
              "lengths": [int(len(e["action"])) for e in episodes], "failures": dict(failures),
              "seconds": round(time.perf_counter() - t0, 1)}
    return {"episodes": episodes, "report": report}


_RECORDER_CODE = ("demos.py", "env.py", "config.py", "../libero/install.py", "../libero/tasks.py", "../libero/synthetic.py",
                  "../io/synthetic_catalogue.py",
                  *sorted(f"scripted/{f.name}" for f in (Path(__file__).parent / "scripted").glob("*.py")))


def task_cache_key(task: TaskInfo, cfg: DemosConfig, sim_cfg: SimConfig | None) -> str:
    """A digest of what one task's recorded episodes depend on: not the worker count, the task
    lists or the split sizes, but how many episodes the task wants."""
    from dataclasses import asdict

    here = Path(__file__).parent
    skip = {"workers", "tasks", "tasks_by_suite", "meta_tasks", "episodes_per_task", "episodes_by_suite", "heldout",
            "evidence"}
    demos = {k: v for k, v in asdict(cfg).items() if k not in skip} | {"episodes": episodes_wanted(cfg, task.suite, task.index)}
    body = {"task": [task.task_id, task.language, hashlib.sha256(task.bddl_file.read_bytes()).hexdigest()], "demos": demos,
            "sim": asdict(sim_cfg) if sim_cfg else None,
            "code": [hashlib.sha256((here / f).read_bytes()).hexdigest() for f in _RECORDER_CODE]}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:12]


def task_cache_path(work: Path, task: TaskInfo, cfg: DemosConfig, sim_cfg: SimConfig | None) -> Path:
    return work / f"{task.index:02d}-{task_cache_key(task, cfg, sim_cfg)}.npz"


def save_task_cache(path: Path, rec: dict) -> None:
    """The episodes (.npz) then the report (.json), each atomic; the cache counts once both exist."""
    arrays = {}
    for i, e in enumerate(rec["episodes"]):
        for k in ("image", "image2", "state", "action"):
            arrays[f"{i}/{k}"] = e[k]
        arrays[f"{i}/seed"] = np.array(e["seed"], dtype=np.int64)
        arrays[f"{i}/official_distance"] = np.array(e["official_distance"])
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    atomic_write_text(path.with_suffix(".json"), json.dumps(rec["report"], indent=1))


def load_task_cache(path: Path) -> dict | None:
    """A task's cached recording, or None when there is none or it cannot be read (then it is
    removed, to be recorded again)."""
    rep = path.with_suffix(".json")
    if not (path.is_file() and rep.is_file()):
        return None
    try:
        z = np.load(path, allow_pickle=False)
        n = len({k.split("/")[0] for k in z.files})
        eps = [{k: z[f"{i}/{k}"] for k in ("image", "image2", "state", "action")} | {"seed": int(z[f"{i}/seed"]),
                "official_distance": float(z[f"{i}/official_distance"])} for i in range(n)]
        return {"episodes": eps, "report": json.loads(rep.read_text())}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        print(f"demos: unreadable task cache {path} ({type(e).__name__}: {e}); recording the task again", flush=True)
        path.unlink(missing_ok=True)
        rep.unlink(missing_ok=True)
        return None


def _worker(args):
    import os

    os.environ.setdefault("LP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    task, cfg, sim_cfg, cache = args
    rec = record_task(task, cfg, sim_cfg)
    save_task_cache(Path(cache), rec)
    return task.task_id, rec["report"]


def run_demos(suite: str, cfg: DemosConfig, out_dir: str | Path, sim_cfg: SimConfig | None = None,
              pool: WorkersConfig | None = None) -> dict:
    """The demos stage: `suite`'s demonstrations from the scripted expert (`generate_suite`) or,
    with `demos.source: lerobot`, from an existing LeRobot-format dataset (`import_lerobot`)."""
    from wizard_core.io.folds import SYNTHETIC_SUITES
    from wizard_core.libero.tasks import check_suite

    check_suite(suite)
    if cfg.source == "lerobot":
        if suite not in SYNTHETIC_SUITES:
            return import_lerobot(suite, cfg, out_dir)
        if chosen_tasks(cfg, suite):
            raise ValueError(f"demos.tasks_by_suite.{suite}: synthetic tasks are recorded by the scripted expert "
                             "(demos.source: scripted); a LeRobot dataset has none")
        return write_empty_suite(suite, cfg, Path(out_dir))
    return generate_suite(suite, cfg, out_dir, sim_cfg=sim_cfg, pool=pool)


def generate_suite(suite: str, cfg: DemosConfig, out_dir: str | Path, progress: bool = True,
                   sim_cfg: SimConfig | None = None, pool: WorkersConfig | None = None) -> dict:
    """All tasks of a suite -> LeRobotDataset at out_dir (+ splits.json, demos_report.json);
    `pool`: where the recording jobs run (default: local processes)."""
    from wizard_core.data.demos import DemoSet
    from wizard_core.data.write import DemoWriter
    from wizard_core.io.workers import run_jobs
    from wizard_core.libero.tasks import suite_tasks

    out_dir = Path(out_dir)
    tasks = suite_tasks(suite)
    chosen = chosen_tasks(cfg, suite)
    if chosen is not None:
        bad = [i for i in chosen if not 0 <= i < len(tasks)]
        if bad:
            raise ValueError(f"demos.tasks: unknown task index(es) {bad} for {suite} (00..{len(tasks) - 1:02d})")
        tasks = [tasks[i] for i in chosen]
    if not tasks:
        return write_empty_suite(suite, cfg, out_dir)
    work = out_dir.parent / f".{out_dir.name}.work"
    work.mkdir(parents=True, exist_ok=True)
    caches = {t.task_id: task_cache_path(work, t, cfg, sim_cfg) for t in tasks}
    for f in work.iterdir():  # other settings' recordings (and torn temporaries) never mix in
        if f.with_suffix(".npz") not in caches.values():
            f.unlink()
    todo = [(t, cfg, sim_cfg, str(caches[t.task_id])) for t in tasks if load_task_cache(caches[t.task_id]) is None]
    t0 = time.perf_counter()
    reports = []
    extra = {"generator": "wizard_core.sim.scripted", "init_noise": cfg.init_noise,
             "render": {"msaa": bool(sim_cfg and sim_cfg.msaa), "reflections": bool(sim_cfg.reflections if sim_cfg else True)}}
    with contextlib.ExitStack() as stack:
        # tasks come back in task order and are written while the workers (spawned: fresh EGL
        # contexts) record the next ones (the writer would otherwise encode every video at the end
        # with a core idle)
        results = run_jobs(_worker, todo, cfg.workers, ordered=True, describe=lambda a: f"demos of {a[0].task_id}",
                           pool=pool, stage="demos")
        stack.callback(results.close)
        w = stack.enter_context(DemoWriter(out_dir, suite, fps=cfg.fps, image_size=cfg.image_size, scripted=True, extra=extra))
        pending = {a[0].task_id for a in todo}
        for t in tasks:
            if t.task_id in pending:
                tid, rep = next(results)
                if progress:
                    print(f"demos {tid}: kept {rep['kept']}/{rep['attempts']} ({rep['seconds']}s)", flush=True)
            rec = load_task_cache(caches[t.task_id])
            if rec is None:
                raise RuntimeError(f"demos {t.task_id}: the recording in {caches[t.task_id]} vanished or is unreadable")
            reports.append(rec["report"])
            for e in rec["episodes"]:
                w.add_episode({"image": e["image"], "image2": e["image2"]}, e["state"], e["action"],
                              t.language, t.task_id, seed=e["seed"])
        ds_tasks = {t.task_id: [] for t in tasks}
        for idx, tid in w.episode_task.items():
            ds_tasks[tid].append(int(idx))
    unusable = write_suite_splits(out_dir / "splits.json", cfg, suite, ds_tasks)
    summary = {"suite": suite, "scripted": True, "tasks": reports, "seconds": round(time.perf_counter() - t0, 1),
               "episodes": sum(r["kept"] for r in reports), "tasks_without_enough_demos": unusable}
    write_report(out_dir / "demos_report.json", summary)
    import shutil

    shutil.rmtree(work, ignore_errors=True)
    DemoSet(out_dir)  # sanity: it opens
    return summary


def write_empty_suite(suite: str, cfg: DemosConfig, out_dir: Path) -> dict:
    """A suite with no task to record (a synthetic suite that `tasks_by_suite` does not name):
    out_dir holds an empty splits.json and the report, and no dataset."""
    from wizard_core.io.atomic import atomic_dir

    summary = {"suite": suite, "scripted": cfg.source == "scripted", "tasks": [], "seconds": 0.0, "episodes": 0,
               "tasks_without_enough_demos": []}
    with atomic_dir(out_dir) as tmp:
        (tmp / "splits.json").write_text(json.dumps({"seed": cfg.seed, "heldout": cfg.heldout,
                                                     "evidence": cfg.evidence, "tasks": {}}, indent=1))
        write_report(tmp / "demos_report.json", summary)
    return summary


def import_lerobot(suite: str, cfg: DemosConfig, out_dir: str | Path) -> dict:
    """Take the episodes of `suite`'s tasks from an existing LeRobot-format LIBERO dataset at
    `cfg.root` (matched by prompt), resized to `cfg.image_size`, into our layout."""
    import torch

    from wizard_core.data.demos import DemoDataError, DemoSet
    from wizard_core.data.write import DemoWriter
    from wizard_core.libero.tasks import suite_tasks

    src = DemoSet(cfg.root)
    by_prompt = {t.language.strip().lower(): t for t in suite_tasks(suite)}
    if cfg.tasks:
        keep = {suite_tasks(suite)[i].task_id for i in cfg.tasks}
        keep |= {suite_tasks(suite)[i].task_id for i in cfg.meta_tasks if is_meta_task(cfg, suite, i)}
        by_prompt = {p: t for p, t in by_prompt.items() if t.task_id in keep}
    meta = src.dataset.meta.episodes
    chosen = []
    for i in range(len(meta)):
        row = meta[i]
        prompt = (row["tasks"][0] if isinstance(row["tasks"], list) else str(row["tasks"])).strip().lower()
        if prompt in by_prompt:
            chosen.append((int(row["episode_index"]), int(row["dataset_from_index"]), int(row["dataset_to_index"]),
                           by_prompt[prompt]))
    if not chosen:
        raise DemoDataError(f"{cfg.root}: no episode's prompt matches a task of {suite}")
    t0 = time.perf_counter()
    counts: dict[str, int] = {}
    s = cfg.image_size

    def resized(img: torch.Tensor) -> np.ndarray:  # (3, H, W) float [0, 1] -> (s, s, 3) uint8
        if img.shape[-1] != s:
            img = torch.nn.functional.interpolate(img[None], size=(s, s), mode="bilinear", align_corners=False)[0]
        return (img.clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()

    with DemoWriter(out_dir, suite, fps=cfg.fps, image_size=s, scripted=False,
                    extra={"imported_from": str(cfg.root)}) as w:
        for _ep, start, stop, task in chosen:
            if counts.get(task.task_id, 0) >= episodes_wanted(cfg, suite, task.index):
                continue
            items = [src.dataset[j] for j in range(start, stop)]
            frames = {k: np.stack([resized(it[f"observation.images.{k}"]) for it in items]) for k in ("image", "image2")}
            states = np.stack([np.asarray(it["observation.state"], dtype=np.float32) for it in items])
            actions = np.stack([np.asarray(it["action"], dtype=np.float32) for it in items])
            w.add_episode(frames, states, actions, task.language, task.task_id, seed=None)
            counts[task.task_id] = counts.get(task.task_id, 0) + 1
        ds_tasks: dict[str, list[int]] = {}
        for idx, tid in w.episode_task.items():
            ds_tasks.setdefault(tid, []).append(int(idx))
    unusable = write_suite_splits(Path(out_dir) / "splits.json", cfg, suite, ds_tasks)
    summary = {"suite": suite, "scripted": False, "source": str(cfg.root),
               "tasks": [{"task": t, "kept": n} for t, n in sorted(counts.items())],
               "episodes": sum(counts.values()), "seconds": round(time.perf_counter() - t0, 1),
               "tasks_without_enough_demos": unusable}
    write_report(Path(out_dir) / "demos_report.json", summary)
    return summary
