"""The `evaluate` stage: every method on every held-out task of a fold (that has demos).

Closed loop: official init states (how many from params), 10 no-op settle steps, replanning
from action chunks, the suite's step limit; adapters merged into the weights; one worker per
core; rendering only on the steps where the policy reads an observation. Offline: action error
of each method on each task's held-out demo episodes.

An episode that raises is an error, not a failure: metrics.json counts errors per method and
the stage exits non-zero (after writing what it measured) when more than
`evaluate.max_error_fraction` of the episodes errored. A killed run resumes from its partial
log when the stage command is rerun; each logged row carries the key of what produced it (the
adapter's bytes, the backbone, the episode settings), and rows with another key, an init state
beyond `init_states`, an error or a missing adapter are run again. (`dvc repro` deletes a
stage's outputs before it runs, so under DVC a killed evaluate starts over.)

Outputs (eval/<fold>/): episodes.parquet (one row per episode), metrics.json, offline.json,
videos/*.mp4 and logs/*.mcap for a sample of episodes.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import zlib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from wizard_core.errors import UserError
from wizard_core.evaluate.protocol import EPISODE_FIELDS, METHODS, EvalConfig, check_predicate, max_steps, subgoals
from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.folds import heldout_suites, is_heldout
from wizard_core.io.workers import WorkersConfig, run_jobs

PARTIAL = ".episodes.partial.jsonl"


class EvaluationError(UserError, RuntimeError):
    """Too many episodes crashed for the table to mean anything."""


def is_error(row: dict) -> bool:
    """An episode that crashed or had no adapter (not a policy failure)."""
    return row["failure"].startswith(("error:", "missing adapter"))


def _file_key(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.is_file() else "missing"


def episode_key(adapter: Path | None, backbone_dir: Path, cfg: EvalConfig, sim_d: dict) -> str:
    """What a logged episode was produced by: the adapter's bytes, the backbone (its record and
    identity), and the settings an episode depends on (not workers, counts or videos)."""
    from wizard_core.backbone.build import backbone_id

    body = {"adapter": _file_key(adapter / "adapter_model.safetensors") if adapter else None,
            "adapter_config": _file_key(adapter / "adapter_config.json") if adapter else None,
            "backbone": backbone_id(backbone_dir),
            "episode": [getattr(cfg, k) for k in EPISODE_FIELDS], "sim": sim_d}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:16]


def read_partial(path: Path, keys: dict[tuple[str, str], str], init_states: int) -> dict:
    """The reusable rows of a partial log (see the module docstring); a torn line is skipped."""
    done: dict = {}
    if not path.is_file():
        return done
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            r = json.loads(line)
            k = (r["method"], r["task"], int(r["init_state"]))
        except (ValueError, KeyError, TypeError):
            print(f"evaluate: {path} line {n} is torn or not a row; ignored", flush=True)
            continue
        if r.get("key") == keys.get(k[:2]) and k[2] < init_states and not is_error(r):
            done[k] = r
    return done


def adapter_paths(fold: str, task_id: str, roots: dict[str, Path]) -> dict[str, Path | None]:
    suite, nn_ = task_id.split("/")
    out: dict[str, Path | None] = {"base": None}
    out["expert"] = roots["experts"] / suite / nn_ / "adapter"
    nearest = roots["baselines"] / fold / "nearest.json"
    if nearest.is_file():
        n = json.loads(nearest.read_text()).get(task_id)
        if n:
            s, k = n["neighbour"].split("/")
            out["nearest-neighbour"] = roots["experts"] / s / k / "adapter"
    out["mean-adapter"] = roots["baselines"] / fold / "mean-adapter" / "adapter"
    out["mt-vla"] = roots["baselines"] / fold / "mt-vla" / "adapter"
    if "generated" in roots:
        out["wizard"] = roots["generated"] / fold / suite / nn_
    return out


_CACHE: dict = {}  # per worker process: ("bb", dir), ("policy", ...) and ("sim", ...) entries


def _policy(method: str, adapter: Path | None, backbone_dir: str):
    """The backbone and `method`'s merged policy, kept per worker. Keyed by what they are made
    of (the backbone folder; the adapter's path, size and mtime), so a process that evaluates
    another backbone or a rewritten adapter never reuses a stale one."""
    from wizard_core.backbone import load_backbone
    from wizard_core.lora import load_merged

    bkey = ("bb", str(backbone_dir))
    if bkey not in _CACHE:
        for k in [k for k in _CACHE if k[0] in ("bb", "policy")]:  # one backbone per worker
            _CACHE.pop(k)
        _CACHE[bkey] = load_backbone(backbone_dir)
    st = (adapter / "adapter_model.safetensors").stat() if adapter is not None else None
    key = ("policy", str(backbone_dir), method, str(adapter), (st.st_size, st.st_mtime_ns) if st else None)
    if key not in _CACHE:
        bb = _CACHE[bkey]
        _CACHE[key] = bb.policy if adapter is None else load_merged(bb.policy, adapter)
    return _CACHE[bkey], _CACHE[key]


def _drop_other_scenes(keep: tuple) -> None:
    """Free every scene a worker holds but `keep`: a LIBERO scene costs ~0.8 GB of RSS, so a
    worker that kept all ten of a suite's scenes reached ~10 GB and, two of them on a 24 GB
    machine, was killed for memory. Jobs reach the workers sorted by task, so a worker builds
    each scene once (merged policies are a few MB each and stay)."""
    import gc

    for key in [k for k in _CACHE if k[0] == "sim" and k != keep]:
        _CACHE.pop(key).close()
    gc.collect()


def episode_sim(task_id: str, cfg: EvalConfig, sim_d: dict):
    """-> (task, sim): the evaluation scene of a task, as every method gets it (rendered at
    `evaluate.image_size`, no init noise: official init states only), kept per worker and keyed
    by the settings it was built with."""
    from wizard_core.libero.tasks import parse_task_id
    from wizard_core.sim.config import SimConfig
    from wizard_core.sim.env import LiberoSim

    task = parse_task_id(task_id)
    skey = ("sim", task_id, cfg.image_size, json.dumps(sim_d, sort_keys=True, default=str))
    if skey not in _CACHE:
        _drop_other_scenes(skey)
        _CACHE[skey] = LiberoSim(task, SimConfig(**{**sim_d, "image_size": cfg.image_size, "init_noise": 0.0}))
    return task, _CACHE[skey]


def rollout(sim, pol, task, init_idx: int, cfg: EvalConfig, on_step=None):
    """One evaluation episode from official init state `init_idx`, after a reset seeded per
    (seed, task, state) so that the physics warm start is reproducible and identical for every
    method (unseeded, actions differ run to run)."""
    from wizard_core.libero.tasks import load_init_states
    from wizard_core.sim.rollout import run_episode

    res = run_episode(sim, pol, max_steps=max_steps(task.suite, cfg), init_state=load_init_states(task)[init_idx],
                      seed=zlib.crc32(f"{cfg.seed}:{task.task_id}:{init_idx}".encode()), on_step=on_step)
    if not _EXIT_HOOK:
        _EXIT_HOOK.append(atexit.register(_close_scenes))
    return res


def _close_scenes() -> None:
    """Close the scenes a worker kept. One left to the interpreter's teardown prints EGL
    tracebacks from robosuite's render contexts (workers exit through sys.exit), and closing it
    after robosuite's own exit handler has terminated the EGL display does too: so this handler
    is registered after the first episode, when robosuite's is, and runs before it (LIFO)."""
    for key in [k for k in _CACHE if k[0] == "sim"]:
        _CACHE.pop(key).close()


_EXIT_HOOK: list = []


@dataclass(frozen=True)
class EpisodeJob:
    """One evaluation episode, as handed to a worker process."""

    method: str
    task_id: str
    init_state: int
    adapter: str | None  # PEFT adapter folder; None: the base policy
    backbone_dir: str
    cfg: dict  # EvalConfig fields
    sim: dict  # SimConfig fields
    media_dir: str | None = None  # write this episode's video and MCAP log here


def _episode_job(job: EpisodeJob) -> dict:
    """One (method, task, init state) rollout; never raises."""
    method, task_id, init_idx, adapter = job.method, job.task_id, job.init_state, job.adapter
    backbone_dir, cfg_d, sim_d, media_dir = job.backbone_dir, job.cfg, job.sim, job.media_dir
    os.environ.setdefault("LP_NUM_THREADS", "1")
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from wizard_core.sim.rollout import ChunkPolicy

    cfg = EvalConfig(**cfg_d)
    row = {"method": method, "suite": task_id.split("/")[0], "task": task_id, "init_state": init_idx,
           "success": False, "steps": 0, "failure": "", "subgoal_a": None, "subgoal_b": None, "actions_sha1": ""}
    try:
        if adapter is not None and not (Path(adapter) / "adapter_model.safetensors").is_file():
            row["failure"] = f"missing adapter {adapter}"
            return row
        task, sim = episode_sim(task_id, cfg, sim_d)
        bb, policy = _policy(method, Path(adapter) if adapter else None, backbone_dir)
        pol = ChunkPolicy(bb, policy, replan_every=cfg.replan_every, sample=cfg.sample)
        torch.manual_seed(zlib.crc32(f"{cfg.seed}:{method}:{task_id}:{init_idx}".encode()))
        frames = []
        record = media_dir is not None

        def on_step(step, obs, action, success):
            if record and obs is not None:
                frames.append((step, (obs["observation.images.image"][0].permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                               obs["observation.state"][0].numpy().tolist(), action.tolist(), success))

        res = rollout(sim, pol, task, init_idx, cfg, on_step=on_step)
        import hashlib

        digest = hashlib.sha1(np.asarray(res.actions, dtype=np.float64).tobytes()).hexdigest()  # determinism check
        row.update(success=res.success, steps=res.steps, failure="" if res.success else res.reason, actions_sha1=digest)
        goal = sim.env.env.parsed_problem["goal_state"]
        parts = subgoals(goal)
        if task.suite == "libero_10":  # the paper's A/B columns (a single-goal task has A only)
            row["subgoal_a"] = check_predicate(sim.env.env, parts[0])
            row["subgoal_b"] = check_predicate(sim.env.env, parts[1]) if len(parts) > 1 else None
        if record and frames:
            from wizard_core.evaluate.media import write_mcap, write_mp4

            stem = f"{method}-{task_id.replace('/', '_')}-{init_idx:02d}"
            write_mp4(Path(media_dir) / "videos" / f"{stem}.mp4", [f[1] for f in frames], fps=4)
            write_mcap(Path(media_dir) / "logs" / f"{stem}.mcap", frames, task.language, res.success)
    except Exception as e:  # a crashed episode is a recorded failure
        row["failure"] = f"error: {type(e).__name__}: {e}"
    return row


def evaluate_fold(fold: str, cfg: EvalConfig, roots: dict[str, Path], backbone_dir: Path, out_dir: Path,
                  tasks: list[str] | None = None, progress: bool = True, sim_cfg=None,
                  pool: WorkersConfig | None = None) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    methods = cfg.methods or list(METHODS)
    if tasks is None:
        tasks = heldout_tasks_with_demos(fold, roots["demos"])
    task_ids = tasks
    out_dir.mkdir(parents=True, exist_ok=True)
    partial = out_dir / PARTIAL
    from dataclasses import asdict

    from wizard_core.sim.config import SimConfig

    sim_d = asdict(sim_cfg or SimConfig())  # rendering switches shared with the demos stage
    paths = {t: adapter_paths(fold, t, roots) for t in task_ids}
    keys = {(m, t): episode_key(paths[t].get(m), backbone_dir, cfg, sim_d) for m in methods for t in task_ids}
    done = read_partial(partial, keys, cfg.init_states)
    jobs = []
    videos_left = {m: cfg.videos_per_method for m in methods}
    for m in methods:
        for t in task_ids:
            ad = paths[t].get(m)
            for k in range(cfg.init_states):
                if (m, t, k) in done:
                    continue
                media = str(out_dir) if videos_left[m] > 0 else None
                videos_left[m] -= 1 if media else 0
                jobs.append(EpisodeJob(m, t, k, str(ad) if ad else None, str(backbone_dir), cfg.__dict__, sim_d, media))
    atomic_write_text(partial, "".join(json.dumps(r) + "\n" for _, r in sorted(done.items())))  # only reusable rows
    if jobs:
        with open(partial, "a") as log:
            def consume(rows):
                for r in rows:
                    r["key"] = keys[(r["method"], r["task"])]
                    done[(r["method"], r["task"], r["init_state"])] = r
                    log.write(json.dumps(r) + "\n")
                    log.flush()
                    if progress:
                        print(f"eval {r['method']:<18} {r['task']} #{r['init_state']:02d}: "
                              f"{'success' if r['success'] else 'fail'} ({r['steps']} steps) {r['failure'][:60]}", flush=True)
            # by task, in process too: a worker keeps only its current task's scene
            consume(run_jobs(_episode_job, sorted(jobs, key=lambda j: (j.task_id, j.method)), cfg.workers,
                             describe=lambda j: f"{j.method} {j.task_id} #{j.init_state:02d}", pool=pool, stage="evaluate"))
    rows = [done[k] for k in sorted(done)]
    pq.write_table(pa.Table.from_pylist(rows), out_dir / ".episodes.parquet.tmp")
    (out_dir / ".episodes.parquet.tmp").replace(out_dir / "episodes.parquet")
    offline = offline_errors(fold, methods, task_ids, roots, backbone_dir)
    atomic_write_text(out_dir / "offline.json", json.dumps(offline, indent=1))
    metrics = summarize(rows, offline, methods, task_ids, cfg.max_steps)
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=1))
    check_errors(rows, cfg.max_error_fraction, out_dir)
    return metrics


