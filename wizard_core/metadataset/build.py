"""The `metadataset` stage: expert snapshots -> token grids + scales (+ mask), task evidence
embeddings, a parquet index and the per-fold criterion weights.

Output folder (written atomically):
  index.parquet              row, task_id, suite, step, split ("heldout:<folds>": the folds that
                             hold this task out, else "train"), train_folds, shard, offset, sha256, source
  index.json                 HF-style: {"metadata": {...}, "weight_map": {"row-000000": shard}}
  tokens-XXXXX-of-YYYYY.safetensors   tokens (n, T, r, W) raw float32, scales (n, T, 2)
  mask.safetensors           valid (T, W) bool: columns in use per token (rows all valid)
  evidence.safetensors + evidence.parquet   every evidence embedding (N, L, D) and its task
  rulebook.json, plan.json   the rulebook used and the resulting token plan
  criterion-<fold>.safetensors  criterion (T, r, W), scale_mean / scale_std (T, 2): statistics
                             of that fold's *training* rows only
  meta.json                  layout of the embeddings, shapes, folds, content hash
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch

from wizard_core.io.atomic import atomic_dir
from wizard_core.io.folds import ALL_SUITES, EVAL_SUITES, FOLDS, TASKS_FOLD, is_heldout
from wizard_core.io.progress import progress_bar
from wizard_core.tokenize import TokenPlan, normalize, token_mask, tokenize
from wizard_core.tokenize.rulebook import TokenizeError

SNAPSHOT_INDEX = "index.json"


@dataclass
class MetaDatasetConfig:
    rows_per_shard: int = 64
    folds: list[str] | None = None  # default: all four

    def __post_init__(self):
        if self.rows_per_shard <= 0:
            raise ValueError(f"metadataset.rows_per_shard must be positive, got {self.rows_per_shard}")
        bad = [f for f in (self.folds or []) if f not in FOLDS]
        if bad:
            raise ValueError(f"unknown fold(s) {bad}; known: {list(FOLDS)}")


def list_snapshots(snapshots_root: str | Path) -> list[dict]:
    """Every snapshot under `<root>/<suite>/<NN>/index.json`, sorted by task and step."""
    root = Path(snapshots_root)
    out = []
    for idx in sorted(root.glob(f"*/*/{SNAPSHOT_INDEX}")):
        suite, nn = idx.parent.parent.name, idx.parent.name
        if suite not in ALL_SUITES or not (nn.isdigit() and len(nn) == 2):  # leftovers: .tmp folders, copies
            print(f"metadataset: skipping {idx.parent} (not <suite>/<NN>)", flush=True)
            continue
        info = json.loads(idx.read_text())
        if info.get("task_id") != f"{suite}/{nn}":
            raise TokenizeError(f"{idx}: records task {info.get('task_id')!r}, but lies under {suite}/{nn}")
        for s in info["snapshots"]:
            out.append({"task_id": info["task_id"], "suite": info["task_id"].split("/")[0],
                        "step": int(s["step"]), "file": str(idx.parent / s["file"])})
    if not out:
        raise FileNotFoundError(f"no snapshots under {root} (expected <suite>/<NN>/{SNAPSHOT_INDEX})")
    return sorted(out, key=lambda r: (r["task_id"], r["step"]))


def rulebook_for(backbone) -> str:
    """The rulebook of a loaded backbone: the paper's for the real pi0.5, derived for the tiny."""
    return "tiny" if backbone.meta.get("kind") == "tiny" else "pi05"


def run_metadataset(backbone_dir: Path, snapshots_root: Path, embeddings_root: Path, out: Path,
                         cfg: MetaDatasetConfig, lora) -> dict:
    """The metadataset stage: every snapshot under `snapshots_root`, tokenized with the rulebook of
    the backbone at `backbone_dir` (rank and target modules from `lora`), joined with the evidence
    of every suite folder under `embeddings_root` that holds embeddings (hidden leftovers
    skipped) -> out."""
    from dataclasses import asdict

    from wizard_core.backbone import load_backbone
    from wizard_core.tokenize.plans import plan_for_model

    bb = load_backbone(backbone_dir)
    plan = plan_for_model(bb.policy, lora.rank, rulebook_for(bb), lora.targets)
    dirs = sorted(p for p in Path(embeddings_root).iterdir() if p.name in ALL_SUITES and (p / "meta.json").is_file()
                  and json.loads((p / "meta.json").read_text()).get("episodes", 1) > 0)  # an empty meta-training suite
    return build_metadataset(plan, list_snapshots(snapshots_root), dirs, out, cfg, lora=asdict(lora))


def _load_snapshot(path: str) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(path)
    except (SafetensorError, OSError) as e:
        raise TokenizeError(f"{path}: unreadable snapshot ({e})") from e


