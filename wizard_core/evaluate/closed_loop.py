"""The closed-loop check: can a learnt expert succeed at embedded scale?

For a few tasks of one suite: record DART demonstrations (`action_noise`: the executed arm
actions are perturbed, the labels stay the scripted expert's, so the demos show the way back
to the nominal path), train each task's LoRA expert on them with the experts' recipe, then roll
the base policy and each expert out from the task's official init states through the evaluate
stage's own episode job (the same scene, settle steps, replanning and step limit). The base
policy's row is the reference: a table that cannot tell the expert from the base measures
nothing.

Reference rows between the two (what a generated adapter has to get right to succeed):
`expert-x<s>`, each expert's update scaled by s (B <- s*B, so dW <- s*dW; WIZARD's generated
updates measure about a fifth of the experts'), and `mean-of-others`, the element-wise mean of
the other tasks' experts (the mean-adapter baseline with this task left out).

Outputs (out_dir/): demos/ (the recorded LeRobotDataset), experts/<NN>/ (adapter + expert.json),
references/<method>/<NN>/adapter, episodes.jsonl, metrics.json; the report, `table.{md,csv}`,
goes to report_dir in the fold tables' layout (method, measure, T1..Tn, Avg; success in percent).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from wizard_core.io.atomic import atomic_write_text


@dataclass
class ClosedLoopConfig:
    suite: str = "libero_goal"
    tasks: list[int] = field(default_factory=lambda: [1, 7, 9])  # task indices in `suite`
    episodes_per_task: int = 50  # recorded demos per task (`heldout` of them kept out of training)
    heldout: int = 2  # per task: held-out demos (offline action error)
    action_noise: float = 0.1  # DART noise on the executed arm actions (std, action units)
    expert_steps: int | None = 9000  # the experts' step budget; null: the experts section's own
    init_states: int = 10  # official init states per task
    max_steps: int | None = None  # episode step limit; null: the suite's official horizon
    sample: str | None = "zero"  # each chunk's flow-matching start (evaluate.sample); null: the evaluate section's
    scales: list[float] = field(default_factory=lambda: [0.7, 0.5, 0.2])  # reference rows: each expert's dW times s
    mean_of_others: bool = True  # reference row: the element-wise mean of the other tasks' experts

    def __post_init__(self):
        from wizard_core.libero.tasks import check_suite

        check_suite(self.suite)
        if not self.tasks:
            raise ValueError("closed_loop.tasks must name at least one task index")
        if self.episodes_per_task <= self.heldout or self.heldout < 1:
            raise ValueError(f"closed_loop.episodes_per_task ({self.episodes_per_task}) must exceed heldout "
                             f"({self.heldout}), and heldout must be >= 1")
        if self.action_noise < 0:
            raise ValueError(f"closed_loop.action_noise must be >= 0, got {self.action_noise}")
        if self.expert_steps is not None and self.expert_steps < 1:
            raise ValueError(f"closed_loop.expert_steps must be >= 1 or null, got {self.expert_steps}")
        if self.init_states < 1:
            raise ValueError(f"closed_loop.init_states must be >= 1, got {self.init_states}")
        from wizard_core.evaluate.protocol import SAMPLES

        if self.sample is not None and self.sample not in SAMPLES:
            raise ValueError(f"closed_loop.sample must be one of {list(SAMPLES)} or null, got {self.sample!r}")
        bad = [x for x in self.scales if not 0 < x or x == 1]
        if bad or len(set(self.scales)) != len(self.scales):
            raise ValueError(f"closed_loop.scales must be distinct, > 0 and not 1 (that row is the expert's), "
                             f"got {self.scales}")
        if self.mean_of_others and len(self.tasks) < 2:
            raise ValueError(f"closed_loop.mean_of_others needs at least 2 tasks, got tasks {self.tasks}")

    def methods(self) -> list[str]:
        """The table's rows, in order: base, the references, expert."""
        return ["base", *(["mean-of-others"] if self.mean_of_others else []),
                *[scaled_name(x) for x in sorted(self.scales)], "expert"]


def scaled_name(scale: float) -> str:
    return f"expert-x{scale:g}"


def task_ids(cfg: ClosedLoopConfig) -> list[str]:
    return [f"{cfg.suite}/{t:02d}" for t in cfg.tasks]