def success_rates(adapters: dict[tuple[str, str], Path | None], init_states: int, cfg: EvalConfig,
                  backbone_dir: Path, where: Path, sim_cfg=None, pool: WorkersConfig | None = None,
                  stage: str = "evaluate", progress: bool = True) -> dict[str, dict[str, float]]:
    """Roll out each (method, task) -> adapter (None: the base) from the first `init_states`
    official init states with `cfg`'s episode settings -> {method: {task: success rate}}, over
    the episodes that did not crash; more crashes than `cfg.max_error_fraction` is an error
    naming `where`."""
    from dataclasses import asdict

    from wizard_core.sim.config import SimConfig

    sim_d = asdict(sim_cfg or SimConfig())
    jobs = [EpisodeJob(m, t, k, None if ad is None else str(ad), str(backbone_dir), asdict(cfg), sim_d, None)
            for (m, t), ad in sorted(adapters.items(), key=lambda kv: (kv[0][1], kv[0][0]))
            for k in range(init_states)]
    rows = []
    for r in run_jobs(_episode_job, jobs, cfg.workers, pool=pool, stage=stage,
                      describe=lambda j: f"{j.method} {j.task_id} #{j.init_state:02d}"):
        rows.append(r)
        if progress:
            print(f"{stage}: {r['method']:<14} {r['task']} #{r['init_state']:02d}: "
                  f"{'success' if r['success'] else 'fail'} ({r['steps']} steps) {r['failure'][:60]}", flush=True)
    check_errors(rows, cfg.max_error_fraction, where)
    out: dict[str, dict[str, float]] = {}
    for m, t in adapters:
        ok = [r["success"] for r in rows if r["method"] == m and r["task"] == t and not is_error(r)]
        if ok:
            out.setdefault(m, {})[t] = sum(ok) / len(ok)
    return out


