"""The `train_meta` stage: fit the meta-network on one fold's training rows (every task the
fold does not hold out) with the App. E optimiser on the shared Accelerate loop; write weights, config,
training curve and reconstruction metrics on training and held-out tasks.

Output folder `metanet/<fold>/`: model.safetensors (+ scale statistics), config.json,
curve.csv, train_log.jsonl, metrics.json (with `metanet.shrink: inner`, the inner fold's
choice under `shrink`), checkpoint/ (for resume).
"""

from __future__ import annotations

import hashlib
import json
import os
import random
from dataclasses import asdict
from pathlib import Path

import torch

from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.folds import FOLD_TO_SUITE, heldout_task_ids, is_heldout
from wizard_core.metadataset.loader import EvidenceConfig, MetaDataset
from wizard_core.metanet.anchor import KernelAnchor
from wizard_core.metanet.config import LossConfig, MetaNetConfig
from wizard_core.metanet.loss import ScaleStats
from wizard_core.metanet.model import MetaNetwork
from wizard_core.metanet.targets import ChunkTarget, ResidualTarget
from wizard_core.train import TrainConfig, train

MODEL_FILE, CONFIG_FILE = "model.safetensors", "config.json"


def make_batch_fn(md: MetaDataset, rows: list[dict], ev: EvidenceConfig, batch_size: int, seed: int):
    """Deterministic in the step: batch k is items [k*B, (k+1)*B) of seeded epoch permutations.
    A batch is (z (B, S, D), raw tokens (B, T, r, W), scales (B, T, 2), task ids, step)."""
    n = len(rows)
    train_tasks = sorted({r["task_id"] for r in rows})

    def batch_fn(step: int, rank: int, world: int):
        items = []
        for i in range(step * batch_size, (step + 1) * batch_size):
            epoch, pos = divmod(i, n)
            perm = list(range(n))
            random.Random(f"{seed}:{epoch}").shuffle(perm)
            items.append(rows[perm[pos]])
        items = items[rank::world]
        rng = random.Random(f"{seed}:z:{step}:{rank}")
        zs, toks, scs = [], [], []
        for r in items:
            t, s = md.read_row(r)
            z = md.task_embedding(r["task_id"], ev, rng, pool_tasks=train_tasks)
            if ev.noise:
                g = torch.Generator().manual_seed(rng.getrandbits(31))
                z = z + ev.noise * torch.randn(z.shape, generator=g)
            zs.append(z)
            toks.append(t)
            scs.append(s)
        return torch.stack(zs), torch.stack(toks), torch.stack(scs), [r["task_id"] for r in items], step

    return batch_fn


def save_metanet(out_dir: Path, sd: dict[str, torch.Tensor], info: dict) -> None:
    """config.json, then model.safetensors (each atomic), the model carrying the config's sha256:
    `load_metanet` refuses a pair from different runs (e.g. a run killed between the writes)."""
    from wizard_core.io.tensors import save_file

    text = json.dumps(info, indent=1)
    atomic_write_text(out_dir / CONFIG_FILE, text)
    tmp = out_dir / f".{MODEL_FILE}.tmp"
    save_file(sd, str(tmp), metadata={"config_sha256": hashlib.sha256(text.encode()).hexdigest()})
    os.replace(tmp, out_dir / MODEL_FILE)


