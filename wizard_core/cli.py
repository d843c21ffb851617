"""The umbrella `wizard` command: stage CLIs and user tools under one typer app."""

from __future__ import annotations

import os
from pathlib import Path

import typer
from rich.console import Console

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

app = typer.Typer(no_args_is_help=True, add_completion=False, help="WIZARD: LoRA generation for pi0.5.")
console = Console()


@app.callback()
def _root() -> None:
    """WIZARD: generate task LoRA adapters for a frozen pi0.5 from a prompt and a demo video."""


@app.command()
def doctor(
    params: Path = typer.Option(Path("params.yaml"), help="params file to read sim/backbone from"),
    suite: list[str] = typer.Option(None, help="only these suites (default: all five)"),
) -> None:
    """Check the stack offline: versions, LIBERO config/assets, envs, rendering, backbone."""
    from wizard_core.doctor import run_doctor

    checks = run_doctor(params if params.is_file() else {}, suites=suite or None)
    for c in checks:
        mark = "[green]ok  [/green]" if c.ok else "[red]FAIL[/red]"
        console.print(f"{mark} {c.name:<22} {c.detail} [dim]({c.seconds:.1f}s)[/dim]", highlight=False, soft_wrap=True)
    failed = [c.name for c in checks if not c.ok]
    if failed:
        console.print(f"[red]doctor: {len(failed)} check(s) failed: {', '.join(failed)}[/red]")
        raise typer.Exit(1)
    console.print(f"doctor: all {len(checks)} checks passed")


@app.command("check-paper")
def check_paper(
    out: Path = typer.Option(Path("bench/results/paper_check.json"), help="the JSON of times and peak memory"),
    layers: int = typer.Option(None, help="Gemma depth of the VLM and action expert (default: pi0.5's 18)"),
    vision_layers: int = typer.Option(None, help="SigLIP depth (default: pi0.5's 27)"),
    image_size: int = typer.Option(224, help="policy input and rendered frame size"),
    work: Path = typer.Option(None, help="keep the checkpoint, dataset and adapters here (default: a temp folder)"),
) -> None:
    """The paper profile's path on the real pi0.5 architecture with random bf16 weights: build,
    save, load as `backbone.kind: pretrained`, expert and snapshot steps, embedding, 5,929 tokens,
    a paper-size meta-network step, generation, PEFT loading, select_action, an env step."""
    from wizard_core.paper_check import PaperCheckConfig, run_check

    cfg = PaperCheckConfig(layers=layers, vision_layers=vision_layers, image_size=image_size)
    rep = run_check(cfg, out, work, log=lambda line: console.print(line, highlight=False, soft_wrap=True))
    total = sum(s["seconds"] for s in rep["steps"])
    console.print(f"check-paper: {rep['parameters'] / 1e9:.3f}B parameters, {rep['tokens']:,} tokens, "
                  f"{total / 60:.1f} min, peak {rep['peak_rss_gb']:.1f} GB ({rep['peak_anon_gb']:.1f} anonymous) -> {out}")


@app.command("check-device")
def check_device(
    out: Path = typer.Option(Path("bench/results/device_check.json"), help="the JSON of times, memory and rates"),
    layers: int = typer.Option(None, help="Gemma depth of the VLM and action expert (default: pi0.5's 18)"),
    vision_layers: int = typer.Option(None, help="SigLIP depth (default: pi0.5's 27)"),
    batch_size: int = typer.Option(32, help="expert-training batch for the samples/s measurement"),
    work: Path = typer.Option(None, help="keep the checkpoint, dataset and adapters here (default: a temp folder)"),
) -> None:
    """`check-paper`'s steps on this process's device (the GPU by default), then one generation's
    time at paper size, expert-training samples/s in bf16 and rollout steps/s with the real-size
    policy (`scripts/device_check.sh` runs it on the device machine)."""
    from wizard_core.device_check import DeviceCheckConfig, run_device_check

    cfg = DeviceCheckConfig(layers=layers, vision_layers=vision_layers, batch_size=batch_size)
    rep = run_device_check(cfg, out, work, log=lambda line: console.print(line, highlight=False, soft_wrap=True))
    total = sum(s["seconds"] for s in rep["steps"])
    console.print(f"check-device on {rep['device']}: {total / 60:.1f} min; generation {rep['generate_s']} s, "
                  f"expert {rep['expert_samples_per_s']} samples/s at batch {rep['expert_batch_size']}, "
                  f"rollout {rep['rollout_steps_per_s']} steps/s -> {out}")


