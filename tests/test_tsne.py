"""The t-SNE maps' figures: the task silhouette tells separated tasks from shuffled labels, and
the 2-D map keeps a clustered space's neighbourhoods."""

from __future__ import annotations

import numpy as np
import pytest


def _clusters(k=5, n=6, dim=40, spread=0.05, seed=0):
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(k, dim))
    x = np.concatenate([c + spread * rng.normal(size=(n, dim)) for c in centres])
    return x, [f"t{i}" for i in range(k) for _ in range(n)]


def test_task_silhouette_separates_tasks_from_shuffled_labels():
    from wizard_core.evaluate.tsne import silhouette

    x, tasks = _clusters()
    shuffled = list(np.random.default_rng(1).permutation(tasks))
    assert silhouette(x, tasks) > 0.8
    assert silhouette(x, shuffled) < 0.1
    assert silhouette(x[:5], tasks[:5]) is None  # one task only


def test_embed_2d_keeps_clusters_and_names_too_few_points():
    from wizard_core.evaluate.tsne import embed_2d, silhouette

    x, tasks = _clusters()
    y, trust = embed_2d(x, seed=0)
    assert y.shape == (30, 2)
    assert trust > 0.9
    assert silhouette(y, tasks) > 0.5  # the clusters survive the map
    with pytest.raises(ValueError, match="at least 4"):
        embed_2d(x[:3])


def test_the_suite_legend_names_a_suite_the_fold_holds_out_whole(monkeypatch, tmp_path):
    from wizard_core.evaluate import tsne

    figs = []
    monkeypatch.setattr(tsne, "save_figure", lambda fig, path, dpi=None: figs.append(fig))
    labels = [{"suite": s, "task_id": f"{s}/{i:02d}", "episode": 0} for s in ("libero_goal", "libero_object")
              for i in range(3)]
    y = np.random.default_rng(0).normal(size=(len(labels), 2))
    tsne.plot_map(y, labels, "goal", "task embedding z", tmp_path / "map.png")  # libero_goal: all held out
    by_suite = figs[0].axes[0]
    assert sorted(t.get_text() for t in by_suite.get_legend().get_texts()) == ["libero_goal", "libero_object"]
    assert figs[0].axes[1].get_legend() is None
