"""Pretrain / expert / snapshot training on synthetic demos with the tiny backbone: outputs in
the contracted layout, phase 2 resumes phase 1's optimiser state, held-out episodes never train."""

from __future__ import annotations

import copy
import json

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
