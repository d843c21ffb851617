"""The `train_meta` stage: fit the meta-network on one fold's training rows (the three other
suites) with the App. E optimiser on the shared Accelerate loop; write weights, config,
training curve and reconstruction metrics on training and held-out tasks.

Output folder `metanet/<fold>/`: model.safetensors (+ scale statistics), config.json,
curve.csv, train_log.jsonl, metrics.json, checkpoint/ (for resume).
"""

from __future__ import annotations

import json
import random
from dataclasses import asdict
from pathlib import Path

import torch

from wizard_core.io.atomic import atomic_write_text
from wizard_core.metadataset.loader import EvidenceConfig, MetaDataset
from wizard_core.metanet.config import LossConfig, MetaNetConfig
from wizard_core.metanet.loss import ScaleStats, composite_loss, rescale
from wizard_core.metanet.model import MetaNetwork
from wizard_core.sim.libero_setup import FOLD_TO_SUITE
from wizard_core.train import TrainConfig, train

MODEL_FILE, CONFIG_FILE = "model.safetensors", "config.json"


def make_batch_fn(md: MetaDataset, rows: list[dict], ev: EvidenceConfig, batch_size: int, seed: int):
    """Deterministic in the step: batch k is items [k*B, (k+1)*B) of seeded epoch permutations."""
    mask = md.mask
    n = len(rows)
    from wizard_core.tokenize import normalize  # noqa: PLC0415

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
            toks.append(normalize(t, s, mask))
            scs.append(s)
        return torch.stack(zs), torch.stack(toks), torch.stack(scs)

    return batch_fn


def load_metanet(path: str | Path) -> tuple[MetaNetwork, ScaleStats, dict]:
    from safetensors.torch import load_file  # noqa: PLC0415

    from wizard_core.io.config import from_dict  # noqa: PLC0415

    path = Path(path)
    for f in (MODEL_FILE, CONFIG_FILE):
        if not (path / f).is_file():
            raise FileNotFoundError(f"meta-network checkpoint {path} has no {f}")
    info = json.loads((path / CONFIG_FILE).read_text())
    net = MetaNetwork(from_dict(MetaNetConfig, info["metanet"], where=f"{path / CONFIG_FILE}:metanet"))
    sd = load_file(str(path / MODEL_FILE))
    stats = ScaleStats(sd.pop("scale_stats.mean"), sd.pop("scale_stats.std"))
    net.load_state_dict(sd)
    net.eval()
    return net, stats, info


@torch.no_grad()
def reconstruction_metrics(net: MetaNetwork, stats: ScaleStats, md: MetaDataset, rows: list[dict],
                           ev: EvidenceConfig) -> dict:
    """Per task: generate from its evidence (first |S| episodes), compare with each of its
    snapshots: masked MSE of normalised tokens, cosine of the rescaled generation overall and
    per rulebook component."""
    from wizard_core.metanet.loss import masked_mse  # noqa: PLC0415
    from wizard_core.tokenize import normalize  # noqa: PLC0415

    net.eval()
    mask = md.mask
    plan = md.plan
    comp_of_token: list[str] = [""] * plan.total_tokens
    for s in plan.sides:
        module = s.key.rsplit(".lora_", 1)[0]
        for i in range(s.offset, s.offset + s.chunks):
            comp_of_token[i] = plan.components[module].pattern
    comps = sorted(set(comp_of_token))
    comp_idx = {c: torch.tensor([i for i, x in enumerate(comp_of_token) if x == c]) for c in comps}
    by_task: dict[str, list[dict]] = {}
    for r in rows:
        by_task.setdefault(r["task_id"], []).append(r)
    out = {}
    for task, trs in sorted(by_task.items()):
        z = md.task_embedding(task, EvidenceConfig(slice=ev.slice, averaging=ev.averaging, support=ev.support, noise=0.0))
        pt, ps = net(z[None])
        gen = rescale(pt, stats.destandardize(ps), mask)[0]  # (T, r, W)
        mses, coss, per = [], [], {c: [] for c in comps}
        for r in trs:
            t, s = md.read_row(r)
            mses.append(float(masked_mse(pt, normalize(t, s, mask)[None], mask)))
            coss.append(float(torch.nn.functional.cosine_similarity(gen[mask], t[mask], dim=0)))
            for c, idx in comp_idx.items():
                g, tt, m = gen[idx], t[idx], mask[idx]
                per[c].append(float(torch.nn.functional.cosine_similarity(g[m], tt[m], dim=0)))
        out[task] = {"mse": sum(mses) / len(mses), "cosine": sum(coss) / len(coss),
                     "cosine_per_component": {c: sum(v) / len(v) for c, v in per.items()}}
    summary = {"mse": sum(v["mse"] for v in out.values()) / len(out),
               "cosine": sum(v["cosine"] for v in out.values()) / len(out)}
    return {"summary": summary, "tasks": out}


