"""The kernel anchor (`metanet.anchor: kernel`): an evidence-weighted mean of the training
tasks' adapters, which the residual target's network corrects instead of the fold's one mean.

    w_i(z) = softmax_i(-|z - z_i|^2 / (2 sigma^2))      z_i: training task i's evidence (no noise)
    anchor(z) = sum_i w_i(z) G_i                          G_i: the mean of task i's grids (T, r, W)

sigma = `metanet.bandwidth` x the median distance from a training task's evidence to its nearest
other training task, so the bandwidth reads the same on any backbone. A small bandwidth tends to
the nearest neighbour, a large one to the fold's mean adapter. In training, a row's anchor leaves
its own task out (`exclude`), so the network learns to correct the anchor as it will be on a task
it has not seen. The anchor holds one grid per training task (N x T x r x W floats: 1 MB per task
for the embedded default, ~390 MB for the real pi0.5 plan, where `anchor: mean` is the choice).
"""

from __future__ import annotations

import torch


class KernelAnchor:
    def __init__(self, keys: torch.Tensor, grids: torch.Tensor, sigma: float, tasks: list[str]):
        if keys.shape[0] != grids.shape[0] or keys.shape[0] != len(tasks):
            raise ValueError(f"kernel anchor: {keys.shape[0]} keys, {grids.shape[0]} grids and {len(tasks)} tasks differ")
        if len(tasks) < 2:
            raise ValueError(f"metanet.anchor: kernel needs two training tasks or more, got {tasks}")
        if not sigma > 0:
            raise ValueError(f"kernel anchor: sigma must be positive, got {sigma}")
        self.keys, self.grids = keys.float(), grids.float()  # (N, F), (N, T, r, W)
        self.sigma, self.tasks = float(sigma), list(tasks)
        self._index = {t: i for i, t in enumerate(self.tasks)}

    @classmethod
    def fit(cls, md, rows: list[dict], ev, bandwidth: float) -> KernelAnchor:
        """From the fold's training rows: each task's mean grid and its noise-free evidence."""
        from wizard_core.metadataset.loader import EvidenceConfig

        ev0 = EvidenceConfig(slice=ev.slice, averaging=ev.averaging, support=ev.support, noise=0.0)
        tasks = sorted({r["task_id"] for r in rows})
        grids, keys = [], []
        for t in tasks:
            acc, n = None, 0
            for r in rows:
                if r["task_id"] == t:
                    g = md.read_row(r)[0].double()
                    acc, n = (g if acc is None else acc + g), n + 1
            grids.append((acc / n).float())
            keys.append(md.task_embedding(t, ev0, pool_tasks=tasks).flatten().float())
        keys_t = torch.stack(keys)  # (N, F)
        return cls(keys_t, torch.stack(grids), bandwidth * median_nn_distance(keys_t), tasks)

    def weights(self, z: torch.Tensor, exclude: list[str | None] | None = None) -> torch.Tensor:
        """z (B, S, D) -> (B, N) kernel weights; `exclude[b]` names a task left out of row b."""
        d2 = torch.cdist(z.flatten(1).float(), self.keys).square()  # (B, N)
        logits = -d2 / (2 * self.sigma**2)
        for b, t in enumerate(exclude or []):
            if t is not None and t in self._index:
                logits[b, self._index[t]] = float("-inf")
        return torch.softmax(logits, dim=1)

    def __call__(self, z: torch.Tensor, exclude: list[str | None] | None = None) -> torch.Tensor:
        """z (B, S, D) -> anchors (B, T, r, W)."""
        return torch.einsum("bn,ntrw->btrw", self.weights(z, exclude), self.grids)

    def leave_one_out(self) -> torch.Tensor:
        """(N, T, r, W): each training task's anchor from the other tasks, at its own evidence."""
        return self(self.keys[:, None], exclude=self.tasks)

    def state(self) -> dict[str, torch.Tensor]:
        return {"anchor.keys": self.keys.contiguous(), "anchor.grids": self.grids.contiguous(),
                "anchor.sigma": torch.tensor([self.sigma], dtype=torch.float32)}

    @classmethod
    def from_state(cls, sd: dict[str, torch.Tensor], tasks: list[str]) -> KernelAnchor:
        return cls(sd.pop("anchor.keys"), sd.pop("anchor.grids"), float(sd.pop("anchor.sigma")[0]), tasks)


def median_nn_distance(keys: torch.Tensor) -> float:
    """Median over rows of (N, F) of the distance to the nearest other row."""
    d = torch.cdist(keys.double(), keys.double())
    d.fill_diagonal_(float("inf"))
    return float(d.min(dim=1).values.median())