def check_errors(rows: list[dict], max_fraction: float, where: Path) -> None:
    """Raise EvaluationError when more than `max_fraction` of the episodes errored."""
    errs = [r for r in rows if is_error(r)]
    if rows and len(errs) / len(rows) > max_fraction:
        by = dict(Counter(r["method"] for r in errs))
        first = "; ".join(f"{r['method']} {r['task']} #{r['init_state']:02d}: {r['failure'][:160]}" for r in errs[:3])
        raise EvaluationError(f"{len(errs)} of {len(rows)} episodes errored (more than evaluate.max_error_fraction "
                              f"{max_fraction:g}) by method {by}; the table in {where} would be meaningless. "
                              f"First: {first}")


def heldout_tasks_with_demos(fold: str, demos_root: Path) -> list[str]:
    """The fold's held-out tasks that have demos (evidence + held-out episodes), in suite order."""
    from wizard_core.data.splits import read_splits
    from wizard_core.libero.tasks import suite_tasks

    tasks = []
    for suite in heldout_suites(fold):
        d = demos_root / suite
        have = set(read_splits(d)["tasks"]) if (d / "splits.json").is_file() else set()
        tasks += [t.task_id for t in suite_tasks(suite) if t.task_id in have and is_heldout(fold, t.task_id)]
    if not tasks:
        raise ValueError(f"no held-out task of fold {fold} has demos to evaluate with (under {demos_root})")
    return tasks


