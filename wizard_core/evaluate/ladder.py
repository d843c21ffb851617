"""The oracle ladder: offline action error (held-out demo episodes) of every reference between
the base and the expert, on the fold's held-out tasks and on a seeded sample of its training
tasks, so that a metric is trusted only once it tells them apart.

  base                the frozen policy
  expert              the task's own LoRA expert
  expert-round-trip   the expert's tokens normalised, rescaled with their true scales,
                      detokenized, written by the generate path, loaded with plain PEFT
  wizard              the meta-network's adapter from the task's evidence (on training tasks:
                      its reconstruction of tasks it was trained on)
  mean-adapter        the element-wise mean of the fold's training experts
  nearest-neighbour   the training expert whose evidence embedding is closest (held out only)
  mt-vla              one LoRA on every training task together (held out only)
  suite-mean          the mean of the training experts of the task's own suite (held out, where the
                      suite has training tasks: the `tasks` fold): what knowing the suite alone buys
  wizard-unshrunk     with `metanet.shrink`, the network's own output (lam = 1, gate open)
                      beside the shrunk `wizard` row (both splits; absent when both are 1)
  kernel-mean         with `metanet.anchor: kernel`, the anchor alone: the evidence-weighted mean
                      of the training experts that the network corrects (both splits)

gain = (base - x) / (base - expert), averaged over the tasks whose expert beats the base (where
it does not, the ratio's sign flips and a row worse than the base would count as a gain: those
tasks are named in `no_gain_tasks` and left out of the mean); `gain_of_means` uses the averaged
errors of all tasks instead. Output: ladder.json (per-task errors, summaries, and the meta-network's
weight-space figures from its metrics.json); `render` gives the markdown and CSV.
"""

from __future__ import annotations

import csv
import io
import json
import random
import tempfile
from pathlib import Path

from wizard_core.io.folds import EVAL_SUITES

ROWS = ("base", "expert", "expert-round-trip", "wizard", "mean-adapter", "suite-mean", "nearest-neighbour", "mt-vla")
TRAIN_ROWS = ("base", "expert", "expert-round-trip", "wizard", "mean-adapter")
UNSHRUNK, KERNEL = "wizard-unshrunk", "kernel-mean"


def with_rows(rows: tuple[str, ...], extra: tuple[str, ...]) -> tuple[str, ...]:
    """`rows` with `extra` right after `wizard`."""
    i = rows.index("wizard") + 1
    return (*rows[:i], *extra, *rows[i:])


def _round_trip(plan, template, expert_adapter: Path, out: Path) -> Path:
    from safetensors.torch import load_file

    from wizard_core.tokenize import denormalize, detokenize, normalize, tokenize

    ts = tokenize(plan, load_file(str(expert_adapter / "adapter_model.safetensors")), source=str(expert_adapter))
    back = denormalize(normalize(ts.tokens, ts.scales, ts.mask), ts.scales, ts.mask)
    return template.write(detokenize(plan, back), out, {"generator": "expert round trip"})


def evidence_spread(bb, demos_root: Path, tasks: list[str], md, info: dict) -> dict:
    """How well the evidence embedding tells tasks apart: each task's training episodes are
    embedded as the embed stage embeds evidence (the stage keeps one evidence episode per task,
    too few for a spread), sliced as the meta-network reads them. Within-task: mean pairwise
    distance of a task's episodes; between-task: mean distance between task means."""
    import itertools

    import torch

    from wizard_core.data.demos import DemoSet
    from wizard_core.data.splits import episodes_of, read_splits
    from wizard_core.embed.encoder import EmbedConfig, PrefixEncoder
    from wizard_core.embed.stage import embed_episodes
    from wizard_core.io.config import from_dict

    cfg = from_dict(EmbedConfig, info["embed"], where="metanet config.json:embed")
    enc = PrefixEncoder(bb)
    per_task = {}
    for task in tasks:
        root = demos_root / task.split("/")[0]
        ds, splits = DemoSet(root), read_splits(root)
        eps = [ds.episode(i) for i in episodes_of(splits, task, "train")]
        h, *_ = embed_episodes(enc, ds, eps, cfg)
        per_task[task] = md.slice_embedding(h, info["evidence"]["slice"]).flatten(1).double()  # (n, L*D)
    within = [float((a - b).norm()) for z in per_task.values() for a, b in itertools.combinations(z, 2)]
    means = torch.stack([z.mean(0) for z in per_task.values()])
    between = [float((a - b).norm()) for a, b in itertools.combinations(means, 2)]
    w = sum(within) / len(within) if within else None
    b = sum(between) / len(between) if between else None
    return {"tasks": len(per_task), "within_task_distance": w, "between_task_distance": b,
            "min_between_task_distance": min(between) if between else None,
            "ratio_between_within": b / w if w and b else None}


