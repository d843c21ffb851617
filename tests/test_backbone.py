"""The tiny pi0.5 has the real pi0.5's module tree, runs select_action, saves and reloads."""

from __future__ import annotations

import pytest
import torch
from conftest import PROMPTS, chunk, make_obs

from wizard_core.backbone import BackboneError, build_backbone, load_backbone, policy_config, tiny_pi05_patch
from wizard_core.backbone.tokenizer import PromptError, check_prompt
from wizard_core.lora import linear_module_names, name_patterns


@pytest.fixture(scope="module")
def real_pi05_patterns():
    """The real pi0.5 (4.1B parameters) built on the meta device: shapes without memory."""
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    from wizard_core.backbone import BackboneConfig

    config = policy_config(BackboneConfig(), image_size=224)
    config.device = "meta"
    with torch.device("meta"):
        real = PI05Policy(config)
    n = sum(p.numel() for p in real.parameters())
    return name_patterns(linear_module_names(real)), n


def test_tiny_linear_patterns_equal_real_pi05(tiny_backbone, real_pi05_patterns):
    real_patterns, n_real = real_pi05_patterns
    assert n_real > 4.0e9  # it really is the full model
    tiny = name_patterns(linear_module_names(tiny_backbone.policy))
    assert tiny == real_patterns
    assert any("time_mlp_in" in p for p in tiny) and any("lm_head" in p for p in tiny)


def test_tiny_sizes_follow_the_spec(tiny_backbone, small_cfg):
    m = tiny_backbone.policy.model
    spec = small_cfg.tiny
    lm = m.paligemma_with_expert.paligemma.model.language_model
    assert lm.layers[0].self_attn.q_proj.weight.shape == (8 * spec.head_dim, spec.vlm_width)
    assert len(lm.layers) == spec.depth
    assert m.action_in_proj.out_features == spec.expert_width
    vt = m.paligemma_with_expert.paligemma.model.vision_tower.vision_model
    assert len(vt.encoder.layers) == spec.vision_depth
    assert vt.embeddings.patch_embedding.kernel_size == (spec.patch_size, spec.patch_size)
    assert tiny_backbone.num_parameters < 1_000_000


def test_patch_is_restored_after_construction(small_cfg):
    import lerobot.policies.pi05.modeling_pi05 as m

    before = (m.get_gemma_config, m.PaliGemmaForConditionalGenerationWithPiGemma, m.PiGemmaForCausalLM)
    with tiny_pi05_patch(small_cfg.tiny, 100):
        assert m.get_gemma_config is not before[0]
    assert (m.get_gemma_config, m.PaliGemmaForConditionalGenerationWithPiGemma, m.PiGemmaForCausalLM) == before
    assert m.get_gemma_config("gemma_2b").width == 2048


def test_select_action_shape_and_determinism(tiny_backbone, small_cfg):
    pre, post = tiny_backbone.make_processors()
    obs = make_obs(small_cfg)
    a1, a2 = chunk(tiny_backbone.policy, pre, obs), chunk(tiny_backbone.policy, pre, obs)
    assert a1.shape == (1, small_cfg.chunk_size, 7)
    assert torch.isfinite(a1).all() and torch.equal(a1, a2)
    tiny_backbone.policy.reset()
    action = post(tiny_backbone.policy.select_action(pre(dict(obs))))
    assert action.shape == (1, 7)


def test_save_load_roundtrip_reproduces_actions(tiny_backbone, small_cfg, tmp_path):
    pre, _ = tiny_backbone.make_processors()
    obs = make_obs(small_cfg, seed=1)
    want = chunk(tiny_backbone.policy, pre, obs)
    path = tiny_backbone.save(tmp_path / "backbone")
    assert (path / "config.json").is_file() and (path / "model.safetensors").is_file()
    loaded = load_backbone(path)
    pre2, _ = loaded.make_processors()
    assert torch.equal(chunk(loaded.policy, pre2, obs), want)
    assert loaded.tokenizer.get_vocab() == tiny_backbone.tokenizer.get_vocab()


def test_a_bfloat16_backbone_loads_with_the_dtypes_lerobot_built_it_with(small_cfg, tmp_path):
    """The loader constructs without initialising and streams the weights in; each tensor keeps
    lerobot's dtype (the action projections and the vision tower stay float32 in a bf16 policy)."""
    from dataclasses import replace

    from wizard_core.backbone import build_backbone

    built = build_backbone(replace(small_cfg, dtype="bfloat16"))
    want = {n: (p.dtype, p.detach().clone()) for n, p in built.policy.state_dict().items()}
    assert {d for d, _ in want.values()} == {torch.bfloat16, torch.float32}
    loaded = load_backbone(built.save(tmp_path / "bf16"))
    got = loaded.policy.state_dict()
    assert set(got) == set(want)
    for name, (dtype, value) in want.items():
        assert got[name].dtype == dtype and torch.equal(got[name], value), name


def test_a_misshapen_checkpoint_tensor_is_named(tiny_backbone, tmp_path):
    from safetensors.torch import load_file, save_file

    path = tiny_backbone.save(tmp_path / "bad")
    state = load_file(str(path / "model.safetensors"))
    key = "model.action_in_proj.weight"
    state[key] = state[key][:, :-1].contiguous()
    save_file(state, str(path / "model.safetensors"))
    with pytest.raises(BackboneError, match=r"action_in_proj.weight' has shape"):
        load_backbone(path)
    del state[key]
    save_file(state, str(path / "model.safetensors"))
    with pytest.raises(BackboneError, match=r"missing \['model.action_in_proj.weight'\]"):
        load_backbone(path)


def test_missing_checkpoint_is_named(tmp_path):
    with pytest.raises(BackboneError, match="does not exist: .*nowhere"):
        load_backbone(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BackboneError, match="has no config.json"):
        load_backbone(tmp_path / "empty")


def test_pretrained_kind_without_path_is_an_error():
    from wizard_core.backbone import BackboneConfig

    with pytest.raises(ValueError, match="checkpoint is required"):
        BackboneConfig(kind="pretrained")


def test_pretrained_kind_with_missing_path_is_named(tmp_path):
    from wizard_core.backbone import BackboneConfig

    with pytest.raises(BackboneError, match="missing-ckpt"):
        build_backbone(BackboneConfig(kind="pretrained", checkpoint=str(tmp_path / "missing-ckpt")))


def test_tokenizer_covers_prompts_and_state_text_and_encodes_any_text(tiny_backbone):
    from wizard_core.backbone.tokenizer import build_tokenizer, unseen_words, words

    tok = tiny_backbone.tokenizer
    text = f"Task: {PROMPTS[1]}, State: 0 17 255;\nAction: "
    ids = tok(text)["input_ids"]
    assert tok.unk_token_id not in ids and len(ids) == 1 + len(words(text))  # [BOS] + one token a word
    check_prompt(tok, PROMPTS[2])
    assert all(unseen_words(tok, p) == [] for p in PROMPTS)
    odd = "Juggle the xylophone über ☃"  # unseen words, a non-ASCII letter, a symbol: spelled, never [UNK]
    check_prompt(tok, odd)
    assert tok.unk_token_id not in tok(odd)["input_ids"]
    assert unseen_words(tok, odd) == ["juggle", "xylophone", "über", "☃"]
    assert "<0xE2>" in tok.convert_ids_to_tokens(tok("☃")["input_ids"])
    with pytest.raises(PromptError, match="empty prompt"):
        check_prompt(tok, "  ")
    assert build_tokenizer(PROMPTS).get_vocab() == tok.get_vocab()  # deterministic