@app.command()
def rulebook(
    backbone: str = typer.Option("pi05", help="pi05 (the real model's shapes) | tiny (params.yaml sizes)"),
    rank: int = typer.Option(16, help="LoRA rank r (token grid height)"),
    fmt: str = typer.Option("table", "--format", help="table | json"),
    params: Path = typer.Option(Path("params.yaml"), help="params file (for --backbone tiny)"),
) -> None:
    """Print the LoRA token plan of a backbone: per-component chunks, paddings, total tokens."""
    import json

    from wizard_core.tokenize.plans import plan_for

    if fmt not in ("table", "json"):
        raise typer.BadParameter(f"--format must be table or json, got {fmt!r}")
    cfg = None
    if backbone == "tiny" and params.is_file():
        from wizard_core.params import backbone_config

        cfg = backbone_config(params)
    try:
        plan = plan_for(backbone, rank, cfg)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    data = plan.to_json()
    if fmt == "json":
        typer.echo(json.dumps(data, indent=1))
        return
    from rich.table import Table

    t = Table(title=f"LoRA token plan: {backbone}, r={rank}, W={plan.width}")
    for col in ("pattern", "count", "shape", "up", "down", "pad up", "pad down", "tokens"):
        t.add_column(col, justify="left" if col == "pattern" else "right", no_wrap=True)
    for r in data["components"]:
        t.add_row(r["pattern"], str(r["count"]), "x".join(map(str, r["shape"])), str(r["up_chunks"]),
                  str(r["down_chunks"]), f"{r['pad_up']:,}" if r["pad_up"] else "-",
                  f"{r['pad_down']:,}" if r["pad_down"] else "-", f"{r['tokens']:,}")
    Console(width=max(console.width, 140)).print(t)
    console.print(f"total tokens: {data['total_tokens']:,}  (grids of {rank} x {plan.width})")


@app.command()
def adapt(
    checkpoint: Path = typer.Option(..., help="trained meta-network folder (artifacts/metanet/<fold>)"),
    prompt: str = typer.Option(..., help="the new task's instruction"),
    out: Path = typer.Option(..., help="output folder for the PEFT adapter"),
    video: Path = typer.Option(None, help="demo video (mp4) of the task, agentview, policy orientation"),
    wrist_video: Path = typer.Option(None, help="wrist-camera video, if the evidence uses it"),
    dataset: Path = typer.Option(None, help="or: a LeRobot dataset folder ..."),
    episode: int = typer.Option(0, help="... and the episode index to use as evidence"),
    backbone: Path = typer.Option(None, help="backbone folder (default: the one the meta-network used)"),
    params: Path = typer.Option(Path("params.yaml"), help="params file (lora settings)"),
    force: bool = typer.Option(False, "--force", help="replace --out even if it is not an adapter folder"),
) -> None:
    """Generate a LoRA adapter for a new task from a prompt and a demo video, in one forward pass."""
    from wizard_core.backbone.tokenizer import PromptError
    from wizard_core.metanet.adapt import EvidenceError
    from wizard_core.metanet.adapt import adapt as run_adapt

    try:
        res = run_adapt(checkpoint, prompt, out, video=video, wrist_video=wrist_video, dataset=dataset,
                        episode=episode, backbone_dir=backbone, params=params, force=force)
    except (PromptError, EvidenceError, FileNotFoundError, FileExistsError, ValueError) as e:
        console.print(f"[red]adapt: {e}[/red]", soft_wrap=True)
        raise typer.Exit(2) from e
    if res["unseen_words"]:
        console.print(f"[yellow]adapt: words new to the backbone, spelled in characters it never trained on: "
                      f"{res['unseen_words']}[/yellow]", soft_wrap=True)
    console.print(f"adapter ({res['parameters']:,} parameters, generated in {res['seconds']:.3f}s) -> {res['out']}")


