"""What the meta-network's outputs mean: the training target made from an expert's raw token
grid, the loss against it, and the way back from a prediction to a raw grid (`metanet.target`).

  ChunkTarget     the paper's §3.2: per-chunk normalised tokens + per-token [mu, sigma] from the
                  scale predictor (the composite loss of `loss.py`)
  ResidualTarget  element-wise z-scored residual over an anchor, (t - anchor) / std: the fold's
                  mean training adapter, or with `metanet.anchor: kernel` the evidence-weighted
                  mean of the training tasks' adapters (`anchor.py`; a training row's anchor
                  leaves its own task out); the decoder starts at zero, i.e. at the anchor
  Shrunk          either of them with its decoded grids pulled toward the fold's mean training
                  adapter, gate * (mean + lam * (g - mean)); gate 0 generates a no-op adapter
                  (`metanet.shrink`)

Both hold their statistics as tensors, saved beside the weights (`state()` / `from_state()`).
"""

from __future__ import annotations

import torch

from wizard_core.metanet.anchor import KernelAnchor
from wizard_core.metanet.config import LossConfig, MetaNetConfig
from wizard_core.metanet.loss import ScaleStats, composite_loss, masked_mse, rescale
from wizard_core.tokenize import TokenPlan, normalize


def b_mask(plan: TokenPlan, mask: torch.Tensor) -> torch.Tensor:
    """(T, r, W) bool: the valid entries of B tokens."""
    is_b = torch.zeros(plan.total_tokens, dtype=torch.bool)
    for s in plan.sides:
        if s.ab == "B":
            is_b[s.offset : s.offset + s.chunks] = True
    return mask & is_b[:, None, None]


