"""Cross-validation over a fold's training tasks (`wizard cv`): a fold holds out few tasks (7 for
`tasks`), too few to rank meta-network recipes, whose per-task gains spread from -100% to +80%.
The fold's training tasks are dealt, suite by suite with a seed, into `parts`; each recipe is
trained on the other parts' rows and scored by the offline action error of its adapters on the
left-out part's held-out demo episodes, beside the references a user would reach for instead:

  base, expert        the frozen policy and the task's own expert
  mean-adapter        the mean of the part's training experts
  suite-mean          the mean of the part's training experts of the task's suite (with the
                      synthetic tasks of its scene, `wizard_core/io/synthetic_catalogue.py`)
  kernel-mean@c       the evidence-weighted mean of the part's training experts (`metanet.anchor`'s
                      kernel, bandwidth c; `kernel-mean@c:language` reads the prompt's slice of
                      the evidence alone, `:vision` the video's)
  kernel-ridge@c/lam  kernel ridge regression from the evidence to the part's training experts
                      (`wizard_core/metanet/ridge.py`; same kernel, ridge lam): the closed-form
                      predictor a meta-network trained on a few dozen tasks competes with
  <recipe>            a meta-network trained with that params file's metanet / loss / train_meta /
                      evidence sections
  oracle-sibling      (with `oracle`) the part's training expert of the task's suite that scores best
                      on the task's own held-out episodes: an upper bound, not a method, for any
                      predictor that picks one sibling's expert (optimistic: picked on the episodes
                      it is scored on)
  oracle-sibling:train  (with `oracle`) the same candidates, picked on the task's training episodes
                      (their action labels) and scored on its held-out ones: the sibling a user with
                      the task's labelled demos would pick, so the honest bound of one-sibling
                      selection (each candidate's training-episode error saved in cv.json)
  oracle-span         (with `oracle`) the part's training experts mixed with the weights that bring
                      their B tokens nearest the task's own expert's (`fit_span`, least squares in
                      hindsight; fitted on B because the shared A0 holds most of the tokens' norm):
                      how much of the expert lies in the training experts' span (its R^2, saved
                      with the weights), and what the nearest mix in weight space does to the
                      actions. Nearest in weight space is not best in action error, so a predictor
                      can score above it
  expert-seed<s>      (with `twin_seed`) a second expert of the task, trained with its expert's
                      recipe (expert.json) and another seed (which also draws its A0): how far the
                      expert reference moves in an independent rerun, in gain and in weight space
                      (dW cosine to the expert)

The fold's own held-out tasks are never read: every task scored and trained on is a training task
of the fold. Meta-training-only tasks (libero_90's `demos.meta_tasks`, the synthetic suites'
tasks) train in every part and are never scored, except that a synthetic task whose scene only
the part's tasks and the fold's held-out ones have does not train that part (with `by_suite`,
a part's suite is new, so none of its synthetic tasks do). `leave_out` names meta-training-only
suites whose tasks train no part, to measure what they buy on the same upstream. Results are saved
after every score (cv.json), and a rerun with the same out folder resumes where it stopped.
"""

from __future__ import annotations

import json
import random
import statistics
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

from wizard_core.io.folds import ALL_SUITES, EVAL_SUITES, is_heldout, parent_suite, trains_beside


def cv_parts(tasks: list[str], parts: int, seed: int = 0, by_suite: bool = False) -> list[list[str]]:
    """Deal the tasks into `parts` lists, suite by suite (shuffled with the seed), so every part
    holds tasks of every suite with enough tasks; `by_suite`: one part per suite instead (each
    scored as a new suite, as the suite folds ask)."""
    if by_suite:
        suites = sorted({t.split("/")[0] for t in tasks})
        if len(suites) < 2:
            raise ValueError(f"cv: by suite needs two suites among the training tasks, got {suites}")
        return [sorted(t for t in tasks if t.split("/")[0] == s) for s in suites]
    if not 2 <= parts <= len(tasks):
        raise ValueError(f"cv: parts must be between 2 and the {len(tasks)} training tasks, got {parts}")
    out: list[list[str]] = [[] for _ in range(parts)]
    i = 0
    for suite in sorted({t.split("/")[0] for t in tasks}):
        ts = sorted(t for t in tasks if t.split("/")[0] == suite)
        random.Random(f"cv:{seed}:{suite}").shuffle(ts)
        for t in ts:
            out[i % parts].append(t)
            i += 1
    return [sorted(p) for p in out]


