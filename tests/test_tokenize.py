"""LoRA tokenizer: the paper's pi0.5 plan (5,929 tokens), Algorithm 1 order, bit-exact
round trips (golden file, real shapes), per-chunk scales, and clear errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from wizard_core.tokenize import (
    Rulebook,
    TokenizeError,
    TokenPlan,
    chunk_scales,
    denormalize,
    detokenize,
    normalize,
    pack_side,
    token_mask,
    tokenize,
    unpack_side,
)
from wizard_core.tokenize.plans import pi05_shapes

GOLDEN = Path(__file__).parent / "golden"
sys.path.insert(0, str(GOLDEN))

# The paper's rulebook table (App. E): pattern -> (up chunks, down chunks, pad up, pad down).
PAPER_TABLE = {
    "action_in_proj": (1, 16, None, None),
    "action_out_proj": (16, 1, None, None),
    "gemma_expert.lm_head": (2, 503, None, 257_536),
    "gemma_expert.layers...input_layernorm.dense": (2, 6, None, None),
    "gemma_expert.layers...mlp.down_proj": (8, 2, None, None),
    "gemma_expert.layers...mlp.gate_proj": (2, 8, None, None),
    "gemma_expert.layers...mlp.up_proj": (2, 8, None, None),
    "gemma_expert.layers...post_attention_layernorm.dense": (2, 6, None, None),
    "gemma_expert.layers...self_attn.k_proj": (2, 1, None, None),
    "gemma_expert.layers...self_attn.o_proj": (4, 2, None, None),
    "gemma_expert.layers...self_attn.q_proj": (2, 4, None, None),
    "gemma_expert.layers...self_attn.v_proj": (2, 1, None, None),
    "gemma_expert.norm": (2, 6, None, None),
    "paligemma.layers...mlp.down_proj": (32, 4, None, None),
    "paligemma.layers...mlp.gate_proj": (4, 32, None, None),
    "paligemma.layers...mlp.up_proj": (4, 32, None, None),
    "paligemma.layers...self_attn.k_proj": (4, 1, None, None),
    "paligemma.layers...self_attn.o_proj": (4, 4, None, None),
    "paligemma.layers...self_attn.q_proj": (4, 4, None, None),
    "paligemma.layers...self_attn.v_proj": (4, 1, None, None),
    "paligemma.lm_head": (4, 503, None, 257_536),
    "multi_modal_projector": (3, 4, 1_536, None),
    "vision_tower.layers...mlp.fc1": (3, 9, 1_536, 4_608),
    "vision_tower.layers...mlp.fc2": (9, 3, 4_608, 1_536),
    "vision_tower.layers...self_attn.k_proj": (3, 3, 1_536, 1_536),
    "vision_tower.layers...self_attn.out_proj": (3, 3, 1_536, 1_536),
    "vision_tower.layers...self_attn.q_proj": (3, 3, 1_536, 1_536),
    "vision_tower.layers...self_attn.v_proj": (3, 3, 1_536, 1_536),
    "time_mlp_in": (2, 2, None, None),
    "time_mlp_out": (2, 2, None, None),
}


@pytest.fixture(scope="module")
def pi05_plan():
    return TokenPlan.build(Rulebook.load("pi05"), pi05_shapes(), rank=16)


@pytest.fixture(scope="module")
def golden():
    from make_tokenizer_golden import golden_plan

    return golden_plan(), load_file(str(GOLDEN / "tokenizer_tiny.safetensors"))


def test_pi05_plan_reproduces_the_paper_table(pi05_plan):
    assert pi05_plan.total_tokens == 5929
    rows = {r["pattern"]: r for r in pi05_plan.table()}
    assert set(rows) == set(PAPER_TABLE)
    for pattern, (up, down, pad_up, pad_down) in PAPER_TABLE.items():
        r = rows[pattern]
        assert (r["up_chunks"], r["down_chunks"], r["pad_up"], r["pad_down"]) == (up, down, pad_up, pad_down), pattern
    assert rows["vision_tower.layers...mlp.fc1"]["count"] == 27
    assert rows["paligemma.layers...mlp.up_proj"]["count"] == 18
    n_params = sum(s.dim * 16 for s in pi05_plan.sides)
    assert 46.0e6 < n_params < 46.3e6  # the paper's "46.1M generated parameters"


def test_rulebook_cli_json(pi05_plan):
    from typer.testing import CliRunner

    from wizard_core.cli import app

    r = CliRunner().invoke(app, ["rulebook", "--backbone", "pi05", "--rank", "16", "--format", "json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.output[r.output.index("{"):])
    assert data["total_tokens"] == 5929
    assert sum(c["tokens"] for c in data["components"]) == 5929
    for c in data["components"]:
        assert set(c) == {"pattern", "count", "shape", "up_chunks", "down_chunks", "pad_up", "pad_down", "tokens"}
        assert (c["up_chunks"], c["down_chunks"]) == PAPER_TABLE[c["pattern"]][:2]
    bad = CliRunner().invoke(app, ["rulebook", "--backbone", "gpt9"])
    assert bad.exit_code != 0 and "gpt9" in bad.output


def test_algorithm1_order(pi05_plan):
    keys = [s.key for s in pi05_plan.sides]
    assert keys[0] == "model.action_in_proj.lora_A.weight"
    assert keys[1] == "model.action_in_proj.lora_B.weight"
    assert keys[2].startswith("model.action_out_proj")
    assert "gemma_expert.lm_head" in keys[4]
    assert "gemma_expert.model.layers.0.input_layernorm" in keys[6]
    assert keys[-1] == "model.time_mlp_out.lora_B.weight"

    def first(sub):
        return next(i for i, k in enumerate(keys) if sub in k)

    order = [".gemma_expert.model.layers.0.", ".gemma_expert.model.layers.17.", ".gemma_expert.model.norm",
             ".paligemma.lm_head", ".language_model.layers.0.", ".language_model.layers.1.",
             ".multi_modal_projector", ".vision_tower.", "time_mlp_in", "time_mlp_out"]
    idx = [first(s) for s in order]
    assert idx == sorted(idx)
    # layer 2 comes before layer 10 (numeric, not lexicographic)
    assert first(".language_model.layers.2.") < first(".language_model.layers.10.")
    offsets = [s.offset for s in pi05_plan.sides]
    assert offsets == sorted(offsets) and offsets[0] == 0


def test_golden_tokens_bit_exact(golden):
    plan, g = golden
    adapter = {k[len("adapter/"):]: v for k, v in g.items() if k.startswith("adapter/")}
    ts = tokenize(plan, adapter)
    assert torch.equal(ts.tokens, g["tokens"])
    assert torch.equal(ts.scales, g["scales"])
    assert torch.equal(ts.mask, g["mask"].bool())
    back = detokenize(plan, g["tokens"])
    assert set(back) == set(adapter)
    for k, v in adapter.items():
        assert torch.equal(back[k], v), k
    assert not ts.tokens[~ts.mask].any()  # padding is zero


def test_real_pi05_round_trip_bit_exact_streaming(pi05_plan):
    """Every real-shape tensor (random values) survives pack -> unpack bit for bit; tensors are
    made and checked one at a time so memory stays at one token tensor (~190 MB)."""
    plan = pi05_plan
    tokens = torch.full((plan.total_tokens, plan.rank, plan.width), 7.0)  # padding must be re-zeroed
    g = torch.Generator().manual_seed(0)
    for side in plan.sides:
        t = torch.randn(plan.expected_shape(side), generator=g)
        pack_side(plan, side.key, t, tokens)
        assert torch.equal(unpack_side(plan, side.key, tokens), t), side.key
    mask = token_mask(plan)
    assert not tokens[~mask].any()
    assert int(mask.sum()) == sum(s.dim * plan.rank for s in plan.sides)


def test_scales_are_per_chunk_mean_and_std(golden):
    plan, g = golden
    tokens, mask = g["tokens"], g["mask"].bool()
    scales = chunk_scales(tokens, plan)
    for i in (0, 5, plan.total_tokens - 1):
        vals = tokens[i][mask[i]].double()
        assert scales[i, 0].item() == pytest.approx(vals.mean().item(), rel=1e-5, abs=1e-9)
        assert scales[i, 1].item() == pytest.approx(vals.std(unbiased=False).item(), rel=1e-4)
    normed = normalize(tokens, scales, mask)
    m = normed[mask]
    assert abs(m.mean().item()) < 0.05 and not normed[~mask].any()
    torch.testing.assert_close(denormalize(normed, scales, mask), tokens, atol=1e-6, rtol=1e-5)


def test_unknown_key_is_unexpected_topology(golden):
    plan, g = golden
    adapter = {k[len("adapter/"):]: v for k, v in g.items() if k.startswith("adapter/")}
    adapter["base_model.model.model.some_new_head.lora_A.weight"] = torch.zeros(4, 8)
    with pytest.raises(TokenizeError, match=r"Unexpected layer topology.*some_new_head"):
        tokenize(plan, adapter)
    with pytest.raises(TokenizeError, match="Unexpected layer topology"):
        Rulebook.load("pi05").classify("model.mystery.linear")


def test_shape_mismatch_and_nan_are_named(golden):
    plan, g = golden
    adapter = {k[len("adapter/"):]: v.clone() for k, v in g.items() if k.startswith("adapter/")}
    key = next(iter(adapter))
    bad = dict(adapter)
    bad[key] = torch.zeros(adapter[key].shape[0] + 1, adapter[key].shape[1])
    with pytest.raises(TokenizeError, match=r"has shape .* the plan expects"):
        tokenize(plan, bad, source="snap.safetensors")
    bad = dict(adapter)
    bad[key] = adapter[key].clone()
    bad[key][0, 0] = float("nan")
    with pytest.raises(TokenizeError, match=r"snap.safetensors: tensor .* NaN"):
        tokenize(plan, bad, source="snap.safetensors")
    bad = dict(adapter)
    del bad[key]
    with pytest.raises(TokenizeError, match="missing"):
        tokenize(plan, bad)
    with pytest.raises(TokenizeError, match="token tensor has shape"):
        detokenize(plan, torch.zeros(3, 4, 64))


def test_derived_rule_is_ceil_dim_over_width():
    rb = Rulebook.load("tiny")
    shapes = {"model.action_in_proj": (130, 32), "model.time_mlp_in": (64, 64),
              "model.paligemma_with_expert.paligemma.lm_head": (300, 128)}
    plan = TokenPlan.build(rb, shapes, rank=2)
    by = plan.by_key
    assert by["model.action_in_proj.lora_B.weight"].chunks == 3  # ceil(130 / 64)
    assert by["model.action_in_proj.lora_B.weight"].padded == 192
    assert by["model.paligemma_with_expert.paligemma.lm_head.lora_B.weight"].chunks == 5


def test_real_adapter_from_peft_tokenizes(tiny_backbone, small_cfg):
    """Keys as PEFT saves them (tiny backbone, all-linear LoRA) fit the tiny plan exactly."""
    import copy

    from wizard_core.lora import LoraSettings, attach_lora, lora_state_dict
    from wizard_core.tokenize.plans import plan_for_model

    base = copy.deepcopy(tiny_backbone.policy)
    plan = plan_for_model(base, rank=4, rulebook="tiny")
    pm = attach_lora(base, LoraSettings(rank=4, alpha=4))
    sd = lora_state_dict(pm)
    ts = tokenize(plan, sd)
    back = detokenize(plan, ts.tokens)
    assert set(back) == set(sd) and all(torch.equal(back[k], sd[k]) for k in sd)


def test_plan_follows_the_experts_lora_targets(tiny_backbone):
    """With `lora.targets` naming a subset, the plan holds exactly those modules, so an expert
    trained on them tokenizes and round-trips; a pattern that matches nothing is named."""
    import copy

    from wizard_core.lora import LoraConfigError, LoraSettings, attach_lora, lora_state_dict
    from wizard_core.tokenize.plans import plan_for_model

    targets = [r"model\.action_(in|out)_proj", r"model\.paligemma_with_expert\.gemma_expert\.model\.layers\..*"]
    base = copy.deepcopy(tiny_backbone.policy)
    plan = plan_for_model(base, rank=2, rulebook="tiny", targets=targets)
    full = plan_for_model(base, rank=2, rulebook="tiny")
    assert 0 < plan.total_tokens < full.total_tokens
    assert all(m.startswith(("model.action_", "model.paligemma_with_expert.gemma_expert.model.layers."))
               for m in plan.shapes)
    pm = attach_lora(base, LoraSettings(rank=2, alpha=2, targets=targets))
    sd = lora_state_dict(pm)
    back = detokenize(plan, tokenize(plan, sd).tokens)
    assert set(back) == set(sd) and all(torch.equal(back[k], sd[k]) for k in sd)
    with pytest.raises(TokenizeError, match="missing"):  # the all-linear plan wants modules it never trained
        tokenize(full, sd)
    with pytest.raises(LoraConfigError, match="matches no Linear module"):
        plan_for_model(base, rank=2, rulebook="tiny", targets=[r"model\.no_such_proj"])
