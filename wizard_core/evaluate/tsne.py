"""t-SNE maps of the task evidence (the paper's embedding figure), for a fold's report.

One point per evidence episode of every task in the meta-dataset, in two spaces:
  z        the evidence embedding as the meta-network reads it (sliced, flattened)  (N, L*D)
  latent   the meta-network's aligned grid, the input of its decoder                 (N, H*W)
Each map is drawn twice, coloured by suite and by task (held-out tasks ringed in black). The
silhouettes of the task and of the suite labels in the original space (scikit-learn, Euclidean)
say how well the space separates them (the task's needs two evidence episodes of a task);
t-SNE's trustworthiness says how faithful the 2-D map is.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import torch

from wizard_core.evaluate.plots import save_figure
from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.folds import is_heldout


def evidence_points(md, net, ev) -> tuple[list[dict], np.ndarray, np.ndarray]:
    """-> (one label dict per evidence episode, z (N, L*D), latent (N, H*W)) in index order."""
    labels = [{"task_id": r["task_id"], "suite": r["task_id"].split("/")[0], "episode": r.get("episode_index", i)}
              for i, r in enumerate(md.evidence_index)]
    rows = [r["row"] for r in md.evidence_index]
    z = md.slice_embedding(md.evidence[rows], ev.slice).float()  # (N, L, D)
    with torch.no_grad():
        latent = net.aligned(z).flatten(1)  # (N, H*W)
    return labels, z.flatten(1).numpy(), latent.numpy()


def embed_2d(x: np.ndarray, seed: int = 0) -> tuple[np.ndarray, float]:
    """t-SNE to 2-D (perplexity 30, or (N - 1) / 3 for small N) -> (points (N, 2), trustworthiness)."""
    from sklearn.manifold import TSNE, trustworthiness

    n = x.shape[0]
    if n < 4:
        raise ValueError(f"t-SNE needs at least 4 evidence episodes, got {n}")
    perplexity = float(min(30.0, (n - 1) / 3))
    y = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(x)
    return y, float(trustworthiness(x, y, n_neighbors=min(5, (n - 1) // 2)))


def silhouette(x: np.ndarray, labels: list[str]) -> float | None:
    """Silhouette of `labels` (tasks or suites) in `x` (-1..1); None unless 2 <= groups < points."""
    from sklearn.metrics import silhouette_score

    k = len(set(labels))
    if k < 2 or k >= len(labels):
        return None
    return float(silhouette_score(x, labels))


def plot_map(y: np.ndarray, labels: list[dict], fold: str, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suites = sorted({lb["suite"] for lb in labels})
    tasks = sorted({lb["task_id"] for lb in labels})
    held = np.array([is_heldout(fold, lb["task_id"]) for lb in labels])
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, key, names in ((axes[0], "suite", suites), (axes[1], "task_id", tasks)):
        cmap = plt.get_cmap("tab10" if key == "suite" else "tab20")
        for i, name in enumerate(names):
            sel = np.array([lb[key] == name for lb in labels])
            label = name if key == "suite" else None  # once per suite, also for a suite the fold holds out whole
            for h in (False, True):
                m = sel & (held == h)
                if m.any():
                    ax.scatter(y[m, 0], y[m, 1], s=22, color=cmap(i % cmap.N), edgecolors="black" if h else "none",
                               linewidths=0.9, label=label)
                    label = None
        ax.set_title(f"{title}, by {'suite' if key == 'suite' else 'task'}")
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"fold {fold}: held-out tasks ringed in black", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def run_tsne(md_root: str | Path, metanet_dir: str | Path, fold: str, out_dir: str | Path, seed: int = 0) -> dict:
    """tsne-z.png, tsne-latent.png, tsne.csv (the 2-D points) and tsne.json (separation figures)."""
    from wizard_core.io.config import from_dict
    from wizard_core.metadataset import MetaDataset
    from wizard_core.metadataset.loader import EvidenceConfig
    from wizard_core.metanet.train import load_metanet

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = MetaDataset(md_root)
    net, _, info = load_metanet(metanet_dir)
    ev = from_dict(EvidenceConfig, info["evidence"], where=f"{metanet_dir}/config.json:evidence")
    labels, z, latent = evidence_points(md, net, ev)
    tasks = [lb["task_id"] for lb in labels]
    res: dict = {"fold": fold, "episodes": len(labels), "tasks": len(set(tasks))}
    maps = {}
    for name, x, title in (("z", z, "task embedding z"), ("latent", latent, "meta-network latent")):
        y, trust = embed_2d(x, seed)
        maps[name] = y
        plot_map(y, labels, fold, title, out_dir / f"tsne-{name}.png")
        res[name] = {"dim": int(x.shape[1]), "task_silhouette": silhouette(x, tasks),
                     "suite_silhouette": silhouette(x, [lb["suite"] for lb in labels]), "trustworthiness": trust}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["task_id", "suite", "episode", "heldout", "z_x", "z_y", "latent_x", "latent_y"])
    for i, lb in enumerate(labels):
        w.writerow([lb["task_id"], lb["suite"], lb["episode"], int(is_heldout(fold, lb["task_id"])),
                    *(f"{v:.4f}" for v in (*maps["z"][i], *maps["latent"][i]))])
    atomic_write_text(out_dir / "tsne.csv", buf.getvalue())
    atomic_write_text(out_dir / "tsne.json", json.dumps(res, indent=1))
    return res
