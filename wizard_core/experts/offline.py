"""Offline action error: a policy's predicted action chunks against the recorded actions of a
task's held-out demo episodes (unnormalised action units). The experts stage scores each expert
and the base with it; the evaluate stage and the oracle ladder score every method with it.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import torch

from wizard_core.data.buffer import EpisodeBuffer
from wizard_core.data.demos import DemoSet
from wizard_core.data.splits import episodes_of, read_splits


@functools.lru_cache(maxsize=32)
def _decoded_episode(demos_root: str, idx: int, image_size: int, chunk: int):
    """An episode's record and decoded frames, kept for the next method scored on it (the
    evaluate stage and the ladder score every method on the same held-out episodes)."""
    ds = DemoSet(demos_root)
    return ds.episode(idx), EpisodeBuffer.from_demos([(ds, [idx])], image_size, chunk).episodes[0]


def offline_action_error(policy, pre, post, demos_root: Path, task_id: str, chunk_every: int | None = None,
                         seed: int = 0, split: str = "heldout") -> dict:
    """Mean L2 error per step (in action units, unnormalised) between the policy's predicted
    action chunks and the recorded actions of the task's held-out episodes."""
    eps = episodes_of(read_splits(demos_root), task_id, split)
    pc = policy.config
    every = chunk_every or pc.n_action_steps
    errs, n = 0.0, 0
    t0 = time.perf_counter()
    policy.eval()
    for idx in eps:
        e, ed = _decoded_episode(str(demos_root), idx, pc.image_resolution[0], pc.chunk_size)
        for t in range(0, len(ed.action), every):
            obs = {key: (ed.images[c][t].float() / 255.0)[None] for c, key in
                   (("image", "observation.images.image"), ("image2", "observation.images.image2"))}
            obs["observation.state"] = ed.state[t][None]
            obs["task"] = [e.prompt]
            torch.manual_seed(seed + t)
            with torch.no_grad():
                chunk = policy.predict_action_chunk(pre(obs))[:, :every]  # (1, k, 7) normalised
                pred = torch.stack([post(chunk[:, i])[0] for i in range(chunk.shape[1])])  # (k, 7)
            true = ed.action[t : t + pred.shape[0]]
            pred = pred[: len(true)]
            errs += float((pred - true).norm(dim=-1).sum())
            n += len(true)
    return {"task_id": task_id, "episodes": len(eps), "steps": n, "action_error": errs / max(n, 1),
            "seconds": time.perf_counter() - t0}