def load_metanet(path: str | Path, mask: torch.Tensor | None = None):
    """-> (network, target, config.json). `mask`: the token plan's (T, r, W) validity mask (else
    the meta-dataset's recorded in config.json)."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    from wizard_core.io.config import from_dict
    from wizard_core.metanet.targets import target_from_state

    path = Path(path)
    for f in (MODEL_FILE, CONFIG_FILE):
        if not (path / f).is_file():
            raise FileNotFoundError(f"meta-network checkpoint {path} has no {f}")
    text = (path / CONFIG_FILE).read_text()
    with safe_open(str(path / MODEL_FILE), "pt") as f:
        recorded = (f.metadata() or {}).get("config_sha256")
    if recorded != hashlib.sha256(text.encode()).hexdigest():
        raise ValueError(f"meta-network checkpoint {path}: {MODEL_FILE} was not written with this {CONFIG_FILE} "
                         f"(config_sha256 {recorded or 'missing'}); the two come from different runs: retrain it")
    info = json.loads(text)
    cfg = from_dict(MetaNetConfig, info["metanet"], where=f"{path / CONFIG_FILE}:metanet")
    net = MetaNetwork(cfg)
    sd = load_file(str(path / MODEL_FILE))
    if mask is None:
        from wizard_core.metanet.bundle import load_bundle

        mask = load_bundle(path).mask
    target = target_from_state(cfg, sd, mask, str(path / MODEL_FILE), info.get("train_tasks"))
    net.load_state_dict(sd)
    net.eval()
    return net, target, info


def _task_rows(rows: list[dict]) -> dict[str, list[dict]]:
    by_task: dict[str, list[dict]] = {}
    for r in rows:
        by_task.setdefault(r["task_id"], []).append(r)
    return dict(sorted(by_task.items()))


@torch.no_grad()
def generated_grid(net: MetaNetwork, target, md: MetaDataset, task: str, ev: EvidenceConfig,
                   train_tasks: list[str]) -> torch.Tensor:
    """The raw (T, r, W) grid the meta-network generates from a task's evidence (no noise);
    dataset-level averaging pools the evidence of the fold's training tasks only."""
    net.eval()
    z = md.task_embedding(task, EvidenceConfig(slice=ev.slice, averaging=ev.averaging, support=ev.support, noise=0.0),
                          pool_tasks=train_tasks)
    pt, ps = net(z[None].float())
    return target.decode(pt, ps, z[None].float())[0]


@torch.no_grad()
def reconstruction_metrics(net: MetaNetwork, target, md: MetaDataset, rows: list[dict], ev: EvidenceConfig,
                           mean_grid: torch.Tensor, train_tasks: list[str]) -> dict:
    """Per task: the generated adapter against each of the task's snapshots in weight space
    (`weightspace.compare`), with two references scored the same way: `no_op` (the expert's
    own A with B = 0, i.e. the base policy) and `mean` (the fold's mean training adapter)."""
    from wizard_core.metanet import weightspace as ws

    plan, mask = md.plan, md.mask
    out = {}
    for task, trs in _task_rows(rows).items():
        gen = generated_grid(net, target, md, task, ev, train_tasks)
        figs = {"wizard": [], "no_op": [], "mean": []}
        for r in trs:
            t, _ = md.read_row(r)
            figs["wizard"].append(ws.compare(plan, gen, t, mask))
            figs["no_op"].append(ws.compare(plan, ws.no_op_grid(plan, t), t, mask))
            figs["mean"].append(ws.compare(plan, mean_grid, t, mask))
        out[task] = {k: ws.average(v) for k, v in figs.items()}
    summary = {k: ws.average([v[k] for v in out.values()]) for k in ("wizard", "no_op", "mean")}
    return {"summary": summary, "tasks": out}


def expert_spread(md: MetaDataset, rows: list[dict]) -> dict:
    """How different the targets are: mean pairwise dW cosine between different tasks' last
    snapshots, and within each task among its snapshots (averaged over tasks)."""
    from wizard_core.metanet import weightspace as ws

    by_task = _task_rows(rows)
    last = [md.read_row(max(trs, key=lambda r: r["step"]))[0] for trs in by_task.values()]
    within = [ws.pairwise_dw_cosine(md.plan, [md.read_row(r)[0] for r in trs]) for trs in by_task.values() if len(trs) > 1]
    return {"between_tasks_dw_cosine": ws.pairwise_dw_cosine(md.plan, last),
            "within_task_dw_cosine": sum(within) / len(within) if within else float("nan"), "tasks": len(by_task)}


def mean_training_grid(md: MetaDataset, rows: list[dict]) -> torch.Tensor:
    """The fold's mean training adapter as a grid: the mean of every training row (each task
    has the same number of snapshots, so tasks weigh alike)."""
    acc = None
    for r in rows:
        t = md.read_row(r)[0].double()
        acc = t if acc is None else acc + t
    return (acc / len(rows)).float()