def fit_span(grids, target, fit_on) -> tuple:
    """The affine span of `grids` (N, T, r, W) fitted to `target` (T, r, W) on the entries
    `fit_on` (bool, broadcast to (T, r, W)): mean + sum_i w_i (G_i - mean), w by least squares on
    those entries, applied to every entry. -> (grid (T, r, W), w (N,), r2): r2 = 1 - |target -
    grid|^2 / |target - mean|^2 on the fitted entries, the share of the target's departure from
    the training mean that the span carries."""
    import torch

    m = fit_on.bool().expand_as(target)
    g, y = grids.double(), target.double()
    mean = g.mean(0)
    d = (g - mean)[:, m].T  # (P, N)
    w = torch.linalg.lstsq(d, (y - mean)[m][:, None]).solution[:, 0]  # (N,)
    fit = mean + torch.einsum("n,ntrw->trw", w, g - mean)
    den = float((y - mean)[m].square().sum())
    r2 = 1 - float((y - fit)[m].square().sum()) / den if den > 0 else 1.0
    return fit.float(), w.float(), r2


def b_entries(md):
    """(T, r, W) bool: the meta-dataset's valid entries of B tokens."""
    import torch

    rows = torch.zeros(md.plan.total_tokens, dtype=torch.bool)
    for side in md.plan.sides:
        if side.ab == "B":
            rows[side.offset : side.offset + side.chunks] = True
    return md.mask.bool() & rows[:, None, None]


def train_twin(backbone, task: str, artifacts: Path, options, seed: int, out: Path) -> Path:
    """A second expert of `task`, trained like artifacts/experts/<task> (the steps, loop settings
    and LoRA its expert.json records; the data options, image shift and episodes, of `options`, a
    PolicyTrainConfig) with training seed `seed`, under out (kept: a rerun reuses it). -> its
    adapter folder."""
    from wizard_core.experts import train_expert
    from wizard_core.lora import LoraSettings
    from wizard_core.train import TrainConfig

    if (out / "expert.json").is_file():
        return out / "adapter"
    src = artifacts / "experts" / task / "expert.json"
    if not src.is_file():
        raise ValueError(f"cv: twin of {task}: {src} is missing (the experts stage writes it), so the expert's "
                         "recipe is unknown")
    info = json.loads(src.read_text())
    if info["train"]["seed"] == seed:
        raise ValueError(f"cv: the twin seed {seed} is {task}'s expert's own seed ({src}); pick another")
    cfg = replace(options, train=TrainConfig(**{**info["train"], "seed": seed, "checkpoint_every": 0}),
                  epochs=None, min_steps=0)
    init = None
    if info.get("init"):  # the expert started from its scene's adapter: so does its twin
        from wizard_core.experts.scene import scene_init_for
        from wizard_core.io.digest import adapter_digest

        init = scene_init_for(artifacts / "scene_init", task.split("/")[0])
        if init is None or adapter_digest(init) != info["init"]["hash"]:
            raise ValueError(f"cv: twin of {task}: its expert started from the scene adapter {info['init']['adapter']} "
                             f"(hash {info['init']['hash']}), which {artifacts / 'scene_init'} no longer holds")
    train_expert(backbone, LoraSettings(**info["lora"]), task, artifacts / "demos" / task.split("/")[0], out, cfg,
                 progress=False, offline=False, init=init)
    return out / "adapter"


def adapter_grid(plan, adapter: Path):
    """(T, r, W) token grid of a PEFT adapter folder."""
    from safetensors.torch import load_file

    from wizard_core.tokenize import tokenize

    return tokenize(plan, load_file(str(adapter / "adapter_model.safetensors")), str(adapter)).tokens


def load_recipe(path: Path) -> dict:
    """A params file's meta-network sections, as configs."""
    from wizard_core.io.config import load_params, load_section
    from wizard_core.metadataset import EvidenceConfig
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.train import TrainConfig

    p = load_params(path)
    return {"metanet": load_section(MetaNetConfig, "metanet", p), "loss": load_section(LossConfig, "loss", p),
            "train": load_section(TrainConfig, "train_meta", p), "evidence": load_section(EvidenceConfig, "evidence", p)}


