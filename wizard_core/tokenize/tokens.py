"""LoRA state dict <-> (T, r, W) token grids, per a `TokenPlan`.

`tokenize` lays every A (r x d_in) and B (d_out x r, transposed) out along its non-rank axis
into r x W grids in Algorithm 1's order; `detokenize` is its exact inverse (pure layout, so
`detokenize(tokenize(x)) == x` bit for bit). `chunk_scales` gives each token's own (mu, sigma)
over its valid entries — the meta-network's scale targets — and `normalize` / `denormalize`
map grids to and from per-chunk standardised values (padded entries stay 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from wizard_core.tokenize.rulebook import Side, TokenizeError, TokenPlan, module_of

SIGMA_FLOOR = 1e-12


@dataclass
class TokenSet:
    tokens: torch.Tensor  # (T, r, W) raw LoRA values, zero where padded
    scales: torch.Tensor  # (T, 2): per-token [mu, sigma] over valid entries
    mask: torch.Tensor  # (T, r, W) bool, True on valid entries


def canonical_key(key: str) -> str:
    module, ab = module_of(key)
    return f"{module}.lora_{ab}.weight"


def valid_lengths(plan: TokenPlan) -> torch.Tensor:
    """(T,) number of valid columns of each token."""
    out = torch.empty(plan.total_tokens, dtype=torch.int64)
    for s in plan.sides:
        lens = torch.full((s.chunks,), s.chunk_len, dtype=torch.int64)
        lens[-1] = s.dim - (s.chunks - 1) * s.chunk_len
        out[s.offset : s.offset + s.chunks] = lens
    return out


def token_mask(plan: TokenPlan) -> torch.Tensor:
    """(T, r, W) bool mask of valid (non-padded) entries."""
    cols = torch.arange(plan.width)
    m = cols[None, :] < valid_lengths(plan)[:, None]  # (T, W)
    return m[:, None, :].expand(plan.total_tokens, plan.rank, plan.width).contiguous()


def _as_rows(side: Side, t: torch.Tensor) -> torch.Tensor:
    """View a LoRA matrix as (d, r): rows along the non-rank axis."""
    return t.t() if side.ab == "A" else t


def _pack(side: Side, t: torch.Tensor, out: torch.Tensor) -> None:
    rows = _as_rows(side, t)  # (d, r)
    L, n, d = side.chunk_len, side.chunks, side.dim
    dst = out[side.offset : side.offset + n]  # (n, r, W)
    full = d // L
    if full:
        dst[:full, :, :L] = rows[: full * L].reshape(full, L, -1).transpose(1, 2)
    rem = d - full * L
    if rem:
        dst[full, :, :rem] = rows[full * L :].t()


def _unpack(side: Side, tokens: torch.Tensor) -> torch.Tensor:
    L, n, d = side.chunk_len, side.chunks, side.dim
    src = tokens[side.offset : side.offset + n]  # (n, r, W)
    r = src.shape[1]
    rows = torch.empty(d, r, dtype=tokens.dtype, device=tokens.device)
    full = d // L
    if full:
        rows[: full * L] = src[:full, :, :L].transpose(1, 2).reshape(full * L, r)
    rem = d - full * L
    if rem:
        rows[full * L :] = src[full, :, :rem].t()
    return rows.t().contiguous() if side.ab == "A" else rows


def pack_side(plan: TokenPlan, key: str, tensor: torch.Tensor, out: torch.Tensor) -> None:
    """Write one LoRA tensor into its tokens of `out` (T, r, W): for streaming large adapters."""
    side = plan.by_key[canonical_key(key)]
    if tuple(tensor.shape) != plan.expected_shape(side):
        raise TokenizeError(f"tensor {key!r} has shape {tuple(tensor.shape)}, the plan expects "
                            f"{plan.expected_shape(side)}")
    _pack(side, tensor.to(out.dtype), out)


def unpack_side(plan: TokenPlan, key: str, tokens: torch.Tensor) -> torch.Tensor:
    return _unpack(plan.by_key[canonical_key(key)], tokens)


def check_state_dict(plan: TokenPlan, state: dict[str, torch.Tensor], source: str = "adapter") -> dict:
    """Canonicalise keys and check that the adapter has exactly the plan's tensors and shapes."""
    canon: dict[str, torch.Tensor] = {}
    for k, v in state.items():
        ck = canonical_key(k)
        if ck not in plan.by_key:
            plan.rulebook.classify(module_of(k)[0])  # raises "Unexpected layer topology" if unknown
            raise TokenizeError(f"{source}: key {k!r} is not in the token plan (module not a planned target)")
        side = plan.by_key[ck]
        if tuple(v.shape) != plan.expected_shape(side):
            raise TokenizeError(
                f"{source}: tensor {k!r} has shape {tuple(v.shape)}, the plan expects "
                f"{plan.expected_shape(side)} (rank {plan.rank})"
            )
        if not torch.isfinite(v).all():
            bad = int((~torch.isfinite(v)).sum())
            raise TokenizeError(f"{source}: tensor {k!r} has {bad} NaN/inf value(s)")
        canon[ck] = v
    missing = [s.key for s in plan.sides if s.key not in canon]
    if missing:
        raise TokenizeError(f"{source}: {len(missing)} planned tensor(s) missing, e.g. {missing[:3]}")
    return canon


def tokenize(plan: TokenPlan, state: dict[str, torch.Tensor], source: str = "adapter",
             dtype: torch.dtype = torch.float32) -> TokenSet:
    canon = check_state_dict(plan, state, source)
    tokens = torch.zeros(plan.total_tokens, plan.rank, plan.width, dtype=dtype)
    for side in plan.sides:
        _pack(side, canon[side.key].to(dtype), tokens)
    mask = token_mask(plan)
    return TokenSet(tokens, chunk_scales(tokens, plan), mask)


def detokenize(plan: TokenPlan, tokens: torch.Tensor, prefix: str = "base_model.model.") -> dict[str, torch.Tensor]:
    """(T, r, W) grids -> PEFT state dict (keys as `PeftModel.save_pretrained` writes them)."""
    want = (plan.total_tokens, plan.rank, plan.width)
    if tuple(tokens.shape) != want:
        raise TokenizeError(f"token tensor has shape {tuple(tokens.shape)}, the plan expects {want}")
    return {f"{prefix}{s.key}": _unpack(s, tokens) for s in plan.sides}


def chunk_scales(tokens: torch.Tensor, plan: TokenPlan) -> torch.Tensor:
    """(T, 2) [mu, sigma] of each token over its valid entries (padding is zero, so sums are exact)."""
    count = (valid_lengths(plan) * plan.rank).to(torch.float64)  # (T,)
    t = tokens.to(torch.float64)
    mu = t.sum(dim=(1, 2)) / count
    var = (t * t).sum(dim=(1, 2)) / count - mu * mu
    sigma = var.clamp_min(0).sqrt()
    return torch.stack([mu, sigma], dim=1).to(torch.float32)


def normalize(tokens: torch.Tensor, scales: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-token standardisation; works batched: tokens (..., T, r, W), scales (..., T, 2)."""
    mu = scales[..., 0, None, None]
    sigma = scales[..., 1, None, None].clamp_min(SIGMA_FLOOR)
    return torch.where(mask, (tokens - mu) / sigma, torch.zeros((), dtype=tokens.dtype))


def denormalize(normed: torch.Tensor, scales: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mu = scales[..., 0, None, None]
    sigma = scales[..., 1, None, None]
    return torch.where(mask, normed * sigma + mu, torch.zeros((), dtype=normed.dtype))
