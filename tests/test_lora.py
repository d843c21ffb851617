"""LoRA with PEFT on the tiny pi0.5: zero-B is a no-op, training changes outputs, save/load is exact."""

from __future__ import annotations

import copy
import json

import pytest
import torch
from conftest import chunk, make_obs

from wizard_core.lora import (
    LoraConfigError,
    LoraSettings,
    attach_lora,
    linear_module_names,
    load_adapter,
    load_merged,
    lora_state_dict,
    resolve_targets,
    save_adapter,
)


@pytest.fixture()
def base(tiny_backbone):
    return copy.deepcopy(tiny_backbone.policy)


def _train_batch(cfg, tiny_backbone, n=2):
    pre, _ = tiny_backbone.make_processors()
    batch = pre(make_obs(cfg, seed=5))
    batch = {k: (v.repeat(n, *[1] * (v.dim() - 1)) if torch.is_tensor(v) else v) for k, v in batch.items()}
    batch["action"] = torch.randn(n, cfg.chunk_size, 7, generator=torch.Generator().manual_seed(0))
    return batch


def test_default_targets_every_linear(base):
    names = resolve_targets(base, "all-linear")
    assert names == linear_module_names(base)
    assert any(n.endswith("paligemma.lm_head") for n in names)
    assert any(n.endswith("gemma_expert.lm_head") for n in names)


def test_target_matching_nothing_is_named(base):
    with pytest.raises(LoraConfigError, match=r"'.*nonexistent_proj' matches no Linear"):
        attach_lora(base, LoraSettings(rank=2, alpha=2, targets=[r".*nonexistent_proj"]))


def test_zero_b_leaves_actions_unchanged(tiny_backbone, small_cfg, base):
    pre, _ = tiny_backbone.make_processors()
    obs = make_obs(small_cfg, seed=2)
    want = chunk(base, pre, obs)
    pm = attach_lora(base, LoraSettings(rank=4, alpha=4))
    lora_b = [p for n, p in pm.named_parameters() if "lora_B" in n]
    assert lora_b and all(torch.count_nonzero(p) == 0 for p in lora_b)
    lora_a = [p for n, p in pm.named_parameters() if "lora_A" in n]
    assert any(torch.count_nonzero(p) > 0 for p in lora_a)  # Gaussian A
    assert torch.equal(chunk(pm, pre, obs), want)


def test_training_changes_outputs_and_only_lora(tiny_backbone, small_cfg, base):
    pre, _ = tiny_backbone.make_processors()
    obs = make_obs(small_cfg, seed=3)
    before = chunk(base, pre, obs)
    frozen = {n: p.detach().clone() for n, p in base.named_parameters()}
    pm = attach_lora(base, LoraSettings(rank=4, alpha=4))
    trainable = [p for p in pm.parameters() if p.requires_grad]
    assert trainable and all(("lora_" in n) for n, p in pm.named_parameters() if p.requires_grad)
    opt = torch.optim.AdamW(trainable, lr=1e-2)
    batch = _train_batch(small_cfg, tiny_backbone)
    pm.train()
    for _ in range(3):
        loss, _ = pm(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = chunk(pm, pre, obs)
    assert not torch.allclose(after, before)
    for n, p in pm.base_model.model.named_parameters():
        if "lora_" not in n:
            key = n.replace(".base_layer", "")
            assert torch.equal(p, frozen[key]), n


def test_save_load_reproduces_select_action(tiny_backbone, small_cfg, base, tmp_path):
    from safetensors.torch import load_file

    pre, post = tiny_backbone.make_processors()
    obs = make_obs(small_cfg, seed=4)
    pm = attach_lora(copy.deepcopy(base), LoraSettings(rank=4, alpha=8))
    with torch.no_grad():  # give B non-zero values so the adapter matters
        for n, p in pm.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.05)
    want = chunk(pm, pre, obs)
    path = save_adapter(pm, tmp_path / "adapter")
    assert {"adapter_config.json", "adapter_model.safetensors"} <= {p.name for p in path.iterdir()}
    saved = load_file(str(path / "adapter_model.safetensors"))
    assert set(saved) == set(lora_state_dict(pm))
    assert all("lora_" in k for k in saved)  # no base weights leak into the adapter
    assert json.loads((path / "adapter_config.json").read_text())["r"] == 4

    from peft import PeftModel  # the standard loader, unchanged

    loaded = PeftModel.from_pretrained(copy.deepcopy(base), str(path))
    assert torch.equal(chunk(loaded, pre, obs), want)
    torch.manual_seed(7)
    pm.reset()
    a1 = post(pm.select_action(pre(dict(obs))))
    torch.manual_seed(7)
    loaded.reset()
    a2 = post(loaded.select_action(pre(dict(obs))))
    assert torch.equal(a1, a2)

    merged = load_merged(base, path)
    assert not any("lora_" in n for n, _ in merged.named_parameters())
    torch.testing.assert_close(chunk(merged, pre, obs), want, atol=1e-4, rtol=1e-4)


