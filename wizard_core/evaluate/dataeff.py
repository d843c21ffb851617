"""Data efficiency (the paper's data-efficiency figure, `make data-efficiency FOLD=...`): the
meta-network trained on a seeded fraction of the fold's training tasks, scored on the fold's
held-out tasks by the offline action error of its adapters and by their closed-loop success
(`init_states` official init states a task, the evaluate section's episode settings), beside the
mean adapter of the same tasks (what averaging them buys without a network) and the base and
expert, rolled out alike.

A subset takes round(fraction x N) of the N training tasks with an expert (at least 2), dealt
suite by suite so every suite keeps its share; fraction 1 is the full fold (one subset, whatever
the seeds). Each subset's meta-network is trained with the params file's metanet / loss /
train_meta / evidence sections. Output: dataeff.json (resumable: a finished subset is kept),
dataeff.{md,csv,tex} and dataeff.png (error and success against the fraction).
"""

from __future__ import annotations

import csv
import io
import json
import random
import tempfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path


@dataclass
class DataEfficiencyConfig:
    """The `data_efficiency` section: the fractions of the fold's training tasks and the seeds of
    their subsets."""

    fractions: list[float] = field(default_factory=lambda: [0.25, 0.5, 0.75, 1.0])
    seeds: list[int] = field(default_factory=lambda: [0, 1])
    init_states: int = 2  # official init states a held-out task is rolled out from, per adapter; 0: offline only

    def __post_init__(self):
        bad = [f for f in self.fractions if not 0 < f <= 1]
        if bad or not self.fractions:
            raise ValueError(f"data_efficiency.fractions must be non-empty, each in (0, 1], got {self.fractions}")
        if not self.seeds:
            raise ValueError("data_efficiency.seeds must name at least one seed")
        if not 0 <= self.init_states <= 50:
            raise ValueError(f"data_efficiency.init_states must be in [0, 50], got {self.init_states}")


def task_subset(tasks: list[str], fraction: float, seed: int) -> list[str]:
    """round(fraction x N) tasks (at least 2), suite by suite: each suite's share rounded, the
    remainder from the suites with the largest leftovers; seeded per suite."""
    n = max(2, round(fraction * len(tasks)))
    if n >= len(tasks):
        return sorted(tasks)
    suites = sorted({t.split("/")[0] for t in tasks})
    by = {s: sorted(t for t in tasks if t.split("/")[0] == s) for s in suites}
    exact = {s: n * len(by[s]) / len(tasks) for s in suites}
    take = {s: int(exact[s]) for s in suites}
    for s in sorted(suites, key=lambda s: (take[s] - exact[s], s))[: n - sum(take.values())]:
        take[s] += 1
    out = []
    for s in suites:
        ts = list(by[s])
        random.Random(f"dataeff:{seed}:{s}").shuffle(ts)
        out += ts[: take[s]]
    return sorted(out)