def offline_errors(fold: str, methods: list[str], task_ids: list[str], roots: dict[str, Path], backbone_dir: Path) -> dict:
    from wizard_core.backbone import load_backbone
    from wizard_core.data.splits import read_splits
    from wizard_core.experts import offline_action_error
    from wizard_core.lora import load_merged

    bb = load_backbone(backbone_dir)
    pre, post = bb.make_processors()
    out: dict = {m: {} for m in methods}
    for t in task_ids:
        demos = roots["demos"] / t.split("/")[0]
        if not (demos / "splits.json").is_file() or t not in read_splits(demos)["tasks"]:
            continue
        paths = adapter_paths(fold, t, roots)
        for m in methods:
            ad = paths.get(m)
            if ad is not None and not (ad / "adapter_model.safetensors").is_file():
                continue
            policy = bb.policy if ad is None else load_merged(bb.policy, ad)
            out[m][t] = offline_action_error(policy, pre, post, demos, t)["action_error"]
    return out


def summarize(rows: list[dict], offline: dict, methods: list[str], task_ids: list[str],
              max_steps: int | None = None) -> dict:
    """Per method: episodes, errors, success and action error by task and on average;
    `max_steps` is recorded when episodes were cut short of the suites' official horizons."""
    metrics = {}
    for m in methods:
        succ, sub_a, sub_b = {}, {}, {}
        for t in task_ids:
            rs = [r for r in rows if r["method"] == m and r["task"] == t and not is_error(r)]
            if rs:
                succ[t] = sum(r["success"] for r in rs) / len(rs)
                if rs[0]["subgoal_a"] is not None:
                    sub_a[t] = sum(bool(r["subgoal_a"]) for r in rs) / len(rs)
                if rs[0]["subgoal_b"] is not None:
                    sub_b[t] = sum(bool(r["subgoal_b"]) for r in rs) / len(rs)
        err = offline.get(m, {})
        mine = [r for r in rows if r["method"] == m]
        metrics[m] = {
            "episodes": len(mine), "errors": sum(is_error(r) for r in mine),
            "success": {**succ, "avg": sum(succ.values()) / len(succ) if succ else None},
            "action_error": {**err, "avg": sum(err.values()) / len(err) if err else None},
        }
        if max_steps is not None:
            metrics[m]["max_steps"] = max_steps
        if sub_a:
            metrics[m]["subgoal_a"] = {**sub_a, "avg": sum(sub_a.values()) / len(sub_a)}
        if sub_b:
            metrics[m]["subgoal_b"] = {**sub_b, "avg": sum(sub_b.values()) / len(sub_b)}
    return metrics


def run_evaluate(fold: str, cfg: EvalConfig, artifacts: Path, out_dir: Path, sim_cfg=None,
                 pool: WorkersConfig | None = None) -> dict:
    """The evaluate stage: every method on the fold's held-out tasks (`evaluate_fold`), then the
    oracle ladder, whose held-out rows reuse that offline pass (plus the round trip) and which
    adds a seeded sample of training tasks. Writes out_dir/{metrics,offline,ladder}.json."""
    from wizard_core.evaluate.ladder import run_ladder
    from wizard_core.io.atomic import atomic_write_text

    roots = {k: artifacts / k for k in ("experts", "baselines", "generated", "demos")}
    metrics = evaluate_fold(fold, cfg, roots, artifacts / "backbone", out_dir, sim_cfg=sim_cfg, pool=pool)
    lad = run_ladder(fold, roots, artifacts / "backbone", artifacts / "metanet" / fold, artifacts / "metadataset",
                     train_tasks=cfg.ladder_train_tasks, seed=cfg.seed,
                     reuse={"errors": {"heldout": json.loads((out_dir / "offline.json").read_text())}},
                     reuse_wizard=True)
    atomic_write_text(out_dir / "ladder.json", json.dumps(lad, indent=1))
    return metrics