def run_cv(fold: str, artifacts: Path, recipes: dict[str, Path], out: Path, parts: int = 4, seed: int = 0,
           bandwidths: tuple[float, ...] = (1.0,), progress: bool = True, by_suite: bool = False,
           ridges: tuple[float, ...] = (), oracle: bool = False, leave_out: tuple[str, ...] = (),
           twin_seed: int | None = None, twin_options=None,
           kernel_slices: tuple[str, ...] = ("both",)) -> dict:
    """`artifacts`: a built pipeline (backbone, demos, experts, metadataset); `recipes`: name -> params
    file; `twin_seed`: add the expert-seed<s> row (see `train_twin`, with `twin_options`);
    `kernel_slices`: the evidence slices the kernel rows read (a row per slice, suffixed `:<slice>`
    except for `both`). -> the cv.json record (also written to `out`)."""
    import torch

    from wizard_core.backbone import load_backbone
    from wizard_core.experts import offline_action_error
    from wizard_core.experts.scene import check_scene_init
    from wizard_core.io.atomic import atomic_write_text
    from wizard_core.lora import load_merged
    from wizard_core.metadataset.loader import EvidenceConfig, MetaDataset
    from wizard_core.metanet.anchor import KernelAnchor
    from wizard_core.metanet.generate import AdapterTemplate, adapter_settings, generate_state
    from wizard_core.metanet.loss import ScaleStats
    from wizard_core.metanet.ridge import KernelRidge
    from wizard_core.metanet.train import fit_metanet
    from wizard_core.metanet.weightspace import compare
    from wizard_core.tokenize import detokenize

    for sl in kernel_slices:
        EvidenceConfig(slice=sl)  # names a bad slice before anything trains
    if twin_seed is not None and twin_options is None:
        raise ValueError("cv: twin_seed needs twin_options (the experts' data options, a PolicyTrainConfig)")
    bad = [s for s in leave_out if s not in ALL_SUITES or s in EVAL_SUITES]
    if bad:
        raise ValueError(f"cv: leave_out names meta-training-only suites (of {[s for s in ALL_SUITES if s not in EVAL_SUITES]}), "
                         f"got {bad}")
    md = MetaDataset(artifacts / "metadataset")
    rows = md.rows(fold, "train")
    experts = artifacts / "experts"
    tasks = sorted({r["task_id"] for r in rows if r["task_id"].split("/")[0] not in leave_out
                    and (experts / r["task_id"] / "adapter" / "adapter_model.safetensors").is_file()})
    assert not any(is_heldout(fold, t) for t in tasks)
    meta = [t for t in tasks if t.split("/")[0] not in EVAL_SUITES]  # train in every part, never scored
    split = cv_parts([t for t in tasks if t not in meta], parts, seed, by_suite)
    loaded = {name: load_recipe(p) for name, p in recipes.items()}
    for name, r in loaded.items():
        if r["metanet"].shrink != "none":
            raise ValueError(f"cv: recipe {name} ({recipes[name]}) uses metanet.shrink: {r['metanet'].shrink}; "
                             "cross-validate it with shrink: none (the inner fold is a cross-validation of its own)")
    out.mkdir(parents=True, exist_ok=True)
    rec_path = out / "cv.json"
    rec = json.loads(rec_path.read_text()) if rec_path.is_file() else {}
    if rec and (rec.get("fold"), rec.get("parts")) != (fold, split):
        raise ValueError(f"{rec_path} is a cross-validation of another fold or split; use another --out")
    if rec and rec.get("meta_tasks", []) != meta:
        raise ValueError(f"{rec_path} was trained with other meta-training tasks ({len(rec.get('meta_tasks', []))}, "
                         f"now {len(meta)}); use another --out")
    rec = rec or {"fold": fold, "parts": split, "seed": seed, "by_suite": by_suite, "meta_tasks": meta, "errors": {}}
    rec["left_out_suites"] = sorted(leave_out)
    rec["recipes"] = {n: {k: asdict(v) for k, v in r.items()} for n, r in loaded.items()}
    errors = rec["errors"]
    bb = load_backbone(artifacts / "backbone")
    pre, post = bb.make_processors()
    template = AdapterTemplate(bb.policy, adapter_settings(md))
    crit = md.criterion(fold)
    stats = ScaleStats(crit["scale_mean"], crit["scale_std"])
    ev0 = EvidenceConfig(noise=0.0)

    def done(row: str, task: str) -> bool:
        return task in errors.get(row, {})

    def score(row: str | None, task: str, adapter: Path | None, split: str = "heldout") -> float:
        """The offline action error of `adapter` (None: the base) on the task's `split` episodes,
        saved under `row` (None: the caller keeps it)."""
        policy = bb.policy if adapter is None else load_merged(bb.policy, adapter)
        e = offline_action_error(policy, pre, post, artifacts / "demos" / task.split("/")[0], task,
                                 split=split)["action_error"]
        if row is None:
            return e
        errors.setdefault(row, {})[task] = e
        atomic_write_text(rec_path, json.dumps(rec, indent=1))
        if progress:
            print(f"cv {fold} {row:<16} {task} {e:.4f}", flush=True)
        return e

    with tempfile.TemporaryDirectory(prefix="wizard-cv-") as tmp:
        tmp = Path(tmp)
        for k, left in enumerate(split):
            left_set = set(left)  # with the synthetic tasks whose scene only the part and the fold's held-out have
            check_scene_init(artifacts / "scene_init", fold, left_set)
            train_rows = [r for r in rows if r["task_id"] in tasks and trains_beside(fold, r["task_id"], left_set)]
            train_tasks = sorted({r["task_id"] for r in train_rows})
            kernels = {}  # row -> (predictor, the evidence it reads)
            for sl in kernel_slices:
                sfx = "" if sl == "both" else f":{sl}"
                names = [f"kernel-mean@{c:g}{sfx}" for c in bandwidths] + [
                    f"kernel-ridge@{c:g}/{lam:g}{sfx}" for c in bandwidths for lam in ridges]
                if len(train_tasks) < 2 or all(done(row, t) for row in names for t in left):  # a kernel needs two
                    continue
                ev = EvidenceConfig(slice=sl, noise=0.0)
                fitted = KernelAnchor.fit(md, train_rows, ev, 1.0)  # the grids read once, rescaled per bandwidth
                for c in bandwidths:
                    kernels[f"kernel-mean@{c:g}{sfx}"] = (
                        KernelAnchor(fitted.keys, fitted.grids, c * fitted.sigma, fitted.tasks), ev)
                    for lam in ridges:
                        kernels[f"kernel-ridge@{c:g}/{lam:g}{sfx}"] = (
                            KernelRidge(fitted.keys, fitted.grids, c * fitted.sigma, lam), ev)
            spans = None  # with `oracle`: the part's training grids and the left-out tasks' own, read once
            if oracle and len(train_tasks) > 1 and not all(done("oracle-span", t) for t in left):
                spans = KernelAnchor.fit(md, train_rows + [r for r in rows if r["task_id"] in left_set], ev0, 1.0)
            means: dict[str, Path] = {}  # averaged once per part: "*" all its training tasks, else one suite's
            for t in left:
                if not done("base", t):
                    score("base", t, None)
                if not done("expert", t):
                    score("expert", t, experts / t / "adapter")
                twin_row = f"expert-seed{twin_seed}"
                if twin_seed is not None and not done(twin_row, t):
                    twin = train_twin(bb, t, artifacts, twin_options, twin_seed, out / f"twins-seed{twin_seed}" / t)
                    rec.setdefault("twins", {})[t] = compare(md.plan, adapter_grid(md.plan, twin),
                                                             adapter_grid(md.plan, experts / t / "adapter"), md.mask)
                    score(twin_row, t, twin)
                if not done("mean-adapter", t):
                    score("mean-adapter", t, _mean_of(means, "*", train_tasks, experts, tmp / "mean" / str(k)))
                suite = t.split("/")[0]
                same = [u for u in train_tasks if parent_suite(u.split("/")[0]) == suite]  # synthetic ones included
                if same and not done("suite-mean", t):
                    score("suite-mean", t, _mean_of(means, suite, same, experts, tmp / "mean" / str(k)))
                # one sibling, picked on the held-out episodes (oracle) or the training ones (oracle_train),
                # scored on the held-out ones
                for key, row, split in (("oracle", "oracle-sibling", "heldout"),
                                        ("oracle_train", "oracle-sibling:train", "train")):
                    if not (oracle and same) or done(row, t):
                        continue
                    detail = rec.setdefault(key, {}).setdefault(t, {})
                    for u in same:
                        if u not in detail:
                            detail[u] = score(None, t, experts / u / "adapter", split)
                            atomic_write_text(rec_path, json.dumps(rec, indent=1))
                    best = min(same, key=detail.__getitem__)
                    errors.setdefault(row, {})[t] = rec["oracle"][t][best]
                    if progress:
                        print(f"cv {fold} {row:<16} {t} {rec['oracle'][t][best]:.4f} ({best})", flush=True)
                    atomic_write_text(rec_path, json.dumps(rec, indent=1))
                if spans is not None and not done("oracle-span", t):
                    idx = [spans.tasks.index(u) for u in train_tasks]
                    grid, w, r2 = fit_span(spans.grids[idx], spans.grids[spans.tasks.index(t)], b_entries(md))
                    weights = dict(zip(train_tasks, w.tolist(), strict=True))
                    rec.setdefault("oracle_span", {})[t] = {"r2_b": r2, "weights": weights}
                    score("oracle-span", t, template.write(detokenize(md.plan, grid * md.mask), tmp / "span" / t))
                for row, (predict, ev) in kernels.items():
                    if not done(row, t):
                        z = md.task_embedding(t, ev, pool_tasks=train_tasks)
                        grid = predict(z[None].float())[0] * md.mask
                        score(row, t, template.write(detokenize(md.plan, grid), tmp / row.replace("/", "_") / t))
            for name, r in loaded.items():
                if all(done(name, t) for t in left):
                    continue
                cfg = r["metanet"].resolved(embed_dim=md.task_embedding(train_tasks[0], ev0).shape[-1],
                                            tokens=md.plan.total_tokens, height=md.plan.rank, width=md.plan.width)
                torch.manual_seed(r["train"].seed)
                net, target, _ = fit_metanet(md, train_rows, cfg, r["loss"], replace(r["train"], checkpoint_every=0),
                                             r["evidence"], tmp / name / str(k), f"cv {name} part {k + 1}/{parts}",
                                             {"cv": k, "left_out": left}, stats, crit,
                                             (bb, artifacts / "demos") if r["loss"].functional else None, progress)
                ev = replace(r["evidence"], noise=0.0)
                for t in left:
                    z = md.task_embedding(t, ev, pool_tasks=train_tasks)
                    score(name, t, template.write(generate_state(net, target, md.plan, z), tmp / name / t))
    rec["summary"] = summarize_cv(errors)
    atomic_write_text(rec_path, json.dumps(rec, indent=1))
    return rec


