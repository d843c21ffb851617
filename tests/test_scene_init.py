"""Scene adapters (experts/scene.py): which synthetic tasks may train one, which experts start
from it, that an expert really starts from its init, and that cross-validation refuses a part a
scene adapter would leak into."""

from __future__ import annotations

import json

import pytest
import torch
from pipeline_fixtures import PROMPTS, RANK, SUITE_TASKS, make_demos


def cfg(steps, lr=1e-3):
    from wizard_core.experts import PolicyTrainConfig
    from wizard_core.train import TrainConfig

    return PolicyTrainConfig(train=TrainConfig(steps=steps, batch_size=4, lr=lr, min_lr=0.0, warmup_steps=0,
                                               log_every=1, checkpoint_every=0), image_shift=2)


def test_a_synthetic_task_trains_its_scene_adapter_only_where_it_trains_in_every_fold():
    from wizard_core.experts.scene import scene_init_tasks
    from wizard_core.io.folds import FOLDS, is_heldout

    # libero_goal_syn shares the one goal scene; libero_spatial_syn/00-02 take libero_spatial/00's layout,
    # which the tasks fold holds out; /03 takes libero_spatial/01's, a training task everywhere but the spatial fold
    tasks = ["libero_goal_syn/04", "libero_spatial_syn/00", "libero_spatial_syn/02", "libero_spatial_syn/03"]
    assert scene_init_tasks(tasks) == ["libero_goal_syn/04", "libero_spatial_syn/03"]
    assert is_heldout("tasks", "libero_spatial_syn/00") and not any(
        is_heldout(f, "libero_spatial_syn/03") for f in FOLDS if f != "spatial")


def _record(root, scenes, enabled=True):
    root.mkdir(parents=True, exist_ok=True)
    (root / "scene_init.json").write_text(json.dumps({"enabled": enabled, "scenes": scenes}))
    return root


def test_the_experts_of_a_scene_start_from_its_adapter(tmp_path):
    from wizard_core.experts.scene import scene_init_for

    root = _record(tmp_path / "scene_init", {"libero_goal_syn": {"parent": "libero_goal", "tasks": ["libero_goal_syn/00"],
                                                                 "adapter": "libero_goal_syn/adapter"}})
    assert scene_init_for(root, "libero_goal") == root / "libero_goal_syn" / "adapter"
    assert scene_init_for(root, "libero_goal_syn") == root / "libero_goal_syn" / "adapter"
    assert scene_init_for(root, "libero_spatial") is None and scene_init_for(root, "libero_90") is None
    assert scene_init_for(_record(tmp_path / "off", {}, enabled=False), "libero_goal") is None
    with pytest.raises(FileNotFoundError, match="scene_init.json"):
        scene_init_for(tmp_path / "missing", "libero_goal")


def test_cv_refuses_a_part_a_scene_adapter_would_leak_into(tmp_path):
    from wizard_core.experts.scene import check_scene_init

    root = _record(tmp_path, {"libero_spatial_syn": {"parent": "libero_spatial", "tasks": ["libero_spatial_syn/03"],
                                                     "adapter": "libero_spatial_syn/adapter"}})
    check_scene_init(root, "tasks", {"libero_spatial/02"})  # /03's layout is libero_spatial/01's, still training
    with pytest.raises(ValueError, match=r"libero_spatial_syn/03.*libero_spatial/01"):
        check_scene_init(root, "tasks", {"libero_spatial/01"})
    check_scene_init(tmp_path / "none", "tasks", {"libero_spatial/01"})  # artifacts without the stage: nothing to check


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return make_demos(tmp_path_factory.mktemp("demos"), "libero_goal")


