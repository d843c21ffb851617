"""Warm start (the paper's warm-start figure, `wizard warmstart`): fine-tune each held-out task's
LoRA from the meta-network's generated adapter and from the standard init (the experts' own: seeded
A, B = 0, i.e. the base policy), with the same budget, schedule, data and seed, and follow the
offline action error on the task's held-out demo episodes as training goes.

Per task and init: the error at step 0 (the init itself) and every `every` steps, and the steps
each init needs to reach two marks: the task's expert's error (`expert`) and 90% of the expert's
gain over the base (`gain90`, error <= base - 0.9 (base - expert)). A mark not reached within the
budget counts as not reached (null), never as the budget. Both runs train on the task's training
episodes only; its held-out episodes are read only to score. Output: warmstart.json (resumable:
a finished task and init is kept), warmstart.{md,csv,tex} and warmstart.png (one learning curve per task).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

INITS = ("generated", "standard")


@dataclass
class WarmStartConfig:
    """The `warmstart` section. `steps`: the fine-tuning budget of both inits (null: each task's
    expert budget, as the experts section resolves it); `every`: score the offline action error every
    this many steps; `workers`: runs in parallel (1 thread each)."""

    steps: int | None = None
    every: int = 50
    workers: int = 2

    def __post_init__(self):
        if self.every < 1:
            raise ValueError(f"warmstart.every must be >= 1, got {self.every}")
        if self.steps is not None and self.steps < self.every:
            raise ValueError(f"warmstart.steps ({self.steps}) must be null or at least warmstart.every ({self.every})")
        if self.workers < 1:
            raise ValueError(f"warmstart.workers must be >= 1, got {self.workers}")


@dataclass
class WarmStartJob:
    task_id: str
    init: str  # "generated" | "standard"
    adapter: str | None  # the generated adapter folder (init "generated")
    params: str
    backbone_dir: str
    demos_root: str
    out_dir: str
    steps: int | None  # None: the expert's own resolved budget
    every: int


def marks(curve: list[dict], base: float, expert: float) -> dict:
    """The first step whose error reaches each mark (None where none does, and both None where the
    expert does not beat the base: there is no gain to reach)."""
    if not base > expert:
        return {"expert": None, "gain90": None}
    targets = {"expert": expert, "gain90": base - 0.9 * (base - expert)}
    return {name: next((c["step"] for c in curve if c["error"] <= t), None) for name, t in targets.items()}


def warm_start_run(job: WarmStartJob) -> dict:
    """One fine-tuning run with its learning curve (in a worker process: 1 thread)."""
    import os

    os.environ.setdefault("LP_NUM_THREADS", "1")
    import copy
    import shutil

    import torch

    torch.set_num_threads(1)
    from wizard_core.backbone import load_backbone
    from wizard_core.backbone.compile import compiled_forward
    from wizard_core.data.buffer import EpisodeBuffer
    from wizard_core.experts import PolicyTrainConfig, offline_action_error, training_sets
    from wizard_core.experts.train import _policy_loss
    from wizard_core.io.config import load_params, load_section
    from wizard_core.lora import attach_lora, load_adapter, lora_state_dict
    from wizard_core.params import lora_settings
    from wizard_core.train import train

    p = load_params(job.params)
    cfg = load_section(PolicyTrainConfig, "experts", p)
    bb = load_backbone(job.backbone_dir)
    demos = Path(job.demos_root)
    pc = bb.policy.config
    buf = EpisodeBuffer.from_demos(training_sets([demos], [job.task_id], "train", cfg.max_episodes_per_task),
                                   pc.image_resolution[0], pc.chunk_size)
    pre, post = bb.make_processors()
    tc = cfg.resolved(len(buf))
    if job.steps is not None:
        tc = replace(tc, steps=job.steps)
    tc = replace(tc, checkpoint_every=0, num_threads=1)
    torch.manual_seed(tc.seed)  # the experts' A0 (train_lora seeds the same way before attaching)
    pm = attach_lora(copy.deepcopy(bb.policy), lora_settings(p))
    revived = 0
    if job.init == "generated":
        a0 = {k: v.detach().clone() for k, v in lora_state_dict(pm).items() if ".lora_A." in k}
        del pm  # one copy of the policy at a time
        pm = load_adapter(copy.deepcopy(bb.policy), job.adapter, is_trainable=True)
        with torch.no_grad():  # a pair with A = 0 (and so B A = 0: e.g. the gate's no-op) gets no gradient:
            for name, prm in pm.named_parameters():  # give it the standard A0, B stays as generated
                key = _state_key(name)
                if key in a0 and not prm.any():
                    prm.copy_(a0[key])
                    revived += 1

    def error(model) -> float:
        state = torch.get_rng_state()  # scoring reseeds the global generator: keep training's stream
        try:
            return offline_action_error(model, pre, post, demos, job.task_id)["action_error"]
        finally:
            torch.set_rng_state(state)
            model.train()

    curve = [{"step": 0, "error": error(pm)}]

    def on_step(step: int, model, rec: dict) -> None:
        if step % job.every == 0 or step == tc.steps:
            curve.append({"step": step, "error": error(model), "loss": rec["loss"]})

    out = Path(job.out_dir)
    shutil.rmtree(out / ".train", ignore_errors=True)  # a curve is only whole from step 0: never resume
    with compiled_forward(pm, cfg.compile):
        res = train(pm, lambda s, r, w: buf.sample(s, tc.batch_size, tc.seed, r, w, cfg.image_shift), _policy_loss(pre),
                    tc, out / ".train", name=f"warmstart[{job.task_id} {job.init}]", on_step=on_step, progress=False,
                    fingerprint={"data": buf.digest(), "init": job.init, "adapter": job.adapter})
    return {"task_id": job.task_id, "init": job.init, "steps": tc.steps, "every": job.every, "curve": curve,
            "revived_pairs": revived, "seconds": res.seconds, "train": asdict(tc)}


def _state_key(param_name: str) -> str:
    """A PEFT parameter name as `lora_state_dict` keys it (without the adapter name)."""
    return param_name.replace(".default.", ".")


def run_warmstart(fold: str, artifacts: Path, generated: Path, params: Path, out: Path, steps: int | None = None,
                  every: int = 50, tasks: list[str] | None = None, workers: int = 2, progress: bool = True,
                  pool=None) -> dict:
    """Every held-out task of the fold with an expert and a generated adapter (or `tasks`), both inits;
    `pool`: the `workers` section (default: local processes)."""
    from wizard_core.io.atomic import atomic_write_text
    from wizard_core.io.folds import heldout_task_ids
    from wizard_core.io.workers import run_jobs

    WarmStartConfig(steps, every, workers)  # checks the values
    experts = artifacts / "experts"
    held = heldout_task_ids(fold)
    chosen = tasks or [t for t in held if (experts / t / "expert.json").is_file()]
    bad = [t for t in chosen if t not in held]
    if bad:
        raise ValueError(f"warmstart: {bad} are not held-out tasks of fold {fold} (warm start reads held-out tasks only)")
    missing = [str(generated / t / "adapter_config.json") for t in chosen
               if not (generated / t / "adapter_config.json").is_file()]
    if missing:
        raise FileNotFoundError(f"warmstart: no generated adapter {missing[:3]} (run the generate stage for fold {fold})")
    if not chosen:
        raise ValueError(f"warmstart: fold {fold} has no held-out task with an expert under {experts}")
    out.mkdir(parents=True, exist_ok=True)
    rec_path = out / "warmstart.json"
    rec = json.loads(rec_path.read_text()) if rec_path.is_file() else {}
    if rec and (rec.get("fold"), rec.get("steps_option"), rec.get("every")) != (fold, steps, every):
        raise ValueError(f"{rec_path} was made with another fold, steps or every; use another --out")
    rec = rec or {"fold": fold, "steps_option": steps, "every": every, "generated": str(generated), "runs": {}}
    for t in chosen:
        e = json.loads((experts / t / "expert.json").read_text())["heldout_action_error"]
        rec.setdefault("reference", {})[t] = {"base": e["base"], "expert": e["expert"]}
    jobs = [WarmStartJob(t, init, str(generated / t) if init == "generated" else None, str(params),
                         str(artifacts / "backbone"), str(artifacts / "demos" / t.split("/")[0]),
                         str(out / "runs" / t / init), steps, every)
            for t in chosen for init in INITS if init not in rec["runs"].get(t, {})]
    for r in run_jobs(warm_start_run, jobs, workers, describe=lambda j: f"warmstart {j.task_id} ({j.init})",
                      pool=pool, stage="warmstart"):
        ref = rec["reference"][r["task_id"]]
        r["marks"] = marks(r["curve"], ref["base"], ref["expert"])
        rec["runs"].setdefault(r["task_id"], {})[r["init"]] = r
        atomic_write_text(rec_path, json.dumps(rec, indent=1))
        if progress:
            print(f"warmstart {fold} {r['task_id']} {r['init']:<9} start {r['curve'][0]['error']:.4f} end "
                  f"{r['curve'][-1]['error']:.4f} marks {r['marks']} ({r['seconds']:.0f}s)", flush=True)
    for t, runs in rec["runs"].items():  # marks from the curves and references as they are now
        for r in runs.values():
            r["marks"] = marks(r["curve"], rec["reference"][t]["base"], rec["reference"][t]["expert"])
    rec["summary"] = summarize(rec)
    atomic_write_text(rec_path, json.dumps(rec, indent=1))
    return rec


def summarize(rec: dict) -> dict:
    """Per init, over the tasks both inits finished: mean error at each scored step, mean of the
    per-task area under the curve (mean error over the scored steps), and how often and how fast
    each mark is reached."""
    done = sorted(t for t, r in rec["runs"].items() if all(i in r for i in INITS))
    out = {"tasks": done, "no_gain_tasks": [t for t in done if not rec["reference"][t]["base"] > rec["reference"][t]["expert"]]}
    for init in INITS:
        runs = [rec["runs"][t][init] for t in done]
        steps = sorted({c["step"] for r in runs for c in r["curve"]})
        by_step = {s: [c["error"] for r in runs for c in r["curve"] if c["step"] == s] for s in steps}
        s = {"mean_error_by_step": {str(k): sum(v) / len(v) for k, v in by_step.items() if len(v) == len(runs)},
             "mean_auc": sum(sum(c["error"] for c in r["curve"]) / len(r["curve"]) for r in runs) / max(len(runs), 1),
             "mean_error_first_quarter": _mean([c["error"] for r in runs for c in r["curve"]
                                                if 0 < c["step"] <= r["steps"] / 4]),
             "mean_error_end": _mean([r["curve"][-1]["error"] for r in runs])}
        for m in ("expert", "gain90"):  # over the tasks whose expert beats the base
            hit = [r["marks"][m] for r in runs if r["task_id"] not in out["no_gain_tasks"] and r["marks"][m] is not None]
            s[f"reached_{m}"] = len(hit)
            s[f"median_steps_{m}"] = sorted(hit)[len(hit) // 2] if hit else None
        out[init] = s
    wins = sum(rec["runs"][t]["generated"]["curve"][-1]["error"] < rec["runs"][t]["standard"]["curve"][-1]["error"]
               for t in done)
    out["generated_better_at_end"] = wins
    return out


def _mean(xs: list[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def _fmt(x) -> str:
    return "-" if x is None else (f"{x:.3f}" if isinstance(x, float) else str(x))


def render(rec: dict) -> tuple[str, str]:
    """-> (markdown, csv): one row per task and init."""
    s = rec["summary"]
    lines = [f"# Warm start, fold `{rec['fold']}`", "",
             "Fine-tuning from the generated adapter against the standard init (same budget, schedule, data, seed); "
             "offline action error on the task's held-out demo episodes. Steps to reach the expert's error and 90% of "
             "its gain over the base (- : not reached within the budget).", "",
             "| task | init | base | expert | step 0 | end | steps to expert | steps to 90% gain | budget |",
             "|---|---|---|---|---|---|---|---|---|"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["task", "init", "base", "expert", "step0", "end", "steps_to_expert", "steps_to_gain90", "budget"])
    for t in s["tasks"]:
        ref = rec["reference"][t]
        for init in INITS:
            r = rec["runs"][t][init]
            row = [t, init, ref["base"], ref["expert"], r["curve"][0]["error"], r["curve"][-1]["error"],
                   r["marks"]["expert"], r["marks"]["gain90"], r["steps"]]
            lines.append("| " + " | ".join(_fmt(x) for x in row) + " |")
            w.writerow(row)
    lines += ["", "| init | mean error over the curve | first quarter of the budget | end | reached expert | median steps "
              "| reached 90% gain | median steps |", "|---|---|---|---|---|---|---|---|"]
    for init in INITS:
        v = s[init]
        n = len(s["tasks"]) - len(s["no_gain_tasks"])
        lines.append(f"| {init} | {v['mean_auc']:.3f} | {_fmt(v['mean_error_first_quarter'])} | {_fmt(v['mean_error_end'])} | "
                     f"{v['reached_expert']}/{n} | {_fmt(v['median_steps_expert'])} | "
                     f"{v['reached_gain90']}/{n} | {_fmt(v['median_steps_gain90'])} |")
    lines += ["", f"The generated init ends below the standard one on {s['generated_better_at_end']}/{len(s['tasks'])} tasks."]
    if s["no_gain_tasks"]:
        lines.append(f"No mark for {', '.join(s['no_gain_tasks'])}: its expert does not beat the base (left out of the "
                     "reached counts).")
    return "\n".join(lines) + "\n", buf.getvalue()


def render_tex(rec: dict) -> str:
    """The per-init summary as a LaTeX tabular."""
    from wizard_core.evaluate.tables import tex_tabular

    s = rec["summary"]
    n = len(s["tasks"]) - len(s["no_gain_tasks"])
    rows = [[init, _fmt(s[init]["mean_auc"]), _fmt(s[init]["mean_error_first_quarter"]), _fmt(s[init]["mean_error_end"]),
             f"{s[init]['reached_expert']}/{n}", _fmt(s[init]["median_steps_expert"]),
             f"{s[init]['reached_gain90']}/{n}", _fmt(s[init]["median_steps_gain90"])] for init in INITS]
    return tex_tabular(["Init", "Mean error", "First quarter", "End", "Reached expert", "Median steps",
                        "Reached 90% gain", "Median steps"], rows)


def write_outputs(rec: dict, out: Path) -> str:
    """warmstart.{md,csv,tex} and warmstart.png beside warmstart.json -> the markdown."""
    from wizard_core.io.atomic import atomic_write_text

    md, csv_text = render(rec)
    atomic_write_text(out / "warmstart.md", md)
    atomic_write_text(out / "warmstart.csv", csv_text)
    atomic_write_text(out / "warmstart.tex", render_tex(rec))
    plot(rec, out / "warmstart.png")
    return md


def plot(rec: dict, path: Path) -> None:
    """One panel per task: error against step for both inits, the base and expert as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wizard_core.evaluate.plots import save_figure

    tasks = rec["summary"]["tasks"]
    cols = min(4, max(1, len(tasks)))
    rows = (len(tasks) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    for ax, t in zip(axes.flat, tasks, strict=False):
        for init, style in zip(INITS, ("-o", "--s"), strict=True):
            c = rec["runs"][t][init]["curve"]
            ax.plot([p["step"] for p in c], [p["error"] for p in c], style, ms=3, label=init)
        ref = rec["reference"][t]
        ax.axhline(ref["base"], color="grey", lw=0.8, ls=":", label="base")
        ax.axhline(ref["expert"], color="black", lw=0.8, ls=":", label="expert")
        ax.set_title(t, fontsize=8)
        ax.set_xlabel("step", fontsize=7)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    axes.flat[0].set_ylabel("offline action error", fontsize=7)
    axes.flat[0].legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path)