def demos_config(cfg: ClosedLoopConfig, demos):
    """The demos section's recorder settings with this check's tasks, counts and noise."""
    return replace(demos, tasks=None, tasks_by_suite={cfg.suite: list(cfg.tasks)}, episodes_by_suite={}, meta_tasks=[],
                   episodes_per_task=cfg.episodes_per_task, heldout=cfg.heldout, evidence=0,
                   action_noise=cfg.action_noise)


def experts_config(cfg: ClosedLoopConfig, experts):
    """The experts section's recipe, with a fixed step budget when `expert_steps` is set. The
    tasks train one after another here (the experts stage trains them in parallel, one thread
    each), so each gets torch's default thread count."""
    train = replace(experts.train, num_threads=0)
    if cfg.expert_steps is None:
        return replace(experts, train=train)
    return replace(experts, epochs=None, min_steps=0, train=replace(train, steps=cfg.expert_steps))


def run_closed_loop(cfg: ClosedLoopConfig, demos, experts, lora, evaluate, sim_cfg, backbone_dir: Path,
                    out_dir: Path, report_dir: Path, pool=None) -> dict:
    """The closed_loop stage: demos, experts, rollouts of base, references and expert, table
    (module docstring); `pool`: the `workers` section for the demos and rollout jobs (default: local processes)."""
    from wizard_core.backbone import load_backbone
    from wizard_core.experts import train_expert
    from wizard_core.sim.demos import generate_suite

    out_dir.mkdir(parents=True, exist_ok=True)
    demos_dir = out_dir / "demos"
    generate_suite(cfg.suite, demos_config(cfg, demos), demos_dir, sim_cfg=sim_cfg, pool=pool)
    recorded = json.loads((demos_dir / "demos_report.json").read_text())
    tasks = [t["task"] for t in recorded["tasks"] if t["task"] in task_ids(cfg)
             and t["task"] not in recorded.get("tasks_without_enough_demos", [])]
    if not tasks:
        raise RuntimeError(f"closed_loop: the scripted expert recorded too few demos for every task of "
                           f"{task_ids(cfg)} (see {demos_dir / 'demos_report.json'})")
    bb = load_backbone(backbone_dir)
    ecfg = experts_config(cfg, experts)
    info = {}
    for tid in tasks:
        d = out_dir / "experts" / tid.split("/")[1]
        info[tid] = train_expert(bb, lora, tid, demos_dir, d, ecfg)
        print(f"closed_loop: expert {tid}: {info[tid]['steps']} steps, final loss {info[tid]['final_loss']:.4f}",
              flush=True)
    return roll_out(cfg, bb, info, evaluate, sim_cfg, backbone_dir, out_dir, report_dir, pool)


def roll_out(cfg: ClosedLoopConfig, bb, info: dict, evaluate, sim_cfg, backbone_dir: Path, out_dir: Path,
             report_dir: Path, pool=None) -> dict:
    """Given the trained experts (`info`: task -> expert.json): the reference adapters, their
    offline errors, every row's rollouts, metrics.json and the table."""
    from wizard_core.evaluate.stage import EpisodeJob, _episode_job, check_errors
    from wizard_core.io.workers import run_jobs

    tasks, demos_dir = list(info), out_dir / "demos"
    methods = cfg.methods()
    if "mean-of-others" in methods and len(tasks) < 2:
        print(f"closed_loop: only {tasks} recorded enough demos; no mean-of-others row", flush=True)
        methods.remove("mean-of-others")
    experts = {tid: out_dir / "experts" / tid.split("/")[1] / "adapter" for tid in tasks}
    adapters = {("expert", tid): p for tid, p in experts.items()}
    adapters.update(reference_adapters(cfg, methods, experts, out_dir))
    errors = {m: {tid: info[tid]["heldout_action_error"][m] for tid in tasks} for m in ("base", "expert")}
    errors.update(reference_errors(bb, methods, tasks, adapters, demos_dir))
    ecfg_eval = replace(evaluate, max_steps=cfg.max_steps, sample=cfg.sample or evaluate.sample)
    jobs = [EpisodeJob(method, tid, k, None if method == "base" else str(adapters[method, tid]),
                       str(backbone_dir), asdict(ecfg_eval), asdict(sim_cfg) if sim_cfg else {}, None)
            for tid in tasks for method in methods for k in range(cfg.init_states)]
    rows = []
    with open(out_dir / "episodes.jsonl", "w") as log:
        for r in run_jobs(_episode_job, jobs, evaluate.workers, pool=pool, stage="closed_loop",
                          describe=lambda j: f"{j.method} {j.task_id} #{j.init_state:02d}"):
            rows.append(r)
            log.write(json.dumps(r) + "\n")
            log.flush()
            print(f"closed_loop: {r['method']:<14} {r['task']} #{r['init_state']:02d}: "
                  f"{'success' if r['success'] else 'fail'} ({r['steps']} steps)", flush=True)
    check_errors(rows, evaluate.max_error_fraction, out_dir)
    metrics = summarize(rows, errors, methods, tasks)
    metrics["config"] = asdict(cfg)
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=1))
    write_table(metrics, methods, tasks, report_dir)
    return metrics