def embedding_separation(md: MetaDataset, ev: EvidenceConfig) -> dict:
    """Within-task against between-task distances of the evidence embeddings (sliced as the
    meta-network reads them): how well z tells tasks apart."""
    rows_by_task: dict[str, list[int]] = {}
    for r in md.evidence_index:
        rows_by_task.setdefault(r["task_id"], []).append(r["row"])
    z = md.slice_embedding(md.evidence, ev.slice).flatten(1).double()  # (N, L*D)
    within = []
    tasks = sorted(rows_by_task)
    means = torch.stack([z[rows_by_task[t]].mean(0) for t in tasks])
    for t in tasks:
        idx = rows_by_task[t]
        for i in range(len(idx)):
            for j in range(i + 1, len(idx)):
                within.append(float((z[idx[i]] - z[idx[j]]).norm()))
    d = torch.cdist(means, means)
    iu = torch.triu_indices(len(tasks), len(tasks), 1)
    between = d[iu[0], iu[1]]
    centred = means - means.mean(0)
    cos = torch.nn.functional.cosine_similarity(centred[:, None], centred[None], dim=-1)[iu[0], iu[1]]
    return {"within_task_distance": sum(within) / len(within) if within else None,
            "between_task_distance": float(between.mean()), "min_between_task_distance": float(between.min()),
            "mean_centred_cosine": float(cos.mean()), "tasks": len(tasks),
            "noise_norm": ev.noise * z.shape[1] ** 0.5}


def fit_metanet(md: MetaDataset, rows: list[dict], cfg: MetaNetConfig, loss_cfg: LossConfig, train_cfg: TrainConfig,
                ev: EvidenceConfig, out_dir: Path, name: str, fingerprint: dict, stats: ScaleStats, crit: dict,
                policy_data: tuple | None = None, progress: bool = True):
    """A fresh meta-network (resolved `cfg`) trained on `rows` in `out_dir` (resumable there) ->
    (network in eval mode, its target, the loop's result)."""
    torch.manual_seed(train_cfg.seed)
    net = MetaNetwork(cfg)
    train_tasks = sorted({r["task_id"] for r in rows})
    if cfg.target == "residual" and cfg.anchor == "kernel":
        target = ResidualTarget.fit((), md.plan, md.mask, cfg.predict, KernelAnchor.fit(md, rows, ev, cfg.bandwidth))
    elif cfg.target == "residual":
        target = ResidualTarget.fit((md.read_row(r)[0] for r in rows), md.plan, md.mask, cfg.predict)
    else:
        target = ChunkTarget(stats, md.mask, cfg.rescale, crit["criterion"] if loss_cfg.criterion_weight else None)

    functional = None
    if loss_cfg.functional:
        if policy_data is None:
            raise ValueError("loss.functional > 0 needs the backbone and the demos (policy_data)")
        from wizard_core.metanet.functional import FunctionalTerm

        bb, demos_root = policy_data
        functional = FunctionalTerm(bb, demos_root, train_tasks, md.plan, float(md.meta["lora"]["alpha"]),
                                    loss_cfg.functional_batch, train_cfg.seed)

    def loss_fn(model, batch):
        z, tok, sc, tasks, step = batch
        pt, ps = model(z)
        weights = loss_cfg.mse or loss_cfg.scale or loss_cfg.cos
        total, parts = target.loss(loss_cfg, pt, ps, tok, sc, z=z, tasks=tasks) if weights else (pt.new_zeros(()), {})
        if functional is not None:
            k = min(loss_cfg.functional_tasks, len(tasks))
            fm = functional(target.decode(pt[:k], ps[:k], z[:k], tasks[:k]), tasks[:k], step)
            parts["functional"] = float(fm.detach())
            total = total + loss_cfg.functional * fm
        return total, parts

    result = train(net, make_batch_fn(md, rows, ev, train_cfg.batch_size, train_cfg.seed), loss_fn, train_cfg,
                   out_dir, name=name, progress=progress,
                   fingerprint={**fingerprint, "metanet": asdict(cfg), "loss": asdict(loss_cfg), "evidence": asdict(ev),
                                "metadataset": md.meta["sha256"], "rows": [r["sha256"] for r in rows],
                                "policy": functional.digest() if functional is not None else None})
    net = getattr(net, "module", net)
    net.eval()
    return net, target, result


