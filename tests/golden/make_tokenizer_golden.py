"""Regenerate tests/golden/tokenizer_tiny.safetensors (the tokenizer's golden file).

    .venv/bin/python tests/golden/make_tokenizer_golden.py

It holds a seeded random LoRA adapter (rank 4) for the test backbone of tests/conftest.py
(`small_config`, vocabulary of `PROMPTS`) under `adapter/<key>`, and what the tokenizer made of
it with the `tiny` rulebook: `tokens`, `scales`, `mask`. Regenerate only on a deliberate change
of the token layout, and say so in the commit.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

RANK = 4
OUT = HERE / "tokenizer_tiny.safetensors"


def golden_plan():
    from conftest import PROMPTS, small_config

    from wizard_core.backbone.tokenizer import build_tokenizer
    from wizard_core.tokenize.plans import TokenPlan, tiny_shapes
    from wizard_core.tokenize.rulebook import Rulebook

    shapes = tiny_shapes(small_config(), vocab_size=len(build_tokenizer(PROMPTS)))
    return TokenPlan.build(Rulebook.load("tiny"), shapes, RANK)


def golden_adapter(plan):
    import torch

    g = torch.Generator().manual_seed(1234)
    return {f"base_model.model.{s.key}": torch.randn(plan.expected_shape(s), generator=g) * 0.02
            for s in plan.sides}


def main() -> None:
    from safetensors.torch import save_file

    from wizard_core.tokenize import tokenize

    plan = golden_plan()
    adapter = golden_adapter(plan)
    ts = tokenize(plan, adapter)
    tensors = {f"adapter/{k}": v for k, v in adapter.items()}
    tensors.update(tokens=ts.tokens, scales=ts.scales, mask=ts.mask.contiguous().to(dtype=__import__("torch").uint8))
    save_file(tensors, str(OUT), metadata={"rank": str(RANK), "rulebook": "tiny",
                                           "total_tokens": str(plan.total_tokens)})
    print(f"wrote {OUT} ({plan.total_tokens} tokens)")


if __name__ == "__main__":
    main()