def _mean_of(cache: dict[str, Path], key: str, tasks: list[str], experts: Path, out: Path) -> Path:
    """The mean adapter of `tasks`' experts, written under out/key once and then reused."""
    from wizard_core.evaluate.baselines import average_adapters

    if key not in cache:
        cache[key] = average_adapters([experts / t / "adapter" for t in tasks], out / key,
                                      {"generator": "mean-adapter" if key == "*" else "suite-mean"})
    return cache[key]


def summarize_cv(errors: dict[str, dict[str, float]]) -> dict:
    """The ladder's summary per row (mean error, mean per-task gain, gain of means, over the tasks
    the row scored: suite-mean skips a suite with no other training task), with the standard error
    of the mean gain and the number of tasks where the row beats the base."""
    from wizard_core.evaluate.ladder import summarize

    out = summarize(errors)
    base, expert = errors.get("base", {}), errors.get("expert", {})
    for r, s in out.items():
        per = errors[r]
        g = [(base[t] - per[t]) / (base[t] - expert[t]) for t in per if t in base and t in expert and base[t] > expert[t]]
        s["gain_se"] = statistics.stdev(g) / len(g) ** 0.5 if len(g) > 1 else None
        s["beats_base"] = sum(per[t] < base[t] for t in per if t in base)
    return out


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def render_cv(rec: dict) -> str:
    s = rec["summary"]
    lines = [f"# Cross-validation over the training tasks of fold `{rec['fold']}`", "",
             (f"One part per suite of the fold's {sum(len(p) for p in rec['parts'])} training tasks (each scored as a "
              "new suite)" if rec.get("by_suite") else
              f"{len(rec['parts'])} parts of the fold's {sum(len(p) for p in rec['parts'])} training tasks (seed "
              f"{rec['seed']})") + (f", each trained beside the {len(rec['meta_tasks'])} meta-training-only tasks"
                                    if rec.get("meta_tasks") else "") +
             (f" (without the suites {', '.join(rec['left_out_suites'])})" if rec.get("left_out_suites") else "") +
             "; offline action error on each left-out task's held-out demo episodes. "
             "gain = (base - x) / (base - expert): the mean over tasks whose expert beats the base (± its standard "
             "error), and the gain of the mean errors.", "",
             "| row | tasks | error | gain | ± se | gain of means | beats base |", "|---|---|---|---|---|---|---|"]
    order = sorted(s, key=lambda r: (r not in ("base", "expert"), r != "base", s[r]["error"]))
    for r in order:
        v = s[r]
        lines.append(f"| {r} | {v['tasks']} | {v['error']:.3f} | {_pct(v['gain'])} | {_pct(v.get('gain_se'))} | "
                     f"{_pct(v['gain_of_means'])} | {v.get('beats_base', '-')} |")
    if rec.get("twins"):
        cos = [f["dw_cosine"] for f in rec["twins"].values()]
        lines += ["", f"A second expert of each task (another seed; the expert-seed row) has a dW cosine to the expert of "
                      f"{statistics.mean(cos):.3f} on average ({min(cos):.3f} to {max(cos):.3f}, {len(cos)} tasks): "
                      "the spread of an independent rerun (the seed draws A0 too; experts that share A0, as the "
                      "pipeline's do, are closer)."]
    return "\n".join(lines) + "\n"
