"""The oracle ladder: the expert round trip is the expert, and the gains are what they say."""

from __future__ import annotations

import copy

import pytest
import torch
from conftest import chunk, make_obs


def test_expert_round_trip_reproduces_the_experts_action_chunks(tiny_backbone, small_cfg, tmp_path):
    """Tokens -> per-chunk normalisation -> true scales -> detokenize -> the generate path's
    writer -> plain PEFT: the same action chunks as the expert, to float tolerance."""
    from peft import PeftModel

    from wizard_core.evaluate.ladder import _round_trip
    from wizard_core.lora import LoraSettings, attach_lora, load_merged, save_adapter
    from wizard_core.metanet.generate import AdapterTemplate
    from wizard_core.tokenize.plans import plan_for_model

    settings = LoraSettings(rank=4, alpha=8)
    torch.manual_seed(0)
    pm = attach_lora(copy.deepcopy(tiny_backbone.policy), settings)
    with torch.no_grad():
        for n, p in pm.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.05)
    expert = save_adapter(pm, tmp_path / "expert")
    plan = plan_for_model(tiny_backbone.policy, 4, "tiny")
    rt = _round_trip(plan, AdapterTemplate(tiny_backbone.policy, settings), expert, tmp_path / "rt")
    pre, _ = tiny_backbone.make_processors()
    obs = make_obs(small_cfg, seed=3)
    want = chunk(PeftModel.from_pretrained(copy.deepcopy(tiny_backbone.policy), str(expert)), pre, obs)
    got = chunk(PeftModel.from_pretrained(copy.deepcopy(tiny_backbone.policy), str(rt)), pre, obs)
    base = chunk(copy.deepcopy(tiny_backbone.policy), pre, obs)
    assert not torch.allclose(want, base, atol=1e-3)  # the expert matters ...
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)  # ... and survives the round trip
    torch.testing.assert_close(chunk(load_merged(tiny_backbone.policy, rt), pre, obs), want, atol=1e-4, rtol=1e-4)


def test_gains_and_render():
    from wizard_core.evaluate.ladder import render, summarize

    errors = {"base": {"a": 1.0, "b": 2.0}, "expert": {"a": 0.5, "b": 1.0}, "wizard": {"a": 0.75, "b": 2.0},
              "mean-adapter": {"a": 1.0, "b": 2.5}}
    s = summarize(errors)
    assert s["expert"]["gain"] == pytest.approx(1.0) and s["base"]["gain"] == pytest.approx(0.0)
    assert s["wizard"]["gain"] == pytest.approx(0.25)  # (0.5 + 0) / 2
    assert s["wizard"]["gain_of_means"] == pytest.approx((1.5 - 1.375) / (1.5 - 0.75))
    assert s["mean-adapter"]["gain"] == pytest.approx(-0.25)
    lad = {"fold": "goal", "errors": {"train": errors, "heldout": errors},
           "summary": {"train": s, "heldout": s}, "weight_space": {}, "expert_spread": None, "embedding_separation": None}
    md, csv_text = render(lad)
    assert "| held-out tasks | 2 |" in md and "25.0%" in md
    assert csv_text.splitlines()[0] == "split,row,task,action_error,gain" and len(csv_text.splitlines()) == 1 + 2 * 8


def test_a_task_whose_expert_does_not_beat_the_base_is_left_out_of_the_mean_gain():
    """There the ratio's sign flips: a row worse than the base (1.3 > 1.0 on task c) would add
    +150% to the mean gain."""
    from wizard_core.evaluate.ladder import render, summarize

    errors = {"base": {"a": 1.0, "c": 1.0}, "expert": {"a": 0.5, "c": 1.2}, "wizard": {"a": 0.75, "c": 1.3}}
    s = summarize(errors)
    assert s["wizard"]["gain"] == pytest.approx(0.5) and s["wizard"]["no_gain_tasks"] == ["c"]
    assert s["wizard"]["gain_of_means"] == pytest.approx((1.0 - 1.025) / (1.0 - 0.85))
    lad = {"fold": "tasks", "errors": {"train": {}, "heldout": errors}, "summary": {"train": {}, "heldout": s},
           "weight_space": {}}
    md, csv_text = render(lad)
    assert "held-out tasks: the expert does not beat the base on c, left out of the mean gain." in md
    assert "heldout,wizard,c,1.300000," in csv_text.splitlines()


def test_a_shrunk_meta_network_gets_its_unshrunk_row_and_the_inner_choice_in_the_ladder():
    from wizard_core.evaluate.ladder import KERNEL, ROWS, UNSHRUNK, render, summarize, with_rows

    i = ROWS.index("wizard") + 1
    assert with_rows(ROWS, (UNSHRUNK,))[i] == UNSHRUNK and len(with_rows(ROWS, (UNSHRUNK,))) == len(ROWS) + 1
    assert with_rows(ROWS, (UNSHRUNK, KERNEL))[i:i + 2] == (UNSHRUNK, KERNEL)
    errors = {"base": {"a": 1.0}, "expert": {"a": 0.5}, "wizard": {"a": 0.75}, UNSHRUNK: {"a": 1.25}}
    s = summarize(errors)
    shrink = {"lambda": 0.5, "left_out": ["libero_object/03"], "scored": ["libero_object/03"], "inner_train_tasks": 31,
              "mean_error": {"base": 1.0, "0": 0.9, "0.5": 0.8, "1": 1.1}}
    lad = {"fold": "tasks", "errors": {"train": {}, "heldout": errors}, "summary": {"train": {}, "heldout": s},
           "weight_space": {}, "shrink": shrink}
    md, csv_text = render(lad)
    header = next(line for line in md.splitlines() if line.startswith("| split | tasks |"))
    assert "| wizard | wizard-unshrunk | mean-adapter |" in header
    assert "0.750 (50.0% [50.0%]) | 1.250 (-50.0% [-50.0%])" in md
    assert "lam = 0.5, chosen on an inner fold" in md and "left out of 32" in md and "0.5 0.800" in md
    assert f"heldout,{UNSHRUNK},a,1.250000," in csv_text
    plain = render({**lad, "errors": {"train": {}, "heldout": {k: v for k, v in errors.items() if k != UNSHRUNK}},
                    "shrink": None})[0]
    assert UNSHRUNK not in plain


def test_the_suite_mean_reference_averages_only_the_suites_training_experts(tmp_path):
    import torch

    from wizard_core.evaluate.baselines import average_adapters, suite_training_experts
    from wizard_core.io.tensors import save_file

    for task, v in (("libero_goal/00", 1.0), ("libero_goal/01", 5.0), ("libero_goal/03", 3.0), ("libero_object/00", 7.0)):
        d = tmp_path / "experts" / task / "adapter"
        d.mkdir(parents=True)
        (d / "adapter_config.json").write_text("{}")
        save_file({"w": torch.full((2,), v)}, str(d / "adapter_model.safetensors"))
    got = suite_training_experts("tasks", tmp_path / "experts", "libero_goal")  # goal 01 is held out there
    assert [p.parent.name for p in got] == ["00", "03"]
    assert suite_training_experts("goal", tmp_path / "experts", "libero_goal") == []
    from safetensors.torch import load_file

    out = average_adapters(got, tmp_path / "suite-mean", {"generator": "suite-mean"})
    assert torch.equal(load_file(str(out / "adapter_model.safetensors"))["w"], torch.full((2,), 2.0))