@app.command()
def serve(
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="backbone folder"),
    adapter: Path = typer.Option(None, help="a PEFT adapter folder to merge (e.g. a generated one)"),
    metanet: Path = typer.Option(None, help="or: a trained meta-network folder, generating each prompt's adapter"),
    evidence: Path = typer.Option(None, help="with --metanet: the task's demo video (mp4, agentview)"),
    wrist_evidence: Path = typer.Option(None, help="with --metanet: the wrist-camera video, if its evidence uses it"),
    host: str = typer.Option("127.0.0.1", help="interface to listen on (0.0.0.0: every interface)"),
    port: int = typer.Option(8000, help="TCP port (0: any free port)"),
    max_frame_mb: float = typer.Option(16.0, help="largest request frame accepted, in MB"),
    cache: Path = typer.Option(None, help="with --metanet: keep generated adapters here (default: a temp folder)"),
    sample: str = typer.Option("random", help="each chunk's flow-matching start: random (lerobot's) | zero "
                                              "(deterministic; what the closed_loop section uses)"),
) -> None:
    """Serve the policy over openpi's websocket protocol (msgpack-numpy frames; LIBERO client keys
    observation/image, observation/wrist_image, observation/state, prompt); GET /healthz answers 200."""
    import asyncio
    import logging

    from wizard_core.serve.policy import ServedPolicy
    from wizard_core.serve.server import PolicyServer

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        policy = ServedPolicy(backbone, adapter=adapter, metanet=metanet, evidence=evidence,
                              wrist_evidence=wrist_evidence, cache_dir=cache, sample=sample)
    except (FileNotFoundError, ValueError) as e:
        console.print(f"[red]serve: {e}[/red]", soft_wrap=True)
        raise typer.Exit(2) from e
    server = PolicyServer(policy, host, port, int(max_frame_mb * 2**20))
    console.print(f"serve: {policy.mode} policy of {backbone} on ws://{host}:{port} (Ctrl-C stops)")
    try:
        asyncio.run(server.serve())
    except KeyboardInterrupt:
        pass
    finally:
        server.close()


@app.command("libero-client")
def libero_client(
    suite: str = typer.Option("libero_goal", help="LIBERO suite"),
    tasks: str = typer.Option("0", help="comma-separated task indices of the suite"),
    init_states: int = typer.Option(5, help="official init states per task (0..K-1)"),
    host: str = typer.Option("127.0.0.1", help="policy server host"),
    port: int = typer.Option(8000, help="policy server port"),
    params: Path = typer.Option(Path("params.yaml"), help="params file (the evaluate and sim sections)"),
    out: Path = typer.Option(Path("artifacts/libero-client"), help="mp4s and results.json"),
) -> None:
    """LIBERO episodes through a policy server (`wizard serve`, or any openpi server): official
    init states, the evaluate stage's scene, replanning and step limits; success per episode."""
    from dataclasses import asdict

    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.io.config import load_section
    from wizard_core.libero.tasks import check_suite, suite_tasks
    from wizard_core.params import sim_config
    from wizard_core.serve.client import RemoteError, run_client

    check_suite(suite)
    n = len(suite_tasks(suite))
    try:
        idx = [int(t) for t in tasks.split(",") if t.strip()]
    except ValueError as e:
        raise typer.BadParameter(f"--tasks {tasks!r}: expected comma-separated integers") from e
    bad = [i for i in idx if not 0 <= i < n]
    if bad or not idx:
        raise typer.BadParameter(f"--tasks {tasks!r}: {suite} has tasks 0..{n - 1}")
    cfg = load_section(EvalConfig, "evaluate", params)
    sim_d = asdict(sim_config(params))
    try:
        rows = run_client(f"ws://{host}:{port}", [f"{suite}/{i:02d}" for i in idx], list(range(init_states)), cfg,
                          sim_d, out)
    except RemoteError as e:
        console.print(f"[red]libero-client: {e}[/red]", soft_wrap=True)
        raise typer.Exit(2) from e
    won = sum(r["success"] for r in rows)
    console.print(f"libero-client: {won} of {len(rows)} episodes succeeded -> {out / 'results.json'}")


demos_app = typer.Typer(no_args_is_help=True, help="Scripted demonstrations: coverage checks.")
app.add_typer(demos_app, name="demos")


