"""Tokenizer throughput: tokenize + detokenize of a full real-pi0.5 r=16 adapter (~46M
parameters, random values of the real shapes from lerobot's PI05 on the `meta` device)
against a plain memcpy of the same bytes, measured side by side in this run.
Target: tokenize + detokenize within 4x of the memcpy.

Run: `.venv/bin/python bench/bench_tokenize.py` (part of `make bench`).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from common import median_time

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    from wizard_core.tokenize import Rulebook, TokenPlan, detokenize, tokenize
    from wizard_core.tokenize.plans import pi05_shapes

    torch.set_num_threads(1)
    plan = TokenPlan.build(Rulebook.load("pi05"), pi05_shapes(), rank=16)
    g = torch.Generator().manual_seed(0)
    adapter = {f"base_model.model.{s.key}": torch.randn(plan.expected_shape(s), generator=g) * 0.01
               for s in plan.sides}
    n_params = sum(v.numel() for v in adapter.values())
    src = torch.cat([v.reshape(-1) for v in adapter.values()])
    def memcpy():  # a fresh buffer, as tokenize and detokenize must make one
        src.clone()

    state = {}

    def tok():
        state["ts"] = tokenize(plan, adapter)

    def detok():
        detokenize(plan, state["ts"].tokens)

    t_copy = median_time(memcpy)
    t_tok = median_time(tok)
    t_detok = median_time(detok)
    ratio = (t_tok + t_detok) / t_copy
    res = {"parameters": n_params, "tokens": plan.total_tokens, "memcpy_s": t_copy,
           "tokenize_s": t_tok, "detokenize_s": t_detok,
           "ratio_vs_memcpy": ratio, "target": 4.0}
    print(f"real pi0.5 r=16 adapter: {n_params / 1e6:.1f}M params -> {plan.total_tokens} tokens of 16x512")
    print(f"  memcpy (clone) of the bytes:  {t_copy * 1e3:8.1f} ms")
    print(f"  tokenize (incl. scales):      {t_tok * 1e3:8.1f} ms")
    print(f"  detokenize:                   {t_detok * 1e3:8.1f} ms")
    print(f"  (tokenize + detokenize) / memcpy = {ratio:.2f}x  (target <= 4x)")
    out = ROOT / "bench" / "results" / "tokenize.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
