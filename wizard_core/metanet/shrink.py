"""How far to trust the meta-network on a new task, chosen on the training tasks alone
(`metanet.shrink: inner`).

A generated grid g is pulled toward the fold's mean training adapter m: m + lam * (g - m), lam 0
being the mean adapter and 1 the network's own output. lam is chosen on an inner fold of the
outer fold's training tasks that asks the same kind of generalisation:

  suite fold (spatial, object, goal, 10)  one training suite, drawn with a seed, is left out whole
  `tasks` fold                            one task of every training suite is left out

A meta-network with the same recipe and budget is trained on the rest, and each lam of
`metanet.shrink_grid` is scored by the offline action error of its adapters on the training
episodes of at most `metanet.shrink_tasks` left-out tasks, beside the base policy. The lam of
least mean error is kept (ties: the smaller); where even that lam does not beat the base, the
gate closes (`adapt` false) and the meta-network generates no-op adapters, the base policy. The
outer fold's held-out tasks are never read: the inner tasks are training tasks of the fold.
"""

from __future__ import annotations

import random
import shutil
from dataclasses import replace
from pathlib import Path

from wizard_core.io.folds import is_heldout, trains_beside


def inner_split(fold: str, train_tasks: list[str], n: int, seed: int = 0) -> tuple[list[str], list[str]]:
    """-> (tasks left out of the inner meta-training, the ones scored: at most `n` of them)."""
    suites = sorted({t.split("/")[0] for t in train_tasks})
    rng = random.Random(f"shrink:{fold}:{seed}")
    by_suite = {s: sorted(t for t in train_tasks if t.split("/")[0] == s) for s in suites}
    if fold == "tasks":
        left_out = sorted(rng.choice(by_suite[s]) for s in suites)
        scored = sorted(rng.sample(left_out, min(n, len(left_out))))
    else:
        if len(suites) < 2:
            raise ValueError(f"metanet.shrink: inner needs two training suites in fold {fold}, got {suites}")
        left_out = by_suite[rng.choice(suites)]
        scored = sorted(rng.sample(left_out, min(n, len(left_out))))
    if len(left_out) == len(train_tasks):
        raise ValueError(f"metanet.shrink: inner would leave no training task in fold {fold} ({train_tasks})")
    assert not any(is_heldout(fold, t) for t in left_out)
    return left_out, scored


def choose_shrink(md, fold: str, rows: list[dict], cfg, loss_cfg, train_cfg, ev, stats, crit,
                  policy_data: tuple | None, work_dir: Path, progress: bool = True) -> dict:
    """Train the inner meta-network in `work_dir` (resumable; removed once chosen) and score the
    grid; -> the record kept in metrics.json (`lambda` the choice)."""
    from wizard_core.experts import offline_action_error
    from wizard_core.lora import load_merged
    from wizard_core.metadataset.loader import EvidenceConfig
    from wizard_core.metanet.generate import AdapterTemplate, adapter_settings, generate_state
    from wizard_core.metanet.targets import Shrunk
    from wizard_core.metanet.train import fit_metanet, mean_training_grid

    if policy_data is None:
        raise ValueError("metanet.shrink: inner needs the backbone and the demos (policy_data) to score adapters")
    bb, demos_root = policy_data
    train_tasks = sorted({r["task_id"] for r in rows})
    left_out, scored = inner_split(fold, train_tasks, cfg.shrink_tasks, train_cfg.seed)
    inner_rows = [r for r in rows if trains_beside(fold, r["task_id"], left_out)]
    inner_tasks = sorted({r["task_id"] for r in inner_rows})
    net, target, result = fit_metanet(md, inner_rows, replace(cfg, shrink="none"), loss_cfg, train_cfg, ev, work_dir,
                                      f"train_meta[{fold}] inner", {"fold": fold, "inner": left_out}, stats, crit,
                                      policy_data, progress)
    mean = mean_training_grid(md, inner_rows)
    pre, post = bb.make_processors()
    template = AdapterTemplate(bb.policy, adapter_settings(md))
    ev0 = EvidenceConfig(slice=ev.slice, averaging=ev.averaging, support=ev.support, noise=0.0)
    keys = [f"{lam:g}" for lam in cfg.shrink_grid]
    errors: dict[str, dict[str, float]] = {"base": {}, **{k: {} for k in keys}}

    def score(policy, task: str, row: str) -> None:
        root = Path(demos_root) / task.split("/")[0]
        errors[row][task] = e = offline_action_error(policy, pre, post, root, task, split="train")["action_error"]
        if progress:
            print(f"shrink {fold} {task} {row:<5} {e:.4f}", flush=True)

    for task in scored:
        score(bb.policy, task, "base")
        z = md.task_embedding(task, ev0, pool_tasks=inner_tasks)
        for lam, key in zip(cfg.shrink_grid, keys, strict=True):
            path = template.write(generate_state(net, Shrunk(target, mean, lam), md.plan, z),
                                  work_dir / "adapters" / task / key)
            score(load_merged(bb.policy, path), task, key)
    mean_error = {k: sum(v.values()) / len(v) for k, v in errors.items()}
    best, best_key = min(zip(cfg.shrink_grid, keys, strict=True), key=lambda p: (mean_error[p[1]], p[0]))
    shutil.rmtree(work_dir, ignore_errors=True)
    return {"lambda": float(best), "adapt": mean_error[best_key] < mean_error["base"], "grid": list(cfg.shrink_grid),
            "left_out": left_out, "scored": scored,
            "inner_train_tasks": len(inner_tasks), "mean_error": mean_error, "errors": errors,
            "inner_train_seconds": result.seconds}