def run_data_efficiency(fold: str, artifacts: Path, params: Path, out: Path, cfg: DataEfficiencyConfig,
                        progress: bool = True, evaluate=None, sim_cfg=None, pool=None) -> dict:
    """`artifacts`: a built pipeline (backbone, demos, experts, metadataset) -> the dataeff.json
    record. `evaluate` (an EvalConfig; default: its defaults), `sim_cfg` and `pool`: how the
    rollouts run when `cfg.init_states` > 0."""
    import torch

    from wizard_core.backbone import load_backbone
    from wizard_core.evaluate.baselines import average_adapters
    from wizard_core.evaluate.crossval import load_recipe
    from wizard_core.evaluate.protocol import EPISODE_FIELDS, EvalConfig
    from wizard_core.evaluate.stage import success_rates
    from wizard_core.experts import offline_action_error
    from wizard_core.io.atomic import atomic_write_text
    from wizard_core.io.folds import is_heldout
    from wizard_core.lora import load_merged
    from wizard_core.metadataset.loader import EvidenceConfig, MetaDataset
    from wizard_core.metanet.generate import AdapterTemplate, adapter_settings, generate_state
    from wizard_core.metanet.loss import ScaleStats
    from wizard_core.metanet.train import fit_metanet
    from wizard_core.sim.config import SimConfig

    md = MetaDataset(artifacts / "metadataset")
    experts = artifacts / "experts"
    has_expert = lambda t: (experts / t / "adapter" / "adapter_model.safetensors").is_file()  # noqa: E731
    rows = [r for r in md.rows(fold, "train") if has_expert(r["task_id"])]
    tasks = sorted({r["task_id"] for r in rows})
    held = sorted({r["task_id"] for r in md.rows(fold, "heldout") if has_expert(r["task_id"])})
    assert not any(is_heldout(fold, t) for t in tasks) and all(is_heldout(fold, t) for t in held)
    if len(tasks) < 2 or not held:
        raise ValueError(f"data efficiency, fold {fold}: needs 2 training tasks and a held-out task with experts "
                         f"under {experts}, found {len(tasks)} and {len(held)}")
    recipe = load_recipe(params)
    shrink = recipe["metanet"].shrink
    if shrink != "none":  # an inner fold would take its own share of each subset's few tasks
        recipe["metanet"] = replace(recipe["metanet"], shrink="none")
        if progress:
            print(f"data efficiency: {params} sets metanet.shrink: {shrink}; each subset's network is scored "
                  "unshrunk (shrink: none)", flush=True)
    subsets = {}
    for f in sorted(cfg.fractions):
        for s in ([0] if f == 1 else cfg.seeds):
            subsets[f"{f:g}:{s}"] = {"fraction": f, "seed": s, "tasks": task_subset(tasks, f, s)}
    out.mkdir(parents=True, exist_ok=True)
    rec_path = out / "dataeff.json"
    rec = json.loads(rec_path.read_text()) if rec_path.is_file() else {}
    recipe_dict = {k: asdict(v) for k, v in recipe.items()}
    evaluate = evaluate or EvalConfig()
    episodes = {"init_states": cfg.init_states, **{k: getattr(evaluate, k) for k in EPISODE_FIELDS},
                "sim": asdict(sim_cfg or SimConfig())}
    if rec and ((rec.get("fold"), rec.get("recipe"), rec.get("heldout_tasks"), rec.get("rollouts"))
                != (fold, recipe_dict, held, episodes)):
        raise ValueError(f"{rec_path} was made with another fold, recipe, upstream or rollout settings; "
                         "use another --out")
    rec = rec or {"fold": fold, "recipe": recipe_dict, "train_tasks": tasks, "heldout_tasks": held, "subsets": {},
                  "shrink_left_out": None if shrink == "none" else shrink, "rollouts": episodes}
    bb = load_backbone(artifacts / "backbone")
    pre, post = bb.make_processors()
    template = AdapterTemplate(bb.policy, adapter_settings(md))
    crit = md.criterion(fold)
    stats = ScaleStats(crit["scale_mean"], crit["scale_std"])

    def score(adapter: Path | None, task: str) -> float:
        policy = bb.policy if adapter is None else load_merged(bb.policy, adapter)
        return offline_action_error(policy, pre, post, artifacts / "demos" / task.split("/")[0], task)["action_error"]

    def succeed(adapters: dict) -> dict | None:
        if not cfg.init_states:
            return None
        return success_rates(adapters, cfg.init_states, evaluate, artifacts / "backbone", rec_path, sim_cfg, pool,
                             stage="data_efficiency", progress=progress)

    if "reference" not in rec:
        rec["reference"] = {t: {"base": score(None, t), "expert": score(experts / t / "adapter", t)} for t in held}
        rec["reference_success"] = succeed({**{("base", t): None for t in held},
                                            **{("expert", t): experts / t / "adapter" for t in held}})
        atomic_write_text(rec_path, json.dumps(rec, indent=1))
    ev0 = EvidenceConfig(noise=0.0)
    embed_dim = md.task_embedding(tasks[0], ev0).shape[-1]
    with tempfile.TemporaryDirectory(prefix="wizard-dataeff-") as tmp:
        tmp = Path(tmp)
        for key, sub in subsets.items():
            if key in rec["subsets"]:
                continue
            train_rows = [r for r in rows if r["task_id"] in sub["tasks"]]
            net_cfg = recipe["metanet"].resolved(embed_dim=embed_dim, tokens=md.plan.total_tokens,
                                                 height=md.plan.rank, width=md.plan.width)
            torch.manual_seed(recipe["train"].seed)
            net, target, res = fit_metanet(md, train_rows, net_cfg, recipe["loss"],
                                           replace(recipe["train"], checkpoint_every=0), recipe["evidence"],
                                           tmp / key, f"data efficiency {key} ({len(sub['tasks'])} tasks)",
                                           {"data_efficiency": key, "tasks": sub["tasks"]}, stats, crit,
                                           (bb, artifacts / "demos") if recipe["loss"].functional else None, progress)
            mean = average_adapters([experts / t / "adapter" for t in sub["tasks"]], tmp / key / "mean",
                                    {"generator": "mean-adapter", "tasks": sub["tasks"]})
            ev = replace(recipe["evidence"], noise=0.0)
            errors = {"wizard": {}, "mean-adapter": {}}
            adapters = {}
            for t in held:
                z = md.task_embedding(t, ev, pool_tasks=sub["tasks"])
                adapters["wizard", t] = template.write(generate_state(net, target, md.plan, z), tmp / key / t)
                adapters["mean-adapter", t] = mean
                errors["wizard"][t] = score(adapters["wizard", t], t)
                errors["mean-adapter"][t] = score(mean, t)
            rec["subsets"][key] = {**sub, "errors": errors, "success": succeed(adapters),
                                   "train_seconds": res.seconds}
            atomic_write_text(rec_path, json.dumps(rec, indent=1))
            if progress:
                m = {k: sum(v.values()) / len(v) for k, v in errors.items()}
                sr = rec["subsets"][key]["success"]
                won = "" if sr is None else (f"; success wizard {_pct(_avg(sr.get('wizard', {}).values()))}, "
                                            f"mean adapter {_pct(_avg(sr.get('mean-adapter', {}).values()))}")
                print(f"data efficiency {fold} {key}: {len(sub['tasks'])} tasks, wizard {m['wizard']:.4f}, "
                      f"mean adapter {m['mean-adapter']:.4f}{won}", flush=True)
    rec["summary"] = summarize(rec)
    atomic_write_text(rec_path, json.dumps(rec, indent=1))
    return rec