def test_an_expert_starts_from_its_init(demos, tiny_backbone, tmp_path):
    from safetensors.torch import load_file

    from wizard_core.experts import train_expert
    from wizard_core.lora import LoraConfigError, LoraSettings

    lora = LoraSettings(rank=RANK, alpha=RANK)
    first = train_expert(tiny_backbone, lora, "libero_goal/00", demos, tmp_path / "a", cfg(4), progress=False, offline=False)
    assert first["init"] is None
    # at a negligible learning rate an expert stays where it starts: at its init, or at B = 0
    warm = train_expert(tiny_backbone, lora, "libero_goal/01", demos, tmp_path / "b", cfg(1, lr=1e-12), progress=False,
                        offline=False, init=tmp_path / "a" / "adapter")
    train_expert(tiny_backbone, lora, "libero_goal/01", demos, tmp_path / "c", cfg(1, lr=1e-12), progress=False,
                 offline=False)
    a, b, c = (load_file(str(tmp_path / d / "adapter" / "adapter_model.safetensors")) for d in "abc")
    bs = [k for k in a if "lora_B" in k]
    assert any(a[k].abs().max() > 0 for k in bs)
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)
    assert all(c[k].abs().max() < 1e-6 for k in bs)
    assert warm["init"]["adapter"] == str(tmp_path / "a" / "adapter") and warm["init"]["hash"] == first["adapter_hash"]
    with pytest.raises(LoraConfigError, match="rank"):
        train_expert(tiny_backbone, LoraSettings(rank=2 * RANK, alpha=RANK), "libero_goal/01", demos, tmp_path / "d",
                     cfg(1), progress=False, offline=False, init=tmp_path / "a" / "adapter")


def _synthetic_demos(root, suite, tasks, monkeypatch):
    monkeypatch.setitem(SUITE_TASKS, suite, {t: PROMPTS[k] for k, t in enumerate(tasks)})
    out = make_demos(root, suite)
    splits = json.loads((out / "splits.json").read_text())
    splits["meta_tasks"] = sorted(splits["tasks"])  # a synthetic suite's tasks are all meta-training tasks
    (out / "splits.json").write_text(json.dumps(splits))
    return out


def test_the_scene_init_stage_trains_one_adapter_per_shared_scene(tiny_backbone, tmp_path, monkeypatch):
    import wizard_core.experts.train as train_mod
    from wizard_core.data.splits import episodes_of, read_splits
    from wizard_core.experts.scene import run_scene_init, scene_init_for
    from wizard_core.experts.stage import ExpertsStageConfig
    from wizard_core.lora import LoraSettings

    goal = _synthetic_demos(tmp_path / "demos", "libero_goal_syn", ["libero_goal_syn/00", "libero_goal_syn/05"],
                            monkeypatch)
    _synthetic_demos(tmp_path / "demos", "libero_spatial_syn", ["libero_spatial_syn/03"], monkeypatch)
    tiny_backbone.save(tmp_path / "backbone")
    seen = []
    real = train_mod.EpisodeBuffer.from_demos

    def spy(sets, *a, **kw):
        seen.extend((ds.episode(i).task_id, i) for ds, eps in sets for i in eps)
        return real(sets, *a, **kw)

    monkeypatch.setattr(train_mod.EpisodeBuffer, "from_demos", spy)
    lora = LoraSettings(rank=RANK, alpha=RANK)
    off = run_scene_init(ExpertsStageConfig(scene_init=False), cfg(2), lora, tmp_path / "demos", tmp_path / "backbone",
                         tmp_path / "off", progress=False)
    assert off["scenes"] == {} and not seen and scene_init_for(tmp_path / "off", "libero_goal") is None
    rec = run_scene_init(ExpertsStageConfig(scene_init=True, scene_init_steps=2), cfg(50), lora, tmp_path / "demos",
                         tmp_path / "backbone", tmp_path / "on", progress=False)
    assert list(rec["scenes"]) == ["libero_goal_syn"]  # LIBERO-Spatial's synthetic tasks each take one task's layout
    s = rec["scenes"]["libero_goal_syn"]
    assert s["tasks"] == ["libero_goal_syn/00", "libero_goal_syn/05"] and s["steps"] == 2 and s["parent"] == "libero_goal"
    splits = read_splits(goal)
    train = {(t, i) for t in s["tasks"] for i in episodes_of(splits, t, "train")}
    assert set(seen) == train  # training episodes only: the evidence and held-out episodes never train it
    assert (scene_init_for(tmp_path / "on", "libero_goal") / "adapter_model.safetensors").is_file()
    assert scene_init_for(tmp_path / "on", "libero_spatial") is None


def test_scene_init_settings_name_a_bad_value():
    from wizard_core.experts.stage import ExpertsStageConfig

    with pytest.raises(ValueError, match="experts_stage.scene_init_steps"):
        ExpertsStageConfig(scene_init_steps=0)
    assert ExpertsStageConfig().scene_init is False  # the experts start from B = 0 unless a profile says otherwise
