"""LoRA tokenization (paper App. E): rulebook (data) -> token plan -> (T, r, W) grids."""

from wizard_core.tokenize.rulebook import (
    Rulebook,
    TokenizeError,
    TokenPlan,
    linear_shapes,
    module_of,
)
from wizard_core.tokenize.tokens import (
    TokenSet,
    chunk_scales,
    denormalize,
    detokenize,
    normalize,
    pack_side,
    token_mask,
    tokenize,
    unpack_side,
    valid_lengths,
)

__all__ = [
    "Rulebook", "TokenPlan", "TokenSet", "TokenizeError", "chunk_scales", "denormalize", "detokenize",
    "linear_shapes", "module_of", "normalize", "pack_side", "token_mask", "unpack_side", "tokenize", "valid_lengths",
]
