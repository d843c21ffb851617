"""The `embed` stage: every evidence episode of a suite -> its sequence-aligned embedding.

Output folder (written atomically):
  embeddings.safetensors   hidden (N, L, D) float32 [language | vision], lang_mask (N, L_lang) uint8
  index.parquet            row, task_id, suite, episode_index, prompt, frame offsets
  meta.json                layout {"language": [0, L_lang], "vision": [L_lang, L]}, cameras, K, ...
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from wizard_core.data.demos import DemoSet, frame_offsets
from wizard_core.data.splits import episodes_of, read_splits
from wizard_core.embed.encoder import EmbedConfig, PrefixEncoder
from wizard_core.io.atomic import atomic_dir
from wizard_core.io.progress import progress_bar

EMB_FILE, INDEX_FILE, META_FILE = "embeddings.safetensors", "index.parquet", "meta.json"


def embed_episodes(enc: PrefixEncoder, demos: DemoSet, episodes: list, cfg: EmbedConfig) -> tuple:
    """Episodes (DemoSet episode records) -> (hidden (N, L, D), lang mask (N, L_lang), L_lang,
    frame offsets per episode), K frames each as `cfg` chooses, `cfg.batch_size` at a time."""
    hidden, masks, offs, lang_len = [], [], [], 0
    for i in range(0, len(episodes), cfg.batch_size):
        batch = episodes[i : i + cfg.batch_size]
        offsets = [frame_offsets(e.length, cfg.frames, cfg.frame_choice, cfg.seed + e.index) for e in batch]
        per_ep = [demos.frames(e, off, cfg.cameras) for e, off in zip(batch, offsets, strict=True)]
        images = []  # frame-major, camera-minor: (B, 3, H, W) each
        for k in range(cfg.frames):
            for c in cfg.cameras:
                images.append(torch.stack([torch.from_numpy(p[c][min(k, len(p[c]) - 1)]) for p in per_ep]))
        h, m, lang_len = enc.encode([e.prompt for e in batch], images)
        hidden.append(h)
        masks.append(m)
        offs += offsets
    return torch.cat(hidden), torch.cat(masks), lang_len, offs


def run_embed(backbone, demos_root: str | Path, out_dir: str | Path, cfg: EmbedConfig,
                suite: str, progress: bool = True) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from wizard_core.io.tensors import save_file

    splits = read_splits(demos_root)
    demos = DemoSet(demos_root) if splits["tasks"] else None  # None: a suite with nothing recorded
    todo = []
    for task_id in sorted(demos.task_episodes() if demos else ()):
        if task_id not in splits["tasks"]:  # too few demos to split: no evidence for it
            continue
        for ep in episodes_of(splits, task_id, "evidence"):
            todo.append(demos.episode(ep))
    if not todo:
        from wizard_core.io.folds import META_SUITES

        if suite not in META_SUITES:
            raise ValueError(f"{demos_root}: no evidence episodes to embed")
        meta = {"suite": suite, "episodes": 0}  # no meta-training-only tasks: nothing to embed
        with atomic_dir(out_dir) as tmp:
            (tmp / META_FILE).write_text(json.dumps(meta, indent=1))
        return meta
    enc = PrefixEncoder(backbone)
    rows, hidden, masks = [], [], []
    t0 = time.perf_counter()
    with progress_bar(f"embed {suite}", len(todo), enabled=progress) as bar:
        for i in range(0, len(todo), cfg.batch_size):
            batch = todo[i : i + cfg.batch_size]
            h, m, lang_len, offsets = embed_episodes(enc, demos, batch, cfg)
            hidden.append(h)
            masks.append(m)
            for e, off in zip(batch, offsets, strict=True):
                rows.append({"row": len(rows), "task_id": e.task_id, "suite": suite, "episode_index": e.index,
                             "prompt": e.prompt, "frames": off})
            bar.advance(len(batch))
    H = torch.cat(hidden)  # (N, L, D)
    M = torch.cat(masks)
    meta = {"suite": suite, "layout": {"language": [0, lang_len], "vision": [lang_len, H.shape[1]]},
            "width": H.shape[2], "length": H.shape[1], "frames": cfg.frames, "cameras": cfg.cameras,
            "frame_choice": cfg.frame_choice, "episodes": len(rows), "seconds": time.perf_counter() - t0}
    with atomic_dir(out_dir) as tmp:
        save_file({"hidden": H.contiguous(), "lang_mask": M.to(torch.uint8).contiguous()}, str(tmp / EMB_FILE),
                  metadata={"layout": json.dumps(meta["layout"])})
        pq.write_table(pa.Table.from_pylist(rows), tmp / INDEX_FILE)
        # without the wall time: the same backbone and demos write the same bytes (DVC's run cache)
        (tmp / META_FILE).write_text(json.dumps({k: v for k, v in meta.items() if k != "seconds"}, indent=1))
    return meta


def load_embeddings(path: str | Path):
    """-> (hidden (N, L, D), index rows, meta); clear errors for a missing or corrupt folder."""
    import pyarrow.parquet as pq
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    for f in (EMB_FILE, INDEX_FILE, META_FILE):
        if not (path / f).is_file():
            raise FileNotFoundError(f"embeddings folder {path} has no {f}")
    try:
        t = load_file(str(path / EMB_FILE))
    except (SafetensorError, OSError) as e:
        raise ValueError(f"{path / EMB_FILE}: unreadable safetensors file ({e})") from e
    rows = pq.read_table(path / INDEX_FILE).to_pylist()
    meta = json.loads((path / META_FILE).read_text())
    if t["hidden"].shape[0] != len(rows):
        raise ValueError(f"{path}: {t['hidden'].shape[0]} embeddings but {len(rows)} index rows")
    return t["hidden"], rows, meta
