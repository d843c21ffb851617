"""Pretrain / expert / snapshot training on synthetic demos with the tiny backbone: outputs in
the contracted layout, phase 2 resumes phase 1's optimiser state, held-out episodes never train."""

from __future__ import annotations

import copy
import json
import math

import pytest
import torch
from pipeline_fixtures import RANK, make_demos


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    return make_demos(root, "libero_goal")


def cfg(steps, **kw):
    from wizard_core.experts import PolicyTrainConfig
    from wizard_core.train import TrainConfig

    return PolicyTrainConfig(train=TrainConfig(steps=steps, batch_size=4, lr=1e-3, warmup_steps=1, log_every=1,
                                               checkpoint_every=0, **kw), image_shift=2)


def test_training_sets_use_train_split_only(demos):
    from wizard_core.data.splits import read_splits
    from wizard_core.experts import training_sets

    sets = training_sets([demos], ["libero_goal/00"], "train")
    splits = read_splits(demos)["tasks"]["libero_goal/00"]
    (ds, eps), = sets
    assert eps and all(splits[str(e)] == "train" for e in eps)


def test_pretrain_expert_snapshots(demos, tiny_backbone, tmp_path):
    from safetensors import safe_open

    from wizard_core.backbone import load_backbone
    from wizard_core.experts import SnapshotConfig, pretrain, train_expert, train_snapshots
    from wizard_core.lora import LoraSettings
    from wizard_core.train import TrainConfig

    bb = copy.deepcopy(tiny_backbone)
    before = {k: v.clone() for k, v in bb.policy.state_dict().items()}
    info = pretrain(bb, [demos], tmp_path / "backbone", cfg(3), progress=False)
    assert info["steps"] == 3 and (tmp_path / "backbone" / "model.safetensors").is_file()
    loaded = load_backbone(tmp_path / "backbone")
    assert loaded.stats and set(loaded.stats) == {"observation.state", "action"}
    changed = [k for k, v in loaded.policy.state_dict().items() if not torch.equal(v, before[k])]
    assert changed  # every weight trains in pretraining

    lora = LoraSettings(rank=RANK, alpha=RANK)
    exp_dir = tmp_path / "experts" / "libero_goal" / "00"
    e = train_expert(loaded, lora, "libero_goal/00", demos, exp_dir, cfg(4), progress=False)
    assert (exp_dir / "adapter" / "adapter_model.safetensors").is_file() and e["steps"] == 4
    err = e["heldout_action_error"]  # expert vs base on the held-out episodes, both finite and positive
    assert set(err) == {"base", "expert"} and all(0 < v < float("inf") for v in err.values())
    assert (exp_dir / "checkpoint" / "optimizer.safetensors").is_file()
    assert torch.equal(loaded.policy.state_dict()["model.action_in_proj.weight"],
                       load_backbone(tmp_path / "backbone").policy.state_dict()["model.action_in_proj.weight"])

    snap_dir = tmp_path / "snapshots" / "libero_goal" / "00"
    sc = SnapshotConfig(train=TrainConfig(steps=6, batch_size=4, lr=1e-5, min_lr=1e-7, log_every=1, checkpoint_every=0), every=2)
    idx = train_snapshots(loaded, "libero_goal/00", demos, exp_dir, snap_dir, sc, progress=False)
    assert [s["step"] for s in idx["snapshots"]] == [2, 4, 6]
    assert idx["parent_expert"] == e["adapter_hash"]
    with safe_open(str(snap_dir / "step-000004.safetensors"), "pt") as f:
        md = f.metadata()
        assert md["task"] == "libero_goal/00" and md["step"] == "4" and "lr" in md and "loss" in md
        assert all("lora_" in k for k in f.keys())
    # phase 2 continued phase 1's AdamW moments: its step counters start past phase 1's 4 steps
    from safetensors.torch import load_file

    opt = load_file(str(snap_dir / ".train" / "checkpoint" / "optimizer.safetensors"))
    steps = {float(v) for k, v in opt.items() if k.endswith("/step")}
    assert steps == {4.0 + 6.0}
    lines = json.loads((snap_dir / "index.json").read_text())
    assert lines["task_id"] == "libero_goal/00"


