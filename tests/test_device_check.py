"""`wizard check-device` at test size on the CPU: the paper check's steps, then the generation,
expert-throughput and rollout measurements, with and without the simulator, and the batch
halving on out-of-memory. (`scripts/device_check.sh` runs the full size on a GPU.)"""

from __future__ import annotations

import json

import pytest
import torch

from wizard_core.device_check import MEASURE_NAMES, DeviceCheckConfig, run_device_check
from wizard_core.paper_check import STEP_NAMES

SMALL = dict(layers=1, vision_layers=1, vocab_size=None, image_size=56, frames=4, episodes=3,
             channels=[16, 16, 16, 32], batch_size=2, throughput_steps=3, generate_repeats=2, rollout_actions=6,
             replan_every=3)


@pytest.mark.slow
def test_with_the_simulator_every_step_and_rate_is_recorded(tmp_path):
    lines: list[str] = []
    rep = run_device_check(DeviceCheckConfig(**SMALL), tmp_path / "device_check.json", work=tmp_path / "w",
                           log=lines.append)
    assert json.loads((tmp_path / "device_check.json").read_text()) == rep and rep["complete"] is True
    assert [s["name"] for s in rep["steps"]] == list(STEP_NAMES) + list(MEASURE_NAMES)
    assert rep["device"] == "cpu" and rep["skipped"] == {}
    assert rep["generate_s"] > 0 and rep["expert_step_s"] > 0 and rep["rollout_steps_per_s"] > 0
    assert rep["expert_samples_per_s"] == pytest.approx(2 / rep["expert_step_s"], rel=0.01)
    assert rep["expert_batch_size"] == 2 and rep["expert_oom_batch_sizes"] == []
    assert rep["rollout_source"] == "LIBERO simulator"
    assert "next observation" in lines[len(STEP_NAMES) - 1]


def test_without_the_simulator_the_policy_acts_on_synthetic_frames_and_oom_halves_the_batch(
        tmp_path, monkeypatch, tiny_backbone):
    import copy

    import wizard_core.device_check as dc
    import wizard_core.experts.train as et
    from wizard_core.backbone import Backbone
    from wizard_core.lora import LoraSettings, attach_lora

    monkeypatch.setattr(dc, "sim_available", lambda: "robosuite is not installed")
    bb = Backbone(copy.deepcopy(tiny_backbone.policy), tiny_backbone.tokenizer, tiny_backbone.cfg,
                  stats=tiny_backbone.stats)
    state = {"bb": bb, "pm": attach_lora(bb.policy, LoraSettings(rank=4, alpha=4.0, targets="all-linear"))}
    runs = []

    def train_expert(bb_, lora, task, demos, out, cfg, **kw):  # a GPU that holds batch 8 at most
        runs.append((cfg.train.batch_size, cfg.train.steps))
        if cfg.train.batch_size > 8:
            raise torch.cuda.OutOfMemoryError("CUDA out of memory (test)")
        return {"seconds": 3.0 + 0.25 * cfg.train.steps}

    monkeypatch.setattr(et, "train_expert", train_expert)
    report: dict = {}
    steps = dict(dc.device_steps(DeviceCheckConfig(image_size=28, rollout_actions=4, replan_every=2), tmp_path,
                                 state, report))
    assert list(steps) == [n for n in STEP_NAMES if n != "env_step"] + list(MEASURE_NAMES)
    assert report["skipped"] == {"env_step": "no LIBERO simulator: robosuite is not installed"}
    assert "synthetic observation: robosuite is not installed" in steps["select_action"]()
    steps["rollout"]()
    assert report["rollout_source"].startswith("synthetic observations") and report["rollout_steps_per_s"] > 0
    steps["expert_throughput"]()
    # 32 and 16 refused; at 8 the runs of 2 and 6 steps differ by 4 steps of 0.25 s
    assert runs == [(32, 2), (16, 2), (8, 2), (8, 6)] and report["expert_oom_batch_sizes"] == [32, 16]
    assert report["expert_batch_size"] == 8 and report["expert_step_s"] == 0.25
    assert report["expert_samples_per_s"] == 32.0
    assert "pm" not in state and not any("lora" in n for n, _ in bb.policy.named_modules())  # adapter unloaded


@pytest.mark.parametrize("timings, step_s, attempts", [
    ([(3.0, 2.9), (2.5, 4.5)], 0.4, 2),  # noise, then a clean pair: each length's fastest, 2.5 and 2.9
    ([(3.0, 2.9), (3.1, 3.0), (3.2, 2.8)], None, 3),  # the longer run never slower: not measured
])
def test_a_throughput_difference_swamped_by_noise_is_retried_and_never_negative(tmp_path, monkeypatch, tiny_backbone,
                                                                                timings, step_s, attempts):
    import copy

    import wizard_core.device_check as dc
    import wizard_core.experts.train as et
    from wizard_core.backbone import Backbone

    bb = Backbone(copy.deepcopy(tiny_backbone.policy), tiny_backbone.tokenizer, tiny_backbone.cfg,
                  stats=tiny_backbone.stats)
    seconds = [t for pair in timings for t in pair]
    monkeypatch.setattr(et, "train_expert", lambda *a, **kw: {"seconds": seconds.pop(0)})
    report: dict = {}
    steps = dict(dc.device_steps(DeviceCheckConfig(batch_size=4, throughput_steps=1), tmp_path, {"bb": bb}, report))
    msg = steps["expert_throughput"]()
    assert report["expert_timing_attempts"] == attempts and not seconds
    if step_s is None:
        assert report["expert_step_s"] is None and report["expert_samples_per_s"] is None and "too noisy" in msg
    else:
        assert report["expert_step_s"] == pytest.approx(step_s) and report["expert_samples_per_s"] == 10.0


def test_bad_measurement_sizes_are_named():
    with pytest.raises(ValueError, match="batch_size must be positive"):
        DeviceCheckConfig(batch_size=0)
    with pytest.raises(ValueError, match="replan_every must be positive"):
        DeviceCheckConfig(replan_every=0)