@app.command()
def harness(
    suite: str = typer.Option("libero_goal", help="LIBERO suite"),
    tasks: str = typer.Option(None, help="comma-separated task indices (default: all)"),
    init_states: int = typer.Option(2, help="official init states per task"),
    params: Path = typer.Option(Path("params.yaml"), help="params file (its evaluate and sim sections)"),
    out: Path = typer.Option(None, help="report folder (default artifacts/harness/<suite>)"),
) -> None:
    """Does the evaluation loop close? The scripted expert as the policy, through the evaluate
    stage's scene, init states, seeds, step limit and action path; writes harness.{json,md}."""
    from dataclasses import asdict

    from wizard_core.evaluate.harness import check_harness, write_harness_report
    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.io.config import load_section
    from wizard_core.libero.tasks import check_suite as valid_suite
    from wizard_core.libero.tasks import suite_tasks
    from wizard_core.params import sim_config

    try:
        valid_suite(suite)
        all_ids = [t.task_id for t in suite_tasks(suite)]
        ids = [int(x) for x in tasks.split(",")] if tasks else list(range(len(all_ids)))
        bad = [i for i in ids if not 0 <= i < len(all_ids)]
        if bad:
            raise ValueError(f"unknown task index(es) {bad} for {suite} (00..{len(all_ids) - 1:02d})")
        if not 1 <= init_states <= 50:
            raise ValueError(f"--init-states must be in [1, 50], got {init_states}")
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    cfg = load_section(EvalConfig, "evaluate", params)
    res = check_harness([all_ids[i] for i in ids], init_states, cfg, asdict(sim_config(params)))
    dest = out or Path("artifacts/harness") / suite
    write_harness_report(res, dest)
    console.print(f"harness {suite}: the scripted expert succeeded in {100 * res['avg']:.0f}% of "
                  f"{len(res['rows'])} episodes through the evaluation loop -> {dest}/harness.md")


@app.command()
def memorise(
    task: str = typer.Option("libero_goal/07", help="task id"),
    backbone: Path = typer.Option(Path("artifacts/backbone"), help="backbone folder"),
    steps: int = typer.Option(1500, help="training steps on the demonstrations"),
    seeds: int = typer.Option(5, help="flow-matching noise seeds in closed loop"),
    demos: int = typer.Option(1, min=1, help="demos recorded from the one layout (the first noise-free)"),
    action_noise: float = typer.Option(None, help="DART noise of the other demos (default: demos.action_noise)"),
    params: Path = typer.Option(Path("params.yaml"), help="params file (demos, experts, lora, evaluate, sim)"),
    out: Path = typer.Option(None, help="work folder (default artifacts/harness/memorise/<suite>_<NN>)"),
    sample: str = typer.Option(None, help="each chunk's flow start: random or zero (one rollout; default: evaluate.sample)"),
) -> None:
    """Can the action path reproduce its demos? Train on one layout's demos, roll out from that layout."""
    from wizard_core.evaluate.harness import memorise as run_memorise
    from wizard_core.libero.tasks import parse_task_id

    try:
        parse_task_id(task)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    dest = out or Path("artifacts/harness/memorise") / task.replace("/", "_")
    if action_noise is not None and not 0 <= action_noise <= 1:
        raise typer.BadParameter(f"--action-noise must be in [0, 1], got {action_noise}")
    from wizard_core.sim.rollout import SAMPLES

    if sample is not None and sample not in SAMPLES:
        raise typer.BadParameter(f"--sample must be one of {list(SAMPLES)}, got {sample!r}")
    info = run_memorise(task, backbone, dest, params, steps=steps, seeds=seeds, demos=demos, action_noise=action_noise,
                        sample=sample)
    f = info["teacher_forced_error"]
    console.print(f"memorise {task}: {info['successes']}/{info['seeds']} successes ({info['sample']} flow start) "
                  f"after {info['train_steps']} steps "
                  f"on {info['demos']} demo(s) (action noise {info['action_noise']}) "
                  f"(loss {info['final_loss']:.4f}); the demo's actions replayed: "
                  f"{'success' if info['replay_success'] else 'FAIL (harness or layout)'}; teacher-forced action error "
                  f"{f['recorded_frames']:.3f} on recorded frames, {f['live_frames']:.3f} on live ones "
                  f"(mean |action| {info['mean_abs_demo_action']:.3f}) -> {dest}/memorise.json")


