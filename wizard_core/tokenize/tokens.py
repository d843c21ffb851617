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
    scales: torch.Tensor  # (T, 2): per-token [mu, sigma] over valid entries (float32, Welford)
    mask: torch.Tensor  # (T, r, W) bool, True on valid entries (a broadcast view; .contiguous() to own it)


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
    """(T, r, W) bool mask of valid (non-padded) entries: a broadcast view of a (T, 1, W) mask,
    computed once per plan."""
    cached = plan.__dict__.get("_mask")
    if cached is None:
        cols = torch.arange(plan.width)
        cached = (cols[None, :] < valid_lengths(plan)[:, None])[:, None, :]  # (T, 1, W)
        plan.__dict__["_mask"] = cached
    return cached.expand(plan.total_tokens, plan.rank, plan.width)


def _chunk_views(side: Side, t: torch.Tensor):
    """Views of a LoRA matrix as (full, r, L) full chunks and (r, rem) remainder (no copies)."""
    L, d = side.chunk_len, side.dim
    full = d // L
    rem = d - full * L
    if side.ab == "A":  # (r, d): chunks along columns
        r = t.shape[0]
        body = t[:, : full * L].reshape(r, full, L).permute(1, 0, 2)
        tail = t[:, full * L :]
    else:  # (d, r): chunks along rows, transposed into the grid
        body = t[: full * L].reshape(full, L, t.shape[1]).transpose(1, 2)
        tail = t[full * L :].t()
    return full, rem, body, tail


def _scales_into(v: torch.Tensor, out: torch.Tensor) -> None:
    """[mu, sigma] of each (r, L) grid of v (n, r, L): float32 sum and 2-norm (fast, fused
    reductions), combined in float64: sigma^2 = E[x^2] - mu^2."""
    count = v.shape[1] * v.shape[2]
    mu = v.sum(dim=(1, 2)).double() / count
    ms = torch.linalg.vector_norm(v, dim=(1, 2)).double().square() / count
    out[:, 0] = mu
    out[:, 1] = (ms - mu.square()).clamp_min(0).sqrt()


def _pack(side: Side, t: torch.Tensor, out: torch.Tensor, scales: torch.Tensor | None = None) -> None:
    """Write `t` into its tokens of `out` (valid entries, zeroed padding) and, if given, their
    [mu, sigma] into `scales` — one pass over the data (var_mean on the freshly written grid)."""
    L, n, W = side.chunk_len, side.chunks, out.shape[-1]
    dst = out[side.offset : side.offset + n]  # (n, r, W)
    full, rem, body, tail = _chunk_views(side, t)
    if full:
        v = dst[:full, :, :L]
        v.copy_(body)
        if scales is not None:
            _scales_into(v, scales[side.offset : side.offset + full])
    if L < W:
        dst[:, :, L:].zero_()
    if rem:
        v = dst[full, :, :rem]
        v.copy_(tail)
        dst[full, :, rem:L].zero_()
        if scales is not None:
            _scales_into(v[None], scales[side.offset + full : side.offset + full + 1])


def _unpack(side: Side, tokens: torch.Tensor) -> torch.Tensor:
    """The LoRA matrix of `side` from its tokens, by concatenation (differentiable: the
    functional term backpropagates through it)."""
    L, n, d = side.chunk_len, side.chunks, side.dim
    src = tokens[side.offset : side.offset + n]  # (n, r, W)
    r = src.shape[1]
    full = d // L
    rem = d - full * L
    parts = []
    if side.ab == "A":  # (r, d): chunks along columns
        if full:
            parts.append(src[:full, :, :L].permute(1, 0, 2).reshape(r, full * L))
        if rem:
            parts.append(src[full, :, :rem])
        return torch.cat(parts, dim=1) if len(parts) > 1 else parts[0].contiguous()
    if full:  # (d, r): chunks along rows, transposed in the grid
        parts.append(src[:full, :, :L].transpose(1, 2).reshape(full * L, r))
    if rem:
        parts.append(src[full, :, :rem].t())
    return torch.cat(parts, dim=0) if len(parts) > 1 else parts[0].contiguous()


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
        canon[ck] = v
    missing = [s.key for s in plan.sides if s.key not in canon]
    if missing:
        raise TokenizeError(f"{source}: {len(missing)} planned tensor(s) missing, e.g. {missing[:3]}")
    return canon


def tokenize(plan: TokenPlan, state: dict[str, torch.Tensor], source: str = "adapter",
             dtype: torch.dtype = torch.float32) -> TokenSet:
    """Adapter -> TokenSet. NaN/inf anywhere is an error naming the tensor (found via the
    per-chunk scales, so it costs no extra pass)."""
    canon = check_state_dict(plan, state, source)
    tokens = torch.empty(plan.total_tokens, plan.rank, plan.width, dtype=dtype)
    scales = torch.empty(plan.total_tokens, 2, dtype=torch.float32)
    for side in plan.sides:
        _pack(side, canon[side.key].to(dtype), tokens, scales)
    if not torch.isfinite(scales).all():
        for side in plan.sides:
            t = canon[side.key]
            if not torch.isfinite(t).all():
                bad = int((~torch.isfinite(t)).sum())
                raise TokenizeError(f"{source}: tensor {side.key!r} has {bad} NaN/inf value(s)")
        raise TokenizeError(f"{source}: values too large for {dtype} (scales overflow)")
    return TokenSet(tokens, scales, token_mask(plan))


def detokenize(plan: TokenPlan, tokens: torch.Tensor, prefix: str = "base_model.model.") -> dict[str, torch.Tensor]:
    """(T, r, W) grids -> PEFT state dict (keys as `PeftModel.save_pretrained` writes them)."""
    want = (plan.total_tokens, plan.rank, plan.width)
    if tuple(tokens.shape) != want:
        raise TokenizeError(f"token tensor has shape {tuple(tokens.shape)}, the plan expects {want}")
    return {f"{prefix}{s.key}": _unpack(s, tokens) for s in plan.sides}


def chunk_scales(tokens: torch.Tensor, plan: TokenPlan) -> torch.Tensor:
    """(T, 2) [mu, sigma] of each token over its valid entries, from zero-padded grids
    (padding adds nothing to the sums); same formula as `tokenize`'s scales."""
    count = (valid_lengths(plan) * plan.rank).to(torch.float64)  # (T,)
    mu = tokens.sum(dim=(1, 2)).double() / count
    ms = torch.linalg.vector_norm(tokens, dim=(1, 2)).double().square() / count
    return torch.stack([mu, (ms - mu.square()).clamp_min(0).sqrt()], dim=1).to(torch.float32)


def normalize(tokens: torch.Tensor, scales: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-token standardisation; works batched: tokens (..., T, r, W), scales (..., T, 2)."""
    mu = scales[..., 0, None, None]
    sigma = scales[..., 1, None, None].clamp_min(SIGMA_FLOOR)
    return torch.where(mask, (tokens - mu) / sigma, torch.zeros((), dtype=tokens.dtype))


def denormalize(normed: torch.Tensor, scales: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mu = scales[..., 0, None, None]
    sigma = scales[..., 1, None, None]
    return torch.where(mask, normed * sigma + mu, torch.zeros((), dtype=normed.dtype))