def _avg(xs) -> float | None:
    xs = list(xs)
    return sum(xs) / len(xs) if xs else None


def summarize(rec: dict) -> dict:
    """Per fraction and row: mean error over the held-out tasks, its gain of means, the mean
    per-task gain over the tasks whose expert beats the base, and the mean success rate over the
    tasks rolled out (None when none were), each averaged over the seeds."""
    ref = rec["reference"]
    held = rec["heldout_tasks"]
    gain_tasks = [t for t in held if ref[t]["base"] > ref[t]["expert"]]
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    base, expert = mean([ref[t]["base"] for t in held]), mean([ref[t]["expert"] for t in held])
    ref_sr = rec.get("reference_success") or {}
    out = {"base": base, "expert": expert, "gain_tasks": gain_tasks, "fractions": {},
           "base_success": _avg(ref_sr.get("base", {}).values()),
           "expert_success": _avg(ref_sr.get("expert", {}).values())}
    for f in sorted({s["fraction"] for s in rec["subsets"].values()}):
        subs = [s for s in rec["subsets"].values() if s["fraction"] == f]
        row = {"tasks": len(subs[0]["tasks"]), "subsets": len(subs)}
        for name in ("wizard", "mean-adapter"):
            err = mean([mean([s["errors"][name][t] for t in held]) for s in subs])
            per = mean([mean([(ref[t]["base"] - s["errors"][name][t]) / (ref[t]["base"] - ref[t]["expert"])
                              for t in gain_tasks]) for s in subs]) if gain_tasks else None
            srs = [_avg(s["success"].get(name, {}).values()) for s in subs if s.get("success")]
            row[name] = {"error": err, "gain_of_means": (base - err) / (base - expert) if base > expert else None,
                         "gain": per, "success": _avg(x for x in srs if x is not None)}
        out["fractions"][f"{f:g}"] = row
    return out


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def render(rec: dict) -> tuple[str, str]:
    s = rec["summary"]
    ro = rec.get("rollouts") or {}
    rolled = (f" Success: {ro['init_states']} official init state(s) a task, each chunk's flow start "
              f"{ro['sample']} (base {_pct(s['base_success'])}, expert {_pct(s['expert_success'])})."
              if ro.get("init_states") else " No rollouts (data_efficiency.init_states: 0).")
    lines = [f"# Data efficiency, fold `{rec['fold']}`", "",
             f"The meta-network trained on a seeded, suite-stratified fraction of the fold's {len(rec['train_tasks'])} "
             f"training tasks; offline action error on the {len(rec['heldout_tasks'])} held-out tasks (base "
             f"{s['base']:.3f}, expert {s['expert']:.3f}), averaged over the subsets' seeds. gain = (base - x) / "
             "(base - expert): the mean over tasks whose expert beats the base [the gain of the mean errors]."
             + rolled
             + (f" The params set metanet.shrink: {rec['shrink_left_out']}; every network here is scored unshrunk."
                if rec.get("shrink_left_out") else ""), "",
             "| fraction | tasks | subsets | WIZARD error | WIZARD gain | WIZARD success | mean-adapter error "
             "| mean-adapter gain | mean-adapter success |",
             "|---|---|---|---|---|---|---|---|---|"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["fraction", "tasks", "subsets", "wizard_error", "wizard_gain", "wizard_gain_of_means", "wizard_success",
                "mean_adapter_error", "mean_adapter_gain", "mean_adapter_gain_of_means", "mean_adapter_success"])
    for f, r in s["fractions"].items():
        wz, ma = r["wizard"], r["mean-adapter"]
        lines.append(f"| {f} | {r['tasks']} | {r['subsets']} | {wz['error']:.3f} | {_pct(wz['gain'])} "
                     f"[{_pct(wz['gain_of_means'])}] | {_pct(wz.get('success'))} | {ma['error']:.3f} | "
                     f"{_pct(ma['gain'])} [{_pct(ma['gain_of_means'])}] | {_pct(ma.get('success'))} |")
        w.writerow([f, r["tasks"], r["subsets"], wz["error"], wz["gain"], wz["gain_of_means"], wz.get("success"),
                    ma["error"], ma["gain"], ma["gain_of_means"], ma.get("success")])
    return "\n".join(lines) + "\n", buf.getvalue()