@demos_app.command("check")
def demos_check(
    suite: str = typer.Option(..., help="LIBERO suite"),
    tasks: str = typer.Option(None, help="comma-separated task indices (default: all)"),
    init_states: int = typer.Option(10, help="how many official init states per task"),
    fmt: str = typer.Option("table", "--format", help="table | json"),
) -> None:
    """Run the scripted expert (physics only) from official init states; per-task success."""
    import json

    from wizard_core.libero.tasks import check_suite as valid_suite
    from wizard_core.libero.tasks import suite_tasks
    from wizard_core.sim.coverage import check_suite

    try:
        valid_suite(suite)
        n = len(suite_tasks(suite))
        ids = [int(x) for x in tasks.split(",")] if tasks else None
        bad = [i for i in ids or [] if not 0 <= i < n]
        if bad:
            raise ValueError(f"unknown task index(es) {bad} for {suite} (00..{n - 1:02d})")
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    rows = check_suite(suite, ids, init_states)
    if fmt == "json":
        typer.echo(json.dumps([{k: r[k] for k in ("task", "prompt", "success_rate", "mean_steps")} for r in rows], indent=1))
        return
    from rich.table import Table

    t = Table(title=f"scripted expert on {suite}, {init_states} official init states per task")
    for c in ("task", "success", "mean steps", "prompt", "failures"):
        t.add_column(c)
    for r in rows:
        t.add_row(r["task"], f"{r['success_rate']:.0%}", str(r["mean_steps"]), r["prompt"],
                  ", ".join(f"{k} x{v}" for k, v in r["failures"].items()))
    Console(width=max(console.width, 160)).print(t)
    good = sum(r["success_rate"] >= 0.9 for r in rows)
    console.print(f"{good}/{len(rows)} tasks at >= 90%, mean success {sum(r['success_rate'] for r in rows) / len(rows):.0%}")


@app.command()
def ladder(
    fold: str = typer.Option("goal", help="fold: spatial | object | goal | 10 (a held-out suite) | tasks"),
    artifacts: Path = typer.Option(Path("artifacts"), help="root of a built pipeline (experts, baselines, demos)"),
    metanet: Path = typer.Option(None, help="meta-network folder (default: ARTIFACTS/metanet/FOLD)"),
    train_tasks: int = typer.Option(6, help="training tasks sampled (seeded) for the reconstruction rows"),
    out: Path = typer.Option(None, help="output folder (default: ARTIFACTS/ladder/FOLD)"),
    reuse: Path = typer.Option(None, help="an earlier ladder.json (same upstream): take its rows but wizard's"),
) -> None:
    """The offline oracle ladder alone (minutes on a cached upstream): base, expert, expert round
    trip, WIZARD (and its unshrunk output, with metanet.shrink), mean adapter, suite mean (tasks
    fold), nearest neighbour, MT-VLA; ladder.{json,md,csv}."""
    import json

    from wizard_core.evaluate.ladder import render, run_ladder
    from wizard_core.io.atomic import atomic_write_text
    from wizard_core.io.folds import FOLDS

    if fold not in FOLDS:
        raise typer.BadParameter(f"unknown fold {fold!r}; one of {list(FOLDS)}")
    roots = {k: artifacts / k for k in ("experts", "baselines", "demos")}
    lad = run_ladder(fold, roots, artifacts / "backbone", metanet or artifacts / "metanet" / fold,
                     artifacts / "metadataset", train_tasks=train_tasks,
                     reuse=json.loads(reuse.read_text()) if reuse else None)
    out = out or artifacts / "ladder" / fold
    out.mkdir(parents=True, exist_ok=True)
    md, csv_text = render(lad)
    atomic_write_text(out / "ladder.json", json.dumps(lad, indent=1))
    atomic_write_text(out / "ladder.md", md)
    atomic_write_text(out / "ladder.csv", csv_text)
    console.print(md)
    console.print(f"ladder {fold}: {out / 'ladder.md'}")