def train_metanet(md_root: str | Path, fold: str, out_dir: str | Path, net_cfg: MetaNetConfig,
                  loss_cfg: LossConfig, train_cfg: TrainConfig, ev: EvidenceConfig, progress: bool = True,
                  extra_info: dict | None = None) -> dict:
    """`extra_info` (e.g. the backbone path and embed config, for `wizard adapt`) goes into config.json."""
    from safetensors.torch import save_file  # noqa: PLC0415

    out_dir = Path(out_dir)
    md = MetaDataset(md_root)
    rows = md.rows(fold, "train")
    held = md.rows(fold, "heldout")
    held_suite = FOLD_TO_SUITE[fold]
    if not rows:
        raise ValueError(f"fold {fold}: the meta-dataset has no training rows")
    assert all(r["suite"] != held_suite for r in rows)  # the guard the tests also check
    crit = md.criterion(fold)
    stats = ScaleStats(crit["scale_mean"], crit["scale_std"])
    z0 = md.task_embedding(rows[0]["task_id"], EvidenceConfig(**{**asdict(ev), "noise": 0.0}))
    cfg = net_cfg.resolved(embed_dim=z0.shape[-1], tokens=md.plan.total_tokens, height=md.plan.rank,
                           width=md.plan.width)
    torch.manual_seed(train_cfg.seed)
    net = MetaNetwork(cfg)
    mask = md.mask

    def loss_fn(model, batch):
        z, tok, sc = batch
        pt, ps = model(z)
        return composite_loss(loss_cfg, pt, ps, tok, sc, mask, stats, crit["criterion"])

    result = train(net, make_batch_fn(md, rows, ev, train_cfg.batch_size, train_cfg.seed), loss_fn, train_cfg,
                   out_dir, name=f"train_meta[{fold}]", progress=progress)
    net = getattr(net, "module", net)
    sd = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    sd["scale_stats.mean"], sd["scale_stats.std"] = stats.mean, stats.std
    save_file(sd, str(out_dir / MODEL_FILE))
    info = {"fold": fold, "heldout_suite": held_suite, "metanet": asdict(cfg), "loss": asdict(loss_cfg),
            "evidence": asdict(ev), "train": asdict(train_cfg), "metadataset": str(md_root),
            "metadataset_sha256": md.meta["sha256"], "parameters": net.num_parameters(),
            "train_rows": len(rows), "train_tasks": sorted({r["task_id"] for r in rows}), **(extra_info or {})}
    atomic_write_text(out_dir / CONFIG_FILE, json.dumps(info, indent=1))
    curve = "step,loss,lr," + ",".join(k for k in ("mse", "scale", "cos")) + "\n"
    for rec in result.curve:
        curve += f"{rec['step']},{rec['loss']},{rec['lr']}," + ",".join(str(rec.get(k, "")) for k in ("mse", "scale", "cos")) + "\n"
    atomic_write_text(out_dir / "curve.csv", curve)
    net.eval()
    metrics = {"fold": fold, "final_loss": result.final_loss, "train_seconds": result.seconds,
               "train": reconstruction_metrics(net, stats, md, rows, ev)["summary"],
               "heldout": reconstruction_metrics(net, stats, md, held, ev) if held else None}
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=1))
    return metrics