def sample_training_tasks(train_tasks: list[str], have: set[str], n: int, seed: int) -> list[str]:
    pool = sorted(t for t in train_tasks if t in have and t.split("/")[0] in EVAL_SUITES)  # not meta-training-only
    return sorted(random.Random(f"ladder:{seed}").sample(pool, min(n, len(pool))))


def run_ladder(fold: str, roots: dict[str, Path], backbone_dir: Path, metanet_dir: Path, md_root: Path,
               train_tasks: int = 6, seed: int = 0, progress: bool = True, reuse: dict | None = None,
               reuse_wizard: bool = False) -> dict:
    """`roots`: experts, baselines, demos folders. Adapters are generated afresh from the
    meta-network (as the generate stage does), so this runs on a cached upstream alone.
    `reuse`: an earlier ladder.json of the same fold and upstream, whose rows other than
    `wizard` are taken as they are (to compare meta-networks in a third of the time);
    `reuse_wizard` takes its `wizard` rows too (the evaluate stage's offline pass, which scored
    the generate stage's adapters of this same meta-network)."""
    from wizard_core.backbone import load_backbone
    from wizard_core.data.splits import read_splits
    from wizard_core.evaluate.baselines import average_adapters, suite_training_experts
    from wizard_core.evaluate.stage import adapter_paths, heldout_tasks_with_demos
    from wizard_core.experts import offline_action_error
    from wizard_core.lora import load_merged
    from wizard_core.metadataset.loader import EvidenceConfig, MetaDataset
    from wizard_core.metanet.generate import AdapterTemplate, adapter_settings, generate_state
    from wizard_core.metanet.targets import Shrunk
    from wizard_core.metanet.train import load_metanet
    from wizard_core.tokenize import detokenize

    bb = load_backbone(backbone_dir)
    pre, post = bb.make_processors()
    md = MetaDataset(md_root)
    net, target, info = load_metanet(metanet_dir, md.mask)
    template = AdapterTemplate(bb.policy, adapter_settings(md))
    ev = EvidenceConfig(**{**info["evidence"], "noise": 0.0})
    shrunk = isinstance(target, Shrunk) and (target.lam != 1.0 or target.gate != 1.0)
    inner = target.inner if isinstance(target, Shrunk) else target
    kernel = getattr(inner, "anchor", None) is not None
    extra = (UNSHRUNK,) * shrunk + (KERNEL,) * kernel
    held_rows, train_rows = with_rows(ROWS, extra), with_rows(TRAIN_ROWS, extra)

    def tasks_with_demos(suite: str) -> set[str]:
        d = roots["demos"] / suite
        return set(read_splits(d)["tasks"]) if (d / "splits.json").is_file() else set()

    held = heldout_tasks_with_demos(fold, roots["demos"])
    have_train = set().union(*(tasks_with_demos(s) for s in {t.split("/")[0] for t in info["train_tasks"]}))
    train = sample_training_tasks(info["train_tasks"], have_train, train_tasks, seed)
    errors: dict[str, dict[str, dict[str, float]]] = {"heldout": {r: {} for r in held_rows},
                                                      "train": {r: {} for r in train_rows}}
    with tempfile.TemporaryDirectory(prefix="wizard-ladder-") as tmp:
        tmp = Path(tmp)
        for split, tasks, rows in (("train", train, train_rows), ("heldout", held, held_rows)):
            for task in tasks:
                suite, nn_ = task.split("/")
                paths = adapter_paths(fold, task, roots)
                z = md.task_embedding(task, ev, pool_tasks=info["train_tasks"])
                paths["wizard"] = template.write(generate_state(net, target, md.plan, z), tmp / split / task / "wizard")
                if shrunk:
                    paths[UNSHRUNK] = template.write(generate_state(net, target.inner, md.plan, z),
                                                     tmp / split / task / UNSHRUNK)
                if kernel:
                    paths[KERNEL] = template.write(detokenize(md.plan, inner.base(z[None].float())[0]),
                                                   tmp / split / task / KERNEL, {"generator": KERNEL})
                paths["expert-round-trip"] = _round_trip(md.plan, template, paths["expert"], tmp / split / task / "rt")
                same_suite = suite_training_experts(fold, roots["experts"], suite)
                if split == "heldout" and same_suite:
                    paths["suite-mean"] = average_adapters(same_suite, tmp / split / task / "suite-mean",
                                                           {"generator": "suite-mean", "suite": suite})
                for row in rows:
                    old = ((reuse or {}).get("errors", {}).get(split, {}).get(row) or {}).get(task)
                    if old is not None and (row not in ("wizard", UNSHRUNK) or reuse_wizard):
                        errors[split][row][task] = old
                        continue
                    if row not in paths:  # e.g. suite-mean where the suite has no training task
                        continue
                    ad = paths[row]
                    if ad is not None and not (Path(ad) / "adapter_model.safetensors").is_file():
                        continue
                    policy = bb.policy if ad is None else load_merged(bb.policy, ad)
                    e = offline_action_error(policy, pre, post, roots["demos"] / suite, task)["action_error"]
                    errors[split][row][task] = e
                    if progress:
                        print(f"ladder {fold} {split:<7} {task} {row:<18} {e:.4f}", flush=True)
    spread = evidence_spread(bb, roots["demos"], train + held, md, info) if "embed" in info else None
    metrics_path = Path(metanet_dir) / "metrics.json"
    weight = json.loads(metrics_path.read_text()) if metrics_path.is_file() else {}
    return {"fold": fold, "train_tasks": train, "heldout_tasks": held, "errors": errors,
            "summary": {s: summarize(errors[s]) for s in errors},
            "weight_space": {s: (weight.get(s) or {}).get("summary") for s in ("train", "heldout")},
            "expert_spread": weight.get("expert_spread"), "embedding_separation": weight.get("embedding_separation"),
            "shrink": weight.get("shrink"),
            "evidence_spread": spread,
            "metanet": info.get("metanet"), "evidence": info.get("evidence")}