@app.command()
def cv(
    fold: str = typer.Option("tasks", help="fold whose training tasks are cross-validated (its held-out tasks are never read)"),
    params: list[Path] = typer.Option([Path("params.yaml")], "--params", help="a recipe: a params file's metanet, loss, "
                                      "train_meta and evidence sections (repeat to compare; named by file stem)"),
    artifacts: Path = typer.Option(Path("artifacts"), help="root of a built pipeline (backbone, demos, experts, metadataset)"),
    parts: int = typer.Option(4, help="parts the training tasks are dealt into (suite by suite, seeded)"),
    seed: int = typer.Option(0, help="seed of the split"),
    bandwidth: list[float] = typer.Option([1.0], "--bandwidth", help="kernel-mean reference bandwidths (repeat)"),
    ridge: list[float] = typer.Option([], "--ridge", help="kernel-ridge reference ridges lam, one row per bandwidth "
                                      "and ridge (repeat; none by default)"),
    kernel_slice: list[str] = typer.Option(["both"], "--kernel-slice", help="evidence slice the kernel rows read: "
                                           "both, language or vision (repeat for a row per slice)"),
    by_suite: bool = typer.Option(False, "--by-suite", help="one part per suite: each scored as a new suite"),
    oracle: bool = typer.Option(False, "--oracle", help="add the oracle rows (hindsight references, not methods): "
                                "oracle-sibling, the best single same-suite training expert on the task's own held-out "
                                "episodes (oracle-sibling:train, picked on its training episodes instead); "
                                "oracle-span, the mix of training experts nearest the task's expert in B tokens"),
    leave_out: list[str] = typer.Option([], "--leave-out", help="a meta-training-only suite (e.g. libero_spatial_syn) "
                                        "whose tasks train no part: what it buys, on the same upstream (repeat)"),
    twin_seed: int = typer.Option(None, "--twin-seed", help="add the expert-seed<S> row: a second expert per scored "
                                  "task, its expert's recipe with seed S (the expert reference's own spread)"),
    experts_params: Path = typer.Option(Path("params.yaml"), help="params file whose experts section gives the "
                                        "twins' data options (image shift, episodes)"),
    out: Path = typer.Option(None, help="output folder (default: ARTIFACTS/cv/FOLD); a rerun resumes from its cv.json"),
) -> None:
    """Rank meta-network recipes on many tasks: train each on all but one part of the fold's
    training tasks, score its adapters on the part left out, beside base, expert, mean adapter,
    suite mean, kernel mean and (with --ridge) kernel ridge; cv.{json,md}."""
    from wizard_core.evaluate.crossval import render_cv, run_cv
    from wizard_core.experts import PolicyTrainConfig
    from wizard_core.io.atomic import atomic_write_text
    from wizard_core.io.config import load_section
    from wizard_core.io.folds import FOLDS

    if fold not in FOLDS:
        raise typer.BadParameter(f"unknown fold {fold!r}; one of {list(FOLDS)}")
    missing = [str(p) for p in params if not p.is_file()]
    if missing:
        raise typer.BadParameter(f"no params file {missing}")
    names = [p.stem for p in params]
    if len(set(names)) != len(names):
        raise typer.BadParameter(f"recipes are named by file stem and these repeat: {names}")
    out = out or artifacts / "cv" / fold
    if twin_seed is not None and not experts_params.is_file():
        raise typer.BadParameter(f"--twin-seed reads the experts section of {experts_params}, which does not exist")
    if any(not lam > 0 for lam in ridge):
        raise typer.BadParameter(f"--ridge must be positive, got {ridge}")
    rec = run_cv(fold, artifacts, dict(zip(names, params, strict=True)), out, parts, seed, tuple(bandwidth),
                 by_suite=by_suite, ridges=tuple(ridge), oracle=oracle, leave_out=tuple(leave_out),
                 twin_seed=twin_seed, kernel_slices=tuple(kernel_slice),
                 twin_options=None if twin_seed is None else load_section(PolicyTrainConfig, "experts", experts_params))
    md = render_cv(rec)
    atomic_write_text(out / "cv.md", md)
    console.print(md)
    console.print(f"cv {fold}: {out / 'cv.md'}")


@app.command()
def warmstart(
    fold: str = typer.Option("tasks", help="fold whose held-out tasks are fine-tuned"),
    artifacts: Path = typer.Option(Path("artifacts"), help="root of a built pipeline (backbone, demos, experts)"),
    generated: Path = typer.Option(None, help="generated adapters, <suite>/<NN>/ inside (default: ARTIFACTS/generated/FOLD)"),
    params: Path = typer.Option(Path("params.yaml"), help="params file: its experts and lora sections set the fine-tuning"),
    steps: int = typer.Option(None, help="fine-tuning steps (default: each task's expert budget)"),
    every: int = typer.Option(50, help="score the offline action error every this many steps"),
    task: list[str] = typer.Option(None, "--task", help="only these held-out tasks (repeat; default: all with an expert)"),
    workers: int = typer.Option(2, help="fine-tuning runs in parallel (1 thread each)"),
    out: Path = typer.Option(None, help="output folder (default: ARTIFACTS/report/warmstart/FOLD); a rerun resumes"),
) -> None:
    """The paper's warm start: fine-tune each held-out task from its generated adapter and from the
    standard init with the same budget; learning curves of the offline action error, steps to reach
    the expert; warmstart.{json,md,csv,png}."""
    from wizard_core.evaluate.warmstart import run_warmstart, write_outputs
    from wizard_core.io.folds import FOLDS

    if fold not in FOLDS:
        raise typer.BadParameter(f"unknown fold {fold!r}; one of {list(FOLDS)}")
    if not params.is_file():
        raise typer.BadParameter(f"no params file {params}")
    out = out or artifacts / "report" / "warmstart" / fold
    rec = run_warmstart(fold, artifacts, generated or artifacts / "generated" / fold, params, out, steps, every,
                        list(task or []) or None, workers)
    console.print(write_outputs(rec, out))
    console.print(f"warmstart {fold}: {out / 'warmstart.md'}")