def test_missing_or_unexpected_adapter_keys_are_errors(base, tmp_path):
    """PEFT only warns when a file lacks a tensor (it stays at its init) or carries a stray one."""
    from safetensors.torch import load_file, save_file

    from wizard_core.lora import AdapterKeyError

    torch.manual_seed(0)
    path = save_adapter(attach_lora(copy.deepcopy(base), LoraSettings(rank=4, alpha=4)), tmp_path / "ok")
    load_adapter(copy.deepcopy(base), path)  # complete: loads
    sd = load_file(str(path / "adapter_model.safetensors"))
    dropped = sorted(sd)[0]
    for name, bad in (("missing", {k: v for k, v in sd.items() if k != dropped}),
                      ("unexpected", {**sd, "base_model.model.nowhere.lora_A.weight": torch.zeros(4, 4)})):
        d = tmp_path / name
        d.mkdir()
        (d / "adapter_config.json").write_text((path / "adapter_config.json").read_text())
        save_file(bad, str(d / "adapter_model.safetensors"))
        with pytest.raises(AdapterKeyError, match=f"1 {name} key"):
            load_merged(base, d)


def test_load_adapter_missing_files_is_named(base, tmp_path):
    with pytest.raises(FileNotFoundError, match="adapter_config.json"):
        load_adapter(base, tmp_path)


def test_bad_lora_settings():
    with pytest.raises(ValueError, match="rank must be positive, got 0"):
        LoraSettings(rank=0)
    with pytest.raises(ValueError, match="init must be one of"):
        LoraSettings(init="xavier")


def test_a_scaled_adapter_merges_to_the_same_update_times_the_scale(base, tmp_path):
    """The closed loop's expert-x<s> rows: B <- s*B, so every merged weight moves s times as far."""
    from wizard_core.evaluate.baselines import scale_adapter

    pm = attach_lora(copy.deepcopy(base), LoraSettings(rank=2, alpha=4))
    with torch.no_grad():
        for n, p in pm.named_parameters():
            if "lora_B" in n:
                p.normal_(generator=torch.Generator().manual_seed(len(n)))
    save_adapter(pm, tmp_path / "expert")
    half = scale_adapter(tmp_path / "expert", 0.5, tmp_path / "half")
    w0 = dict(base.named_parameters())
    full = dict(load_merged(base, tmp_path / "expert").named_parameters())
    got = dict(load_merged(base, half).named_parameters())
    moved = [k for k in w0 if not torch.equal(full[k], w0[k])]
    assert moved  # the expert changes the policy
    for k in w0:
        torch.testing.assert_close(got[k] - w0[k], 0.5 * (full[k] - w0[k]), rtol=1e-4, atol=1e-6)
    assert json.loads((half / "adapter_config.json").read_text()) == json.loads(
        (tmp_path / "expert" / "adapter_config.json").read_text())
    from wizard_core.io.tensors import save_file

    (tmp_path / "a_only").mkdir()
    save_file({"x.lora_A.weight": torch.ones(2, 2)}, str(tmp_path / "a_only" / "adapter_model.safetensors"))
    with pytest.raises(ValueError, match="a_only.*no lora_B"):
        scale_adapter(tmp_path / "a_only", 0.5, tmp_path / "bad")