def reference_adapters(cfg: ClosedLoopConfig, methods: list[str], expert: dict[str, Path], out_dir: Path) -> dict:
    """(method, task) -> the reference row's PEFT folder, built from the trained experts
    (`expert`: task -> adapter folder)."""
    from wizard_core.evaluate.baselines import average_adapters, scale_adapter

    tasks = list(expert)
    out = {}
    for tid in tasks:
        nn_ = tid.split("/")[1]
        if "mean-of-others" in methods:
            others = [expert[u] for u in tasks if u != tid]
            out["mean-of-others", tid] = average_adapters(
                others, out_dir / "references" / "mean-of-others" / nn_ / "adapter",
                {"generator": "mean-of-others", "task": tid, "experts": ",".join(u for u in tasks if u != tid)})
        for x in cfg.scales:
            m = scaled_name(x)
            out[m, tid] = scale_adapter(expert[tid], x, out_dir / "references" / m / nn_ / "adapter")
    return out


def reference_errors(bb, methods: list[str], tasks: list[str], adapters: dict, demos_dir: Path) -> dict:
    """method -> task -> offline action error of the reference rows on the task's held-out demos."""
    from wizard_core.experts.offline import offline_action_error
    from wizard_core.lora import load_merged

    pre, post = bb.make_processors()
    return {m: {tid: offline_action_error(load_merged(bb.policy, adapters[m, tid]), pre, post, demos_dir,
                                          tid)["action_error"] for tid in tasks}
            for m in methods if m not in ("base", "expert")}


def summarize(rows: list[dict], errors: dict, methods: list[str], tasks: list[str]) -> dict:
    """method -> {success: {task: rate, avg}, action_error: {task: err, avg}, episodes}."""
    out = {}
    for method in methods:
        succ = {}
        for tid in tasks:
            mine = [r for r in rows if r["method"] == method and r["task"] == tid]
            succ[tid] = sum(bool(r["success"]) for r in mine) / len(mine) if mine else None
        err = errors[method]
        vals = [v for v in succ.values() if v is not None]
        out[method] = {"success": {**succ, "avg": sum(vals) / len(vals) if vals else None},
                       "action_error": {**err, "avg": sum(err.values()) / len(err)},
                       "episodes": sum(r["method"] == method for r in rows)}
    return out


def write_table(metrics: dict, methods: list[str], tasks: list[str], report_dir: Path) -> None:
    """table.md / table.csv: method, measure, T1..Tn, Avg (success in percent)."""
    import csv
    import io

    head = ["method", "measure", *[f"T{i + 1}" for i in range(len(tasks))], "Avg"]
    lines = []
    for method in methods:
        for measure, fmt in (("success", lambda v: f"{100 * v:.1f}"), ("action_error", lambda v: f"{v:.3f}")):
            m = metrics[method][measure]
            lines.append([method, measure, *[("-" if m[t] is None else fmt(m[t])) for t in tasks],
                          "-" if m["avg"] is None else fmt(m["avg"])])
    md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    md += ["| " + " | ".join(r) + " |" for r in lines]
    keys = "; ".join(f"T{i + 1} = {t}" for i, t in enumerate(tasks))
    refs = [*(["mean-of-others, the mean of the other tasks' experts"] if "mean-of-others" in methods else []),
            *(["expert-x<s>, the task's expert with its update scaled by s"]
              if any(m.startswith("expert-x") for m in methods) else [])]
    text = ("# Closed loop at embedded scale\n\nSuccess (%) on official init states and offline action error on "
            "held-out demos, base policy against each task's LoRA expert trained on DART demos"
            + (", with the reference rows between them: " + "; ".join(refs) if refs else "") + ". " + keys + ".\n\n"
            + "\n".join(md) + "\n")
    buf = io.StringIO()
    csv.writer(buf).writerows([head, *lines])
    report_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(report_dir / "table.md", text)
    atomic_write_text(report_dir / "table.csv", buf.getvalue())