@app.command()
def sweep(
    file: Path = typer.Argument(..., help="a sweep file (sweeps/*.yaml): target, jobs, grid"),
    jobs: int = typer.Option(None, help="experiments at once (default: the file's jobs)"),
    dry_run: bool = typer.Option(False, "--dry-run", help="list the experiments without queueing them"),
) -> None:
    """Queue a params grid as DVC experiments, run them N at a time, then `dvc exp show` them."""
    import subprocess
    import sys

    from wizard_core.io.sweep import load_sweep, run_sweep

    sw = load_sweep(file)
    if dry_run:
        for line in sw.plan():
            console.print(line, soft_wrap=True)
        return
    run_sweep(sw, jobs, log=console.print)
    subprocess.call([str(Path(sys.executable).parent / "dvc"), "exp", "show", "--no-pager", "--only-changed"])


@app.command()
def ablations(
    fold: str = typer.Option("goal", help="the fold whose evaluation each experiment reproduces"),
    file: Path = typer.Option(Path("sweeps/ablations.yaml"), help="the named grids (target, jobs, ablations)"),
    only: list[str] = typer.Option(None, help="run these ablations only (repeatable; default: all of the file)"),
    jobs: int = typer.Option(None, help="experiments at once (default: the file's jobs)"),
    collect_only: bool = typer.Option(False, "--collect", help="only collect the experiments already run"),
    dry_run: bool = typer.Option(False, "--dry-run", help="list the experiments without queueing them"),
    out: Path = typer.Option(Path("artifacts/report/ablations"), help="output folder (per fold inside)"),
) -> None:
    """The paper's ablations as DVC experiments on one fold, collected into one table."""
    from wizard_core.evaluate.ablations import collect, load_ablations, render_md, workspace_reference, write_outputs
    from wizard_core.io.folds import check_fold
    from wizard_core.io.sweep import exp_show, run_sweep

    check_fold(fold)
    sweeps = load_ablations(fold, file, only=only or None, log=console.print)
    if dry_run:
        for line in (line for sw in sweeps for line in sw.plan()):
            console.print(line, soft_wrap=True)
        return
    if not collect_only:
        for sw in sweeps:
            run_sweep(sw, jobs, log=console.print)
    rows = collect(sweeps, fold, exp_show(), workspace_reference(fold, log=console.print))
    write_outputs(rows, fold, out / fold)
    console.print(render_md(rows, fold), soft_wrap=True)
    console.print(f"ablations: {len(rows)} rows -> {out / fold}/ablations.{{md,tex,csv,json}}")


PIPELINE_STAGES = ("demos", "pretrain", "scene_init", "experts", "snapshots", "embed", "metadataset",
                   "train_meta", "generate", "baselines", "evaluate", "report")


@app.command()
def profile(name: str = typer.Argument(..., help="default | smoke | paper | closed-loop"),
            force: bool = typer.Option(False, "--force", help="replace a hand-edited params.yaml (kept as .bak)")) -> None:
    """Render a profile into params.yaml (the file DVC tracks)."""
    from wizard_core.io.config import ConfigError
    from wizard_core.io.profiles import use_profile

    try:
        changed = use_profile(name, force=force)
    except ConfigError as e:
        console.print(f"[red]profile: {e}[/red]", soft_wrap=True)
        raise typer.Exit(2) from e
    console.print(f"profile {name}: params.yaml {'updated' if changed else 'unchanged'}")


PULL_HELP = ("fetch from the DVC default remote the run cache and the outputs of stages it restores "
             "(`dvc repro --pull`): a clone restores what any machine pushed there")


