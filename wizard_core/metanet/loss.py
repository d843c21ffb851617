"""The composite objective (paper §3.2 Eq. 4-7, App. E "Objective formulation").

    L = L_mse + lambda_scale * L_scale + lambda_cos * L_cos

over valid (non-padded) entries only:
  L_mse    masked MSE between predicted and target *normalised* tokens, each entry weighted by
           the criterion weight (element-wise std of valid training tokens, mean 1 over valid);
  L_scale  MSE between predicted and target per-token scales (standardised with the training
           set's scale statistics, so mu and sigma of every module weigh alike);
  L_cos    1 - cosine between the expert update dW and the generated dW~, where dW~ is the
           predicted tokens rescaled with the *predicted* scales (as the paper rescales before
           injecting), per sample over all valid entries.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from wizard_core.metanet.config import LossConfig


@dataclass
class ScaleStats:
    """Per-token standardisation of the scale targets: s_std = (s - mean) / std."""

    mean: torch.Tensor  # (T, 2)
    std: torch.Tensor  # (T, 2)

    def standardize(self, s: torch.Tensor) -> torch.Tensor:
        return (s - self.mean) / self.std

    def destandardize(self, s: torch.Tensor) -> torch.Tensor:
        return s * self.std + self.mean


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
               weight: torch.Tensor | None = None) -> torch.Tensor:
    """pred, target (B, T, r, W); mask (T, r, W) or (B, T, r, W); weight like mask (float)."""
    m = mask.to(pred.dtype)
    err = (pred - target).square() * m
    if weight is not None:
        err = err * weight
    denom = m.sum() * (pred.shape[0] if m.dim() == pred.dim() - 1 else 1)
    return err.sum() / denom.clamp_min(1)


def rescale(normed: torch.Tensor, scales: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Normalised tokens (B, T, r, W) * sigma + mu (scales (B, T, 2)), zero on padding."""
    y = normed * scales[..., 1, None, None] + scales[..., 0, None, None]
    return y * mask.to(y.dtype)


def cosine_loss(gen: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of 1 - cos(dW, dW~), each flattened over valid entries."""
    m = mask.to(gen.dtype)
    g = (gen * m).flatten(1)
    t = (target * m).flatten(1)
    cos = torch.nn.functional.cosine_similarity(g, t, dim=1, eps=1e-12)
    return (1 - cos).mean()


def composite_loss(
    cfg: LossConfig,
    pred_tokens: torch.Tensor,  # (B, T, r, W) normalised
    pred_scales: torch.Tensor,  # (B, T, 2) standardised
    target_tokens: torch.Tensor,  # (B, T, r, W) normalised
    target_scales: torch.Tensor,  # (B, T, 2) raw [mu, sigma]
    mask: torch.Tensor,  # (T, r, W) bool
    scale_stats: ScaleStats,
    criterion: torch.Tensor | None = None,  # (T, r, W) weights, mean 1 over valid
) -> tuple[torch.Tensor, dict[str, float]]:
    terms: dict[str, torch.Tensor] = {}
    total = pred_tokens.new_zeros(())
    if cfg.mse:
        terms["mse"] = masked_mse(pred_tokens, target_tokens, mask,
                                  criterion if cfg.criterion_weight else None)
        total = total + terms["mse"]
    if cfg.scale:
        terms["scale"] = (pred_scales - scale_stats.standardize(target_scales)).square().mean()
        total = total + cfg.lambda_scale * terms["scale"]
    if cfg.cos:
        gen = rescale(pred_tokens, scale_stats.destandardize(pred_scales), mask)
        tgt = rescale(target_tokens, target_scales, mask)
        terms["cos"] = cosine_loss(gen, tgt, mask)
        total = total + cfg.lambda_cos * terms["cos"]
    return total, {k: float(v.detach()) for k, v in terms.items()}