def restandardize(pt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Each token (..., T, r, W) re-standardised over its valid entries: mean 0, std 1."""
    m = mask.to(pt.dtype)
    n = m.sum(dim=(-2, -1), keepdim=True).clamp_min(1)
    mu = (pt * m).sum(dim=(-2, -1), keepdim=True) / n
    var = ((pt - mu).square() * m).sum(dim=(-2, -1), keepdim=True) / n
    return (pt - mu) / var.clamp_min(1e-12).sqrt() * m


class ChunkTarget:
    kind = "chunk"

    def __init__(self, stats: ScaleStats, mask: torch.Tensor, rescale_mode: str = "affine",
                 criterion: torch.Tensor | None = None):
        self.stats, self.mask, self.rescale_mode, self.criterion = stats, mask, rescale_mode, criterion

    def loss(self, cfg: LossConfig, pt, ps, tokens, scales, z=None, tasks=None):
        """pt (B, T, r, W), ps (B, T, 2) predictions; tokens (B, T, r, W) raw, scales (B, T, 2)."""
        return composite_loss(cfg, pt, ps, normalize(tokens, scales, self.mask), scales, self.mask,
                              self.stats, self.criterion)

    def decode(self, pt: torch.Tensor, ps: torch.Tensor, z=None, exclude=None) -> torch.Tensor:
        """-> raw grids (B, T, r, W)."""
        if self.rescale_mode == "paper":
            pt = restandardize(pt, self.mask)
        return rescale(pt, self.stats.destandardize(ps), self.mask)

    def state(self) -> dict[str, torch.Tensor]:
        return {"scale_stats.mean": self.stats.mean, "scale_stats.std": self.stats.std}


class ResidualTarget:
    kind = "residual"

    def __init__(self, mean: torch.Tensor, std: torch.Tensor, mask: torch.Tensor, predicted: torch.Tensor,
                 anchor: KernelAnchor | None = None):
        self.mean, self.std = mean, std  # (T, r, W) each, zero on padding
        self.mask, self.predicted = mask, predicted  # (T, r, W) bool; predicted: the entries learned
        self.anchor = anchor  # None: the anchor is `mean`

    @classmethod
    def fit(cls, grids, plan: TokenPlan, mask: torch.Tensor, predict: str,
            anchor: KernelAnchor | None = None) -> ResidualTarget:
        """Statistics of training grids, an iterable of (T, r, W) (streamed: one grid in memory at
        a time). With a kernel `anchor` they are those of the tasks' residuals over their
        leave-one-out anchors instead (mean 0: the anchor is the offset). A std below 1% of its
        token's mean std is floored there, so near-constant entries do not blow up the targets."""
        if anchor is not None:
            res = (anchor.grids - anchor.leave_one_out()).double()  # (N, T, r, W)
            mean, std = torch.zeros_like(res[0]), res.square().mean(0).sqrt()
        else:
            n, s1, s2 = 0, 0.0, 0.0
            for g in grids:
                g = g.double()
                n, s1, s2 = n + 1, s1 + g, s2 + g.square()
            mean = s1 / n
            std = (s2 / n - mean.square()).clamp_min(0).sqrt()
        m = mask.to(std.dtype)
        tok_mean = (std * m).sum(dim=(1, 2), keepdim=True) / m.sum(dim=(1, 2), keepdim=True).clamp_min(1)
        std = torch.maximum(std, 0.01 * tok_mean).clamp_min(1e-12)
        predicted = b_mask(plan, mask) if predict == "b" else mask.clone()
        return cls((mean * m).float(), (std * m).float(), mask, predicted, anchor)

    def base(self, z: torch.Tensor | None = None, exclude: list[str | None] | None = None) -> torch.Tensor:
        """The anchor: (T, r, W) mean, or (B, T, r, W) kernel anchors of z (B, S, D)."""
        if self.anchor is None:
            return self.mean
        if z is None:
            raise ValueError("a kernel-anchored residual target needs the evidence z to decode or encode")
        return self.anchor(z, exclude) * self.mask.to(torch.float32)

    def encode(self, tokens: torch.Tensor, z=None, tasks=None, base: torch.Tensor | None = None) -> torch.Tensor:
        base = self.base(z, tasks) if base is None else base
        return torch.where(self.predicted, (tokens - base) / self.std.clamp_min(1e-12), torch.zeros((), dtype=tokens.dtype))

    def loss(self, cfg: LossConfig, pt, ps, tokens, scales, z=None, tasks=None):
        """`z` (B, S, D) and `tasks` (each row's task, left out of its kernel anchor) are read with
        a kernel anchor only."""
        base = self.base(z, tasks)
        terms = {"mse": masked_mse(pt, self.encode(tokens, base=base), self.predicted)}
        total = terms["mse"]
        if cfg.cos:  # cosine of the task-specific part, in raw units
            m = self.predicted.to(pt.dtype)
            g = (pt * self.std * m).flatten(1)
            t = ((tokens - base) * m).flatten(1)
            terms["cos"] = (1 - torch.nn.functional.cosine_similarity(g, t, dim=1, eps=1e-12)).mean()
            total = total + cfg.lambda_cos * terms["cos"]
        return total, {k: float(v.detach()) for k, v in terms.items()}

    def decode(self, pt: torch.Tensor, ps: torch.Tensor | None = None, z=None, exclude=None) -> torch.Tensor:
        out = self.base(z, exclude) + torch.where(self.predicted, pt * self.std, torch.zeros((), dtype=pt.dtype))
        return out * self.mask.to(out.dtype)

    def state(self) -> dict[str, torch.Tensor]:
        return {"target_stats.mean": self.mean.contiguous(), "target_stats.std": self.std.contiguous(),
                "target_stats.predicted": self.predicted.contiguous(), **(self.anchor.state() if self.anchor else {})}


class Shrunk:
    """A target whose decoded grids are pulled toward `mean` (the fold's mean training adapter,
    (T, r, W)): gate * (mean + lam * (g - mean)); lam 0 generates the mean adapter, 1 the
    network's own output, and gate 0 the zero grid (A = B = 0: the base policy). Training uses
    the wrapped target's loss."""

    def __init__(self, inner, mean: torch.Tensor, lam: float, gate: float = 1.0):
        self.inner, self.mean, self.lam = inner, mean * inner.mask.to(mean.dtype), float(lam)
        self.gate = float(gate)
        self.kind, self.mask = inner.kind, inner.mask

    def loss(self, *args, **kw):
        return self.inner.loss(*args, **kw)

    def decode(self, pt: torch.Tensor, ps: torch.Tensor | None = None, z=None, exclude=None) -> torch.Tensor:
        g = self.inner.decode(pt, ps, z, exclude)
        return (self.mean + self.lam * (g - self.mean)) * self.gate

    def state(self) -> dict[str, torch.Tensor]:
        return {**self.inner.state(), "shrink.mean": self.mean.contiguous(),
                "shrink.lambda": torch.tensor([self.lam], dtype=torch.float32),
                "shrink.gate": torch.tensor([self.gate], dtype=torch.float32)}


def target_from_state(cfg: MetaNetConfig, sd: dict[str, torch.Tensor], mask: torch.Tensor, source: str = "checkpoint",
                      tasks: list[str] | None = None):
    """Rebuild a checkpoint's target (pops its statistics from `sd`); `tasks`: the training tasks,
    in the order of a kernel anchor's keys."""
    stats = ScaleStats(sd.pop("scale_stats.mean"), sd.pop("scale_stats.std"))
    if cfg.target == "residual":
        try:
            target = ResidualTarget(sd.pop("target_stats.mean"), sd.pop("target_stats.std"), mask,
                                    sd.pop("target_stats.predicted"))
        except KeyError as e:
            raise ValueError(f"{source}: a residual-target meta-network needs target_stats ({e} missing)") from e
        if cfg.anchor == "kernel":
            if "anchor.keys" not in sd:
                raise ValueError(f"{source}: a meta-network with metanet.anchor: kernel needs anchor.keys/grids/sigma")
            n = sd["anchor.keys"].shape[0]
            target.anchor = KernelAnchor.from_state(sd, tasks if tasks and len(tasks) == n else [str(i) for i in range(n)])
    else:
        target = ChunkTarget(stats, mask, cfg.rescale)
    if cfg.shrink == "none":
        return target
    try:
        gate = sd.pop("shrink.gate", torch.ones(1))  # checkpoints from before the gate always adapt
        return Shrunk(target, sd.pop("shrink.mean"), float(sd.pop("shrink.lambda")[0]), float(gate[0]))
    except KeyError as e:
        raise ValueError(f"{source}: a meta-network with metanet.shrink: {cfg.shrink} needs its shrinkage "
                         f"({e} missing)") from e