def test_offline_action_error_uses_heldout(demos, tiny_backbone):
    from wizard_core.experts import offline_action_error

    pre, post = tiny_backbone.make_processors()
    r = offline_action_error(tiny_backbone.policy, pre, post, demos, "libero_goal/01")
    assert r["episodes"] == 1 and r["steps"] == 12 and 0 < r["action_error"] < 100


def test_compiled_forward_matches_eager_and_is_removed(demos, tiny_backbone, tmp_path):
    """torch.compile of pi0.5's inner forward: same loss and gradients as eager on one batch, the
    training loop runs through it (policy training's `compile: true`), and afterwards the policy
    is a plain eager module again (saved, copied and run for inference as before)."""
    from wizard_core.backbone.compile import _inner_model, compiled_forward, compiler_available
    from wizard_core.data.buffer import EpisodeBuffer
    from wizard_core.experts import train_lora, training_sets
    from wizard_core.lora import LoraSettings, attach_lora

    if compiler_available() is not None:
        pytest.skip(f"inductor has no C++ compiler here: {compiler_available()}")
    pc = tiny_backbone.policy.config
    sets = training_sets([demos], ["libero_goal/00"], "train")
    batch = EpisodeBuffer.from_demos(sets, pc.image_resolution[0], pc.chunk_size).sample(0, 4, 0, 0, 1, 2)
    pre, _ = tiny_backbone.make_processors()
    lora = LoraSettings(rank=RANK, alpha=RANK)

    def loss_and_grads(compile: bool):
        torch.manual_seed(0)
        pm = attach_lora(copy.deepcopy(tiny_backbone.policy), lora)
        with torch.no_grad():  # LoRA B starts at zero: give it values so every gradient path is live
            for n, p in pm.named_parameters():
                if "lora_B" in n:
                    p.normal_(0, 0.02)
        pm.train()
        with compiled_forward(pm, compile) as on:
            assert on is compile
            torch.manual_seed(1)  # the same flow-matching noise and time in both runs
            loss, _ = pm(pre(dict(batch)))
            loss.backward()
        assert "forward" not in vars(_inner_model(pm))  # the eager forward is back
        # (LoRA on the last VLM layer and the lm_heads gets no gradient in pi0.5: DESIGN §4)
        return loss.detach(), {n: p.grad.clone() for n, p in pm.named_parameters() if p.grad is not None}

    l_eager, g_eager = loss_and_grads(False)
    l_comp, g_comp = loss_and_grads(True)
    assert torch.allclose(l_eager, l_comp, rtol=1e-4), (float(l_eager), float(l_comp))
    assert g_eager.keys() == g_comp.keys() and len(g_eager) > 20
    worst = max(float((g_eager[n] - g_comp[n]).abs().max() / (g_eager[n].abs().max() + 1e-8)) for n in g_eager)
    assert worst < 1e-3, worst

    # the loop through the compiled forward: trains, saves the adapter, and leaves an eager policy
    c = cfg(2)
    c.compile = True
    buf, res = train_lora(tiny_backbone, lora, sets, c, tmp_path / "expert", "expert[compiled]", progress=False)
    assert res.steps == 2 and math.isfinite(res.final_loss)
    assert (tmp_path / "expert" / "adapter" / "adapter_model.safetensors").is_file()
    assert "forward" not in vars(_inner_model(tiny_backbone.policy))


def test_compiled_forward_falls_back_without_a_compiler(tiny_backbone, monkeypatch):
    import wizard_core.backbone.compile as comp

    monkeypatch.setattr(comp, "compiler_available", lambda: "no C++ compiler (test)")
    with comp.compiled_forward(tiny_backbone.policy, True) as on:
        assert on is False and "forward" not in vars(comp._inner_model(tiny_backbone.policy))


def _policy_and_batch(demos, tiny_backbone):
    """A copy of the tiny policy, a 2-frame training batch of libero_goal/00 and the preprocessor."""
    from wizard_core.data.buffer import EpisodeBuffer
    from wizard_core.experts import training_sets

    policy = copy.deepcopy(tiny_backbone.policy)
    pc = policy.config
    sets = training_sets([demos], ["libero_goal/00"], "train")
    batch = EpisodeBuffer.from_demos(sets, pc.image_resolution[0], pc.chunk_size).sample(0, 2, 0)
    pre, _ = tiny_backbone.make_processors()
    return policy, batch, pre