def summarize(errors: dict[str, dict[str, float]]) -> dict:
    """Mean error per row, mean per-task gain over the base toward the expert, gain of means."""
    base, expert = errors.get("base", {}), errors.get("expert", {})
    out = {}
    for row, per in errors.items():
        tasks = [t for t in per if t in base and t in expert]
        if not per:
            continue
        gains = [(base[t] - per[t]) / (base[t] - expert[t]) for t in tasks if base[t] > expert[t]]
        mb = sum(base[t] for t in tasks) / len(tasks) if tasks else None
        me = sum(expert[t] for t in tasks) / len(tasks) if tasks else None
        mx = sum(per[t] for t in tasks) / len(tasks) if tasks else None
        out[row] = {"error": sum(per.values()) / len(per), "tasks": len(per),
                    "gain": sum(gains) / len(gains) if gains else None,
                    "gain_of_means": (mb - mx) / (mb - me) if tasks and mb != me else None,
                    "no_gain_tasks": sorted(t for t in tasks if base[t] <= expert[t])}
    return out


def _f(v, pct: bool = False) -> str:
    if v is None:
        return "-"
    return f"{100 * v:.1f}%" if pct else f"{v:.3f}"


def render(lad: dict) -> tuple[str, str]:
    """-> (markdown, csv) of a ladder.json."""
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(["split", "row", "task", "action_error", "gain"])
    present = {r for split in lad["errors"].values() for r, per in split.items() if per}
    rows = with_rows(ROWS, tuple(r for r in (UNSHRUNK, KERNEL) if r in present))
    md = [f"# Oracle ladder, fold `{lad['fold']}`", "",
          "Offline action error on held-out demo episodes (lower is better); gain = (base - x) / "
          "(base - expert), the mean over the tasks whose expert beats the base (gain of the mean "
          "errors of all tasks in brackets).", "",
          "| split | tasks | " + " | ".join(rows) + " |", "|---|---|" + "---|" * len(rows)]
    notes: list[str] = []
    for split in ("train", "heldout"):
        summ = lad["summary"].get(split, {})
        n = max((v["tasks"] for v in summ.values()), default=0)
        cells = []
        for r in rows:
            s = summ.get(r)
            cells.append("-" if s is None else f"{_f(s['error'])} ({_f(s['gain'], True)} [{_f(s['gain_of_means'], True)}])")
        label = "training tasks (reconstruction)" if split == "train" else "held-out tasks"
        md.append(f"| {label} | {n} | " + " | ".join(cells) + " |")
        worse = (summ.get("expert") or {}).get("no_gain_tasks")
        if worse:
            notes.append(f"{label}: the expert does not beat the base on {', '.join(worse)}, left out of the mean gain.")
        for r, per in lad["errors"][split].items():
            base, expert = lad["errors"][split].get("base", {}), lad["errors"][split].get("expert", {})
            for t, e in sorted(per.items()):
                g = (base[t] - e) / (base[t] - expert[t]) if t in base and t in expert and base[t] > expert[t] else None
                w.writerow([split, r, t, f"{e:.6f}", "" if g is None else f"{g:.6f}"])
    if notes:
        md += [""] + notes
    sh = lad.get("shrink")
    if sh:
        inner = ", ".join(f"{k} {v:.3f}" for k, v in sh["mean_error"].items())
        md += ["", f"Shrinkage toward the mean adapter: lam = {sh['lambda']:g}, chosen on an inner fold of the "
               f"training tasks ({', '.join(sh['left_out'])} left out of {sh['inner_train_tasks'] + len(sh['left_out'])}; "
               f"mean action error on the training episodes of {', '.join(sh['scored'])}: {inner})."]
        if sh.get("adapt") is False:
            md += ["No lam beat the base policy on the inner fold, so the gate is closed: `wizard` generates "
                   "no-op adapters (the base policy) and `wizard-unshrunk` is the network's own output."]
    ws = lad.get("weight_space") or {}
    if any(ws.values()):
        md += ["", "## Weight space (generated against the experts' snapshots)", "",
               "dW = B A per module; the no-op reference keeps the expert's A with B = 0 (the base policy).", "",
               "| split | adapter | dW cosine | B cosine | norm ratio | token cosine |", "|---|---|---|---|---|---|"]
        for split in ("train", "heldout"):
            for ref, label in (("wizard", "wizard"), ("mean", "mean training adapter"), ("no_op", "no-op (A, B = 0)")):
                v = (ws.get(split) or {}).get(ref)
                if v:
                    md.append(f"| {split} | {label} | {_f(v['dw_cosine'])} | {_f(v['b_cosine'])} | "
                              f"{_f(v['norm_ratio'])} | {_f(v['token_cosine'])} |")
    sp, sep = lad.get("expert_spread") or {}, lad.get("embedding_separation") or {}
    if sp.get("train"):
        md += ["", f"Experts' spread (training tasks): mean pairwise dW cosine between tasks "
               f"{_f(sp['train']['between_tasks_dw_cosine'])}, within a task's snapshots "
               f"{_f(sp['train']['within_task_dw_cosine'])}."]
    es = lad.get("evidence_spread") or {}
    if es.get("within_task_distance") is not None:
        md += [f"Evidence embeddings of the ladder's {es['tasks']} tasks' training episodes: within-task distance "
               f"{_f(es['within_task_distance'])}, between task means {_f(es['between_task_distance'])} "
               f"(min {_f(es['min_between_task_distance'])}; ratio {_f(es['ratio_between_within'])})."]
    if sep:
        md += [f"Evidence embeddings: within-task distance {_f(sep.get('within_task_distance'))}, between tasks "
               f"{_f(sep.get('between_task_distance'))} (min {_f(sep.get('min_between_task_distance'))}), "
               f"training noise norm {_f(sep.get('noise_norm'))}; mean centred cosine {_f(sep.get('mean_centred_cosine'))}."]
    return "\n".join(md) + "\n", out.getvalue()