def run_train_meta(md_root: str | Path, fold: str, out_dir: str | Path, net_cfg: MetaNetConfig,
                  loss_cfg: LossConfig, train_cfg: TrainConfig, ev: EvidenceConfig, progress: bool = True,
                  extra_info: dict | None = None, policy_data: tuple | None = None) -> dict:
    """`extra_info` (e.g. the backbone path and embed config, for `wizard adapt`) goes into config.json.
    `policy_data`: (backbone, demos root) for the functional term and the inner fold's scoring, needed when
    `loss.functional` > 0 or `metanet.shrink` is not `none`."""
    out_dir = Path(out_dir)
    md = MetaDataset(md_root)
    rows = md.rows(fold, "train")
    held = md.rows(fold, "heldout")
    held_suite = FOLD_TO_SUITE.get(fold)  # None for the `tasks` fold
    if not rows:
        raise ValueError(f"fold {fold}: the meta-dataset has no training rows")
    assert not any(is_heldout(fold, r["task_id"]) for r in rows)  # the guard the tests also check
    crit = md.criterion(fold)
    stats = ScaleStats(crit["scale_mean"], crit["scale_std"])
    z0 = md.task_embedding(rows[0]["task_id"], EvidenceConfig(**{**asdict(ev), "noise": 0.0}))
    cfg = net_cfg.resolved(embed_dim=z0.shape[-1], tokens=md.plan.total_tokens, height=md.plan.rank,
                           width=md.plan.width)
    mean_grid = mean_training_grid(md, rows)
    train_tasks = sorted({r["task_id"] for r in rows})
    net, target, result = fit_metanet(md, rows, cfg, loss_cfg, train_cfg, ev, out_dir, f"train_meta[{fold}]",
                                      {"fold": fold}, stats, crit, policy_data, progress)
    shrink = None
    if cfg.shrink == "inner":
        from wizard_core.metanet.shrink import choose_shrink
        from wizard_core.metanet.targets import Shrunk

        shrink = choose_shrink(md, fold, rows, cfg, loss_cfg, train_cfg, ev, stats, crit, policy_data,
                               out_dir / ".shrink.work", progress)
        target = Shrunk(target, mean_grid, shrink["lambda"], 1.0 if shrink["adapt"] else 0.0)
    sd = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    sd["scale_stats.mean"], sd["scale_stats.std"] = stats.mean, stats.std
    if cfg.target == "residual" or cfg.shrink != "none":
        sd.update(target.state())
    info = {"fold": fold, "heldout_suite": held_suite, "heldout_tasks": heldout_task_ids(fold), "metanet": asdict(cfg),
            "loss": asdict(loss_cfg),
            "evidence": asdict(ev), "train": asdict(train_cfg), "metadataset": str(md_root),
            "metadataset_sha256": md.meta["sha256"], "parameters": net.num_parameters(),
            "train_rows": len(rows), "train_tasks": train_tasks, **(extra_info or {})}
    from wizard_core.metanet.bundle import write_bundle

    write_bundle(out_dir, md, train_tasks, (extra_info or {}).get("backbone"))
    save_metanet(out_dir, sd, info)
    terms = ("mse", "scale", "cos", "functional")
    curve = "step,loss,lr," + ",".join(terms) + "\n"
    for rec in result.curve:
        curve += f"{rec['step']},{rec['loss']},{rec['lr']}," + ",".join(str(rec.get(k, "")) for k in terms) + "\n"
    atomic_write_text(out_dir / "curve.csv", curve)
    net.eval()
    metrics = {"fold": fold, "final_loss": result.final_loss, "train_seconds": result.seconds,
               "train": reconstruction_metrics(net, target, md, rows, ev, mean_grid, train_tasks),
               "heldout": reconstruction_metrics(net, target, md, held, ev, mean_grid, train_tasks) if held else None,
               "expert_spread": {"train": expert_spread(md, rows), "heldout": expert_spread(md, held) if held else None},
               "embedding_separation": embedding_separation(md, ev), "shrink": shrink}
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=1))
    return metrics