def test_compiled_forward_falls_back_when_the_compile_fails(demos, tiny_backbone, monkeypatch):
    import torch._dynamo

    import wizard_core.backbone.compile as comp

    calls = []

    def broken(fn, **kw):
        def call(*a, **k):
            calls.append(1)
            raise torch._dynamo.exc.BackendCompilerFailed(broken, RuntimeError("no Python.h (test)"), None)
        return call

    monkeypatch.setattr(comp, "compiler_available", lambda: None)
    monkeypatch.setattr(torch, "compile", broken)
    policy, batch, pre = _policy_and_batch(demos, tiny_backbone)
    with comp.compiled_forward(policy, True):
        loss, _ = policy(pre(dict(batch)))  # the compile failed once; the eager forward ran instead
        loss2, _ = policy(pre(dict(batch)))
    assert calls == [1] and torch.isfinite(loss) and torch.isfinite(loss2)


def test_compiled_calls_build_kernels_for_the_process_thread_count(demos, tiny_backbone, monkeypatch):
    """Inductor's cache does not key on the thread count, only on its config: each compiled call
    sets `cpp.threads` to the process's count (a one-thread worker must not load two-thread
    kernels), and the block restores the config."""
    import torch._inductor.config as inductor_config

    import wizard_core.backbone.compile as comp

    seen = []

    def recording(fn, **kw):
        def call(*a, **k):
            seen.append(inductor_config.cpp.threads)
            return fn(*a, **k)
        return call

    monkeypatch.setattr(comp, "compiler_available", lambda: None)
    monkeypatch.setattr(torch, "compile", recording)
    policy, batch, pre = _policy_and_batch(demos, tiny_backbone)
    before, threads = inductor_config.cpp.threads, torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            with comp.compiled_forward(policy, True):
                policy(pre(dict(batch)))
            assert inductor_config.cpp.threads == before
    finally:
        torch.set_num_threads(threads)
    assert seen == [1, 2]


def test_epoch_budget_resolves_from_frames_within_bounds():
    from wizard_core.experts import PolicyTrainConfig
    from wizard_core.train import TrainConfig

    t = TrainConfig(steps=1000, batch_size=8, warmup_steps=25)
    assert PolicyTrainConfig(train=t).resolved(123_456).steps == 1000  # no epochs: train.steps as given
    c = PolicyTrainConfig(train=t, epochs=4.5, min_steps=100)
    assert c.resolved(1471).steps == math.ceil(4.5 * 1471 / 8) == 828  # a long task: its frames' passes
    assert c.resolved(100).steps == 100  # a short one: at least min_steps
    assert c.resolved(10_000).steps == 1000  # capped at train.steps
    assert c.resolved(1471).warmup_steps == 25 and c.resolved(1471).lr == t.lr
    with pytest.raises(ValueError, match="epochs must be positive"):
        PolicyTrainConfig(train=t, epochs=0)
    with pytest.raises(ValueError, match="min_steps"):
        PolicyTrainConfig(train=t, epochs=2, min_steps=2000)
    with pytest.raises(ValueError, match="warmup_steps"):
        PolicyTrainConfig(train=t, epochs=2, min_steps=10)


def test_expert_step_budget_follows_its_training_frames(demos, tiny_backbone, tmp_path):
    from dataclasses import replace

    from wizard_core.experts import train_expert
    from wizard_core.lora import LoraSettings

    c = replace(cfg(50), epochs=0.5, min_steps=1)
    e = train_expert(tiny_backbone, LoraSettings(rank=RANK, alpha=RANK), "libero_goal/00", demos, tmp_path / "00", c,
                     progress=False)
    assert e["steps"] == math.ceil(0.5 * e["frames"] / 4) == e["train"]["steps"] and e["epochs"] == 0.5
    assert 1 < e["steps"] < 50  # set by the frames, neither the floor nor the cap
