"""`wizard check-paper` at test size: one layer of each stack at the real pi0.5 widths, every step
of the paper profile's path, the JSON it writes. (`make paper-check` runs the full depth.)"""

from __future__ import annotations

import json

import pytest

from wizard_core.paper_check import STEP_NAMES, PaperCheckConfig, rulebook, run_check


@pytest.mark.slow
def test_every_step_runs_at_the_real_widths_and_is_recorded(tmp_path):
    from safetensors import safe_open

    cfg = PaperCheckConfig(layers=1, vision_layers=1, vocab_size=None, image_size=56, frames=4, episodes=3,
                           channels=[16, 16, 16, 32])
    lines: list[str] = []
    rep = run_check(cfg, tmp_path / "paper_check.json", work=tmp_path / "work", log=lines.append)
    assert json.loads((tmp_path / "paper_check.json").read_text()) == rep and rep["complete"] is True
    assert [s["name"] for s in rep["steps"]] == list(STEP_NAMES) and len(lines) == len(STEP_NAMES)
    assert all(s["seconds"] >= 0 and 0 < s["peak_anon_gb"] <= s["peak_rss_gb"] for s in rep["steps"])
    assert rep["peak_rss_gb"] == max(s["peak_rss_gb"] for s in rep["steps"])
    # one Gemma layer of width 2048 (MLP 16,384) and one SigLIP layer of width 1152 (MLP 4,304)
    work = tmp_path / "work"
    with safe_open(str(work / "backbone" / "model.safetensors"), "pt") as f:
        up = f.get_slice("model.paligemma_with_expert.paligemma.model.language_model.layers.0.mlp.up_proj.weight")
        vis = f.get_slice("model.paligemma_with_expert.paligemma.model.vision_tower.vision_model.encoder.layers.0."
                          "mlp.fc1.weight")
        assert up.get_shape() == [16384, 2048] and up.get_dtype() == "BF16"
        assert vis.get_shape() == [4304, 1152] and vis.get_dtype() == "F32"
        assert not any(".layers.1." in k for k in f.keys())
    # the generated adapter is a plain PEFT folder, planned by the pi05 rulebook (lm_heads derived here)
    from wizard_core.backbone import load_backbone
    from wizard_core.lora import load_adapter
    from wizard_core.tokenize.plans import plan_for_model

    bb = load_backbone(work / "backbone")
    assert rep["parameters"] == bb.num_parameters
    assert rep["tokens"] == plan_for_model(bb.policy, 16, rulebook(cfg)).total_tokens
    pm = load_adapter(bb.policy, work / "generated")  # strict: every planned LoRA key, no other
    assert sum(1 for n, _ in pm.named_modules() if n.endswith("lora_A")) == 30
    assert "next observation" in lines[-1] and "(1, 3, 56, 56)" in lines[-1]


def test_bad_sizes_are_named():
    with pytest.raises(ValueError, match="patch 14"):
        PaperCheckConfig(image_size=100)
    with pytest.raises(ValueError, match="layers must be positive"):
        PaperCheckConfig(layers=0)