def plot(rec: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wizard_core.evaluate.plots import save_figure

    s = rec["summary"]
    fr = [float(f) for f in s["fractions"]]
    rolled = s.get("base_success") is not None
    fig, axes = plt.subplots(1, 2 if rolled else 1, figsize=(8.5 if rolled else 4.5, 3.2), squeeze=False)
    panels = [("error", "offline action error (held out)", s["base"], s["expert"])]
    if rolled:
        panels.append(("success", "success rate (held out)", s["base_success"], s["expert_success"]))
    for ax, (key, label, base, expert) in zip(axes[0], panels, strict=True):
        for name, style in (("wizard", "-o"), ("mean-adapter", "--s")):
            ys = [s["fractions"][f][name].get(key) for f in s["fractions"]]
            ax.plot(fr, [float("nan") if y is None else y for y in ys], style, label=name)
        ax.axhline(base, color="grey", lw=0.8, ls=":", label="base")
        ax.axhline(expert, color="black", lw=0.8, ls=":", label="expert")
        ax.set_xlabel("fraction of the training tasks")
        ax.set_ylabel(label)
        if key == "success":
            ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=7)
    fig.suptitle(f"Data efficiency, fold {rec['fold']}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def render_tex(rec: dict) -> str:
    """One row per fraction as a LaTeX tabular; gains as in the markdown."""
    from wizard_core.evaluate.tables import tex_tabular

    rows = [[f, str(r["tasks"]), str(r["subsets"]), f"{r['wizard']['error']:.3f}", _pct(r["wizard"]["gain"]),
             _pct(r["wizard"].get("success")), f"{r['mean-adapter']['error']:.3f}", _pct(r["mean-adapter"]["gain"]),
             _pct(r["mean-adapter"].get("success"))]
            for f, r in rec["summary"]["fractions"].items()]
    return tex_tabular(["Fraction", "Tasks", "Subsets", "WIZARD error", "WIZARD gain", "WIZARD success",
                        "Mean-adapter error", "Mean-adapter gain", "Mean-adapter success"], rows)


def write_outputs(rec: dict, out: Path) -> str:
    """dataeff.{md,csv,tex} and dataeff.png beside dataeff.json -> the markdown."""
    from wizard_core.io.atomic import atomic_write_text

    md, csv_text = render(rec)
    atomic_write_text(out / "dataeff.md", md)
    atomic_write_text(out / "dataeff.csv", csv_text)
    atomic_write_text(out / "dataeff.tex", render_tex(rec))
    plot(rec, out / "dataeff.png")
    return md