def _repro(profile: str, force: bool, targets: list[str], need: list[str], pull: bool = False) -> float:
    """Render `profile` into params.yaml, then `dvc repro` the targets (with `--pull`: from the
    default remote's run cache where it holds them); minutes taken."""
    import os
    import subprocess
    import sys
    import time

    import yaml

    from wizard_core.io.config import ConfigError
    from wizard_core.io.profiles import use_profile

    stages = (yaml.safe_load(Path("dvc.yaml").read_text()) or {}).get("stages", {})
    missing = [s for s in need if s not in stages]
    if missing:
        console.print(f"[red]pipeline: dvc.yaml lacks stage(s) {', '.join(missing)}[/red]")
        raise typer.Exit(2)
    bindir = str(Path(sys.executable).parent)  # stage commands run `python` from this venv
    env = {**os.environ, "PATH": bindir + os.pathsep + os.environ.get("PATH", "")}
    dvc = str(Path(bindir) / "dvc")
    if pull and subprocess.run([dvc, "remote", "default"], capture_output=True, env=env).returncode:
        console.print("[red]pipeline: --pull needs a DVC default remote; add one with "
                      "`dvc remote add --local -d NAME URL`[/red]")
        raise typer.Exit(2)
    try:
        use_profile(profile, force=force)
    except ConfigError as e:
        console.print(f"[red]pipeline: {e}[/red]", soft_wrap=True)
        raise typer.Exit(2) from e
    t0 = time.time()
    rc = subprocess.call([dvc, "repro", *(["--pull"] if pull else []), *targets], env=env)
    mins = (time.time() - t0) / 60
    if rc:
        console.print(f"[red]pipeline: dvc repro failed (exit {rc}) after {mins:.1f} min[/red]")
        raise typer.Exit(rc)
    return mins


@app.command()
def pipeline(
    profile: str = typer.Option("default", help="default | smoke | paper | closed-loop"),
    fold: str = typer.Option("goal", help="held-out suite: spatial | object | goal | 10 | all"),
    force: bool = typer.Option(False, "--force", help="replace a hand-edited params.yaml (kept as .bak)"),
    stage: str = typer.Option("report", help="the stage to reproduce up to: report (the fold's table) | "
                              "warmstart | data_efficiency (the analyses, `make warmstart`, `make data-efficiency`)"),
    pull: bool = typer.Option(False, "--pull", help=PULL_HELP),
) -> None:
    """Reproduce the DVC pipeline up to a fold's report (what `make heldout-<fold>` runs) or its
    warm-start analysis (`make warmstart FOLD=<fold>`)."""
    from wizard_core.io.folds import FOLD_TO_SUITE, FOLDS

    folds = list(FOLD_TO_SUITE) if fold == "all" else [fold]
    bad = [f for f in folds if f not in FOLDS]
    if bad:
        raise typer.BadParameter(f"unknown fold {bad[0]!r}; one of {list(FOLDS)} or all (the four suite folds)")
    outputs = {"report": "report/{f}/table.md", "warmstart": "report/warmstart/{f}/warmstart.md",
               "data_efficiency": "report/data-efficiency/{f}/dataeff.md"}
    if stage not in outputs:
        raise typer.BadParameter(f"unknown stage {stage!r}; one of {', '.join(outputs)}")
    need = PIPELINE_STAGES + ((stage,) if stage != "report" else ())
    mins = _repro(profile, force, [f"{stage}@{f}" for f in folds], need, pull)
    for f in folds:
        console.print(f"pipeline ({profile}): {stage} for fold {f} at artifacts/{outputs[stage].format(f=f)} "
                      f"({mins:.1f} min)")


@app.command("closed-loop")
def closed_loop(
    profile: str = typer.Option("closed-loop", help="closed-loop (4x the pretraining corpus) | default | smoke | paper"),
    force: bool = typer.Option(False, "--force", help="replace a hand-edited params.yaml (kept as .bak)"),
    pull: bool = typer.Option(False, "--pull", help=PULL_HELP),
) -> None:
    """Reproduce the closed-loop check (what `make closed-loop` runs): the backbone, the
    `closed_loop` section's DART demos and experts, base, reference rows and expert on official init states."""
    mins = _repro(profile, force, ["closed_loop"], ["closed_loop", "pretrain"], pull)
    console.print(f"closed-loop ({profile}): table at artifacts/report/closed-loop/table.md ({mins:.1f} min)")


def main() -> None:
    from wizard_core.errors import run_cli

    run_cli(app, "wizard")


if __name__ == "__main__":
    main()
