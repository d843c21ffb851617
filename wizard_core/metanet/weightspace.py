"""Weight-space comparison of LoRA adapters given as token grids: what the update dW = (a/r) B A
does, not what the raw A and B tokens look like.

Every expert starts from one shared A0 with B = 0, so raw-token cosine rewards an adapter that
keeps A0 and does nothing (B = 0 is the base policy). The figures here are blind to that:

  dw_cosine    per module cos(dW~, dW), averaged with weights ||dW|| (the reference's norms)
  b_cosine     cosine over every B entry, concatenated
  norm_ratio   ||dW~|| / ||dW|| over all modules together
  token_cosine the raw-token cosine the meta-network used to report, for contrast

The LoRA scaling a/r is one constant for every module, so it cancels in all four. Inner
products of dW = B A go through r x r matrices: <B1 A1, B2 A2> = sum((B1^T B2) * (A1 A2^T)),
so the real pi0.5's 2048 x 16384 updates are never materialised.
"""

from __future__ import annotations

import itertools

import torch

from wizard_core.tokenize import TokenPlan, detokenize


def factors(plan: TokenPlan, tokens: torch.Tensor) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """(T, r, W) grid -> {module: (A (r, d_in), B (d_out, r))} in float64."""
    sd = detokenize(plan, tokens.double(), prefix="")
    out = {}
    for side in plan.sides:
        if side.ab != "A":
            continue
        module = side.key.rsplit(".lora_", 1)[0]
        out[module] = (sd[f"{module}.lora_A.weight"], sd[f"{module}.lora_B.weight"])
    return out


def _inner(f1: tuple[torch.Tensor, torch.Tensor], f2: tuple[torch.Tensor, torch.Tensor]) -> float:
    (a1, b1), (a2, b2) = f1, f2
    return float(((b1.T @ b2) * (a1 @ a2.T)).sum())


def _figures(fg: dict, fr: dict) -> dict:
    """dw_cosine, b_cosine, norm_ratio of factors `fg` against reference factors `fr`."""
    cos_sum = w_sum = gg_all = rr_all = 0.0
    for m in fr:
        gr, gg, rr = _inner(fg[m], fr[m]), _inner(fg[m], fg[m]), _inner(fr[m], fr[m])
        if rr > 0:
            cos_sum += rr ** 0.5 * (gr / max((gg * rr) ** 0.5, 1e-300))
            w_sum += rr ** 0.5
        gg_all += gg
        rr_all += rr
    bg = torch.cat([fg[m][1].flatten() for m in fr])
    br = torch.cat([fr[m][1].flatten() for m in fr])
    return {"dw_cosine": cos_sum / w_sum if w_sum else 0.0,
            "b_cosine": float(torch.nn.functional.cosine_similarity(bg, br, dim=0, eps=1e-300)),
            "norm_ratio": (gg_all / rr_all) ** 0.5 if rr_all else float("nan")}


def compare(plan: TokenPlan, gen: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> dict:
    """Weight-space figures of a generated grid `gen` against a reference grid `ref` (T, r, W)."""
    out = _figures(factors(plan, gen), factors(plan, ref))
    m = torch.ones_like(gen, dtype=torch.bool) if mask is None else mask
    out["token_cosine"] = float(torch.nn.functional.cosine_similarity(gen[m].double(), ref[m].double(), dim=0))
    return out


def average(figures: list[dict]) -> dict:
    keys = figures[0].keys() if figures else []
    return {k: sum(f[k] for f in figures) / len(figures) for k in keys}


def no_op_grid(plan: TokenPlan, like: torch.Tensor) -> torch.Tensor:
    """`like` with every B token zeroed: the same A, dW = 0 (the base policy)."""
    out = like.clone()
    for side in plan.sides:
        if side.ab == "B":
            out[side.offset : side.offset + side.chunks] = 0
    return out


def pairwise_dw_cosine(plan: TokenPlan, grids: list[torch.Tensor]) -> float:
    """Mean dW cosine over all pairs of grids (NaN for fewer than two)."""
    fs = [factors(plan, g) for g in grids]
    vals = [_figures(f1, f2)["dw_cosine"] for f1, f2 in itertools.combinations(fs, 2)]
    return sum(vals) / len(vals) if vals else float("nan")