def build_metadataset(plan: TokenPlan, snapshots: list[dict], evidence_dirs: list[str | Path],
                      out_dir: str | Path, cfg: MetaDatasetConfig, progress: bool = True,
                      lora: dict | None = None) -> dict:
    """`lora`: the experts' LoRA settings (rank, alpha, targets, ...), recorded so generated
    adapters get the same PEFT config."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from wizard_core.embed.stage import load_embeddings
    from wizard_core.io.tensors import save_file

    n = len(snapshots)
    n_shards = math.ceil(n / cfg.rows_per_shard)
    mask = token_mask(plan)
    rows, weight_map = [], {}
    folds = cfg.folds or list(FOLDS)
    # running sums for per-fold criterion (std of normalised valid tokens) and scale stats
    acc = {f: {"n": 0, "s1": torch.zeros(mask.shape, dtype=torch.float64),
               "s2": torch.zeros(mask.shape, dtype=torch.float64),
               "c1": torch.zeros(plan.total_tokens, 2, dtype=torch.float64),
               "c2": torch.zeros(plan.total_tokens, 2, dtype=torch.float64)} for f in folds}
    with atomic_dir(out_dir) as tmp:
        with progress_bar("tokenize snapshots", n, enabled=progress) as bar:
            for s in range(n_shards):
                chunk = snapshots[s * cfg.rows_per_shard : (s + 1) * cfg.rows_per_shard]
                name = f"tokens-{s:05d}-of-{n_shards:05d}.safetensors"
                toks = torch.empty(len(chunk), plan.total_tokens, plan.rank, plan.width)
                scales = torch.empty(len(chunk), plan.total_tokens, 2)
                for j, snap in enumerate(chunk):
                    ts = tokenize(plan, _load_snapshot(snap["file"]), source=snap["file"])
                    toks[j], scales[j] = ts.tokens, ts.scales
                    sha = hashlib.sha256(ts.tokens.numpy().tobytes()).hexdigest()
                    row = len(rows)
                    held_by = [f for f in folds if is_heldout(f, snap["task_id"])]
                    rows.append({"row": row, "task_id": snap["task_id"], "suite": snap["suite"],
                                 "step": snap["step"], "split": f"heldout:{','.join(held_by)}" if held_by else "train",
                                 "train_folds": [f for f in folds if not is_heldout(f, snap["task_id"])],
                                 "shard": name, "offset": j, "sha256": sha, "source": str(snap["file"])})
                    weight_map[f"row-{row:06d}"] = name
                    normed = normalize(ts.tokens, ts.scales, mask).double()
                    for f in folds:
                        if not is_heldout(f, snap["task_id"]):  # training row of fold f
                            a = acc[f]
                            a["n"] += 1
                            a["s1"] += normed
                            a["s2"] += normed.square()
                            a["c1"] += ts.scales.double()
                            a["c2"] += ts.scales.double().square()
                    bar.advance()
                save_file({"tokens": toks, "scales": scales}, str(tmp / name))
        save_file({"valid": mask[:, 0, :].contiguous()}, str(tmp / "mask.safetensors"))
        for f in folds:
            a = acc[f]
            if a["n"] < 2:
                continue
            mean = a["s1"] / a["n"]
            std = (a["s2"] / a["n"] - mean.square()).clamp_min(0).sqrt()
            valid = mask.to(torch.float64)
            crit = std * valid
            crit = crit / crit[mask].mean().clamp_min(1e-12)  # mean 1 over valid entries
            crit = torch.where(mask, crit.clamp_min(1e-3), torch.zeros((), dtype=crit.dtype))
            cm = a["c1"] / a["n"]
            cs = (a["c2"] / a["n"] - cm.square()).clamp_min(0).sqrt()
            save_file({"criterion": crit.float().contiguous(), "scale_mean": cm.float(),
                       "scale_std": cs.float().clamp_min(1e-8)}, str(tmp / f"criterion-{f}.safetensors"),
                      metadata={"fold": f, "train_rows": str(a["n"])})
        # evidence embeddings of all suites, one table
        ev_h, ev_rows, layout = [], [], None
        for d in evidence_dirs:
            h, r, meta = load_embeddings(d)
            if layout is None:
                layout = meta["layout"]
            elif meta["layout"] != layout:
                raise ValueError(f"{d}: embedding layout {meta['layout']} differs from {layout}")
            base = sum(x.shape[0] for x in ev_h)
            ev_h.append(h)
            ev_rows += [{**x, "row": base + i} for i, x in enumerate(r)]
        if not ev_h:
            raise ValueError("no evidence embeddings given")
        save_file({"hidden": torch.cat(ev_h).contiguous()}, str(tmp / "evidence.safetensors"))
        pq.write_table(pa.Table.from_pylist(ev_rows), tmp / "evidence.parquet")
        pq.write_table(pa.Table.from_pylist(rows), tmp / "index.parquet")
        plan_json = plan.to_json()
        digest = hashlib.sha256("".join(r["sha256"] for r in rows).encode()).hexdigest()
        meta = {"rows": len(rows), "shards": n_shards, "tokens": plan.total_tokens, "rank": plan.rank,
                "width": plan.width, "embedding_layout": layout, "embedding_width": int(ev_h[0].shape[2]),
                "embedding_length": int(ev_h[0].shape[1]), "folds": folds, "sha256": digest,
                "suites": sorted({r["suite"] for r in rows}), "lora": lora,
                "tasks_fold": {s: list(v) for s, v in TASKS_FOLD.items()}}
        if lora is not None and int(lora.get("rank", plan.rank)) != plan.rank:
            raise ValueError(f"lora rank {lora['rank']} differs from the token plan's rank {plan.rank}")
        (tmp / "index.json").write_text(json.dumps({"metadata": meta, "weight_map": weight_map}, indent=1))
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        (tmp / "rulebook.json").write_text(json.dumps(plan.rulebook.to_dict(), indent=1))
        (tmp / "plan.json").write_text(json.dumps({**plan_json, "file": plan.to_file()}, indent=1))
    return meta


__all__ = ["EVAL_SUITES", "MetaDatasetConfig", "build_metadataset", "list_snapshots"]
