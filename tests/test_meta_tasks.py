"""Meta-training-only tasks (`demos.meta_tasks`): libero_90 tasks new to the base, recorded and
split like an evaluation task, that get experts, snapshots and evidence and train every fold's
meta-network; the base never pretrains on them and no fold holds them out or scores them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from conftest import PROMPTS
from pipeline_fixtures import SUITE_TASKS, make_demos

ROOT = Path(__file__).resolve().parents[1]


def _cfg(**kw):
    from wizard_core.sim.demos import DemosConfig

    return DemosConfig(**{"tasks_by_suite": {"libero_90": [0]}, "meta_tasks": [2], "episodes_per_task": 5,
                          "episodes_by_suite": {"libero_90": 3}, "heldout": 1, "evidence": 1, **kw})


def test_the_config_names_a_meta_task_that_is_not_new_to_the_base():
    with pytest.raises(ValueError, match=r"demos.meta_tasks \[0\] also pretrain"):
        _cfg(meta_tasks=[0, 2])
    with pytest.raises(ValueError, match="needs demos.tasks_by_suite.libero_90"):
        _cfg(tasks_by_suite={})
    with pytest.raises(ValueError, match="lists a task twice"):
        _cfg(meta_tasks=[2, 2])
    with pytest.raises(ValueError, match="list of libero_90 task indices"):
        _cfg(meta_tasks=["02"])


def test_a_meta_task_is_recorded_and_split_like_an_evaluation_task():
    from wizard_core.data.splits import expert_tasks, meta_tasks, pretrain_tasks
    from wizard_core.sim.demos import episodes_wanted, split_sizes, write_suite_splits

    cfg = _cfg()
    assert (episodes_wanted(cfg, "libero_90", 0), split_sizes(cfg, "libero_90", 0)) == (3, (0, 0))
    assert (episodes_wanted(cfg, "libero_90", 2), split_sizes(cfg, "libero_90", 2)) == (5, (1, 1))
    assert split_sizes(cfg, "libero_goal", 2) == (1, 1)  # an evaluation suite's task 2 is no meta task

    def written(tmp, ds_tasks):
        left_out = write_suite_splits(tmp / "splits.json", cfg, "libero_90", ds_tasks)
        return json.loads((tmp / "splits.json").read_text()), left_out

    import tempfile

    with tempfile.TemporaryDirectory() as d:
        splits, left_out = written(Path(d), {"libero_90/00": [0, 1, 2], "libero_90/02": [3, 4, 5, 6, 7]})
    assert left_out == []
    assert sorted(splits["tasks"]["libero_90/00"].values()) == ["train"] * 3
    assert sorted(splits["tasks"]["libero_90/02"].values()) == ["evidence", "heldout", "train", "train", "train"]
    assert meta_tasks(splits) == expert_tasks(splits, "libero_90") == ["libero_90/02"]
    assert pretrain_tasks(splits) == ["libero_90/00"]
    assert expert_tasks(splits, "libero_goal") == ["libero_90/00", "libero_90/02"]  # an evaluation suite: every task
    with tempfile.TemporaryDirectory() as d:  # too few episodes for the meta split: named, left out
        splits, left_out = written(Path(d), {"libero_90/00": [0, 1, 2], "libero_90/02": [3, 4]})
    assert left_out == ["libero_90/02"] and "meta_tasks" not in splits


def test_the_cache_key_does_not_follow_the_task_lists():
    from wizard_core.libero.tasks import suite_tasks
    from wizard_core.sim.config import SimConfig
    from wizard_core.sim.demos import task_cache_key

    pre, meta = suite_tasks("libero_90")[0], suite_tasks("libero_90")[2]
    assert task_cache_key(pre, _cfg(), SimConfig()) == task_cache_key(pre, _cfg(meta_tasks=[2, 4]), SimConfig())
    assert task_cache_key(meta, _cfg(), SimConfig()) != task_cache_key(meta, _cfg(meta_tasks=[4]), SimConfig())


def test_no_fold_holds_a_meta_task_out():
    from wizard_core.io.folds import EXPERT_SUITES, FOLDS, META_SUITES, heldout_task_ids, is_heldout

    assert set(META_SUITES) <= set(EXPERT_SUITES)
    for fold in FOLDS:
        assert not any(is_heldout(fold, f"libero_90/{i:02d}") for i in range(90))
        assert not any(t.startswith("libero_90/") for t in heldout_task_ids(fold))


@pytest.fixture
def libero_90_demos(tmp_path, monkeypatch):
    """libero_90 demos with pretraining task 00 (all train) and meta-training task 02."""
    from wizard_core.data.demos import DemoSet
    from wizard_core.sim.demos import write_suite_splits

    monkeypatch.setitem(SUITE_TASKS, "libero_90", {"libero_90/00": PROMPTS[0], "libero_90/02": PROMPTS[1]})
    root = make_demos(tmp_path / "demos", "libero_90")
    write_suite_splits(root / "splits.json", _cfg(episodes_by_suite={"libero_90": 5}), "libero_90",
                       DemoSet(root).task_episodes())
    return root


def test_the_base_never_pretrains_on_a_meta_task(libero_90_demos, tiny_backbone, tmp_path, monkeypatch):
    import wizard_core.experts.train as train_mod
    from wizard_core.experts import PolicyTrainConfig

    seen = []

    class Stop(Exception):
        pass

    def capture(sets, *a, **kw):
        seen.extend(ds.episode(i).task_id for ds, eps in sets for i in eps)
        raise Stop

    monkeypatch.setattr(train_mod.EpisodeBuffer, "from_demos", capture)
    with pytest.raises(Stop):
        train_mod.pretrain(tiny_backbone, [libero_90_demos], tmp_path / "backbone", PolicyTrainConfig(), progress=False)
    assert len(seen) == 5 and set(seen) == {"libero_90/00"}


def test_meta_tasks_get_experts_snapshots_and_evidence_and_an_empty_suite_its_folders(
        libero_90_demos, tiny_backbone, tmp_path):
    from wizard_core.data.demos import DemoSet
    from wizard_core.data.splits import SplitConfig, make_splits, write_splits
    from wizard_core.embed.encoder import EmbedConfig
    from wizard_core.embed.stage import load_embeddings, run_embed
    from wizard_core.experts.stage import run_experts
    from wizard_core.io.profiles import render_profile

    bb = tiny_backbone.save(tmp_path / "backbone")
    p = render_profile("smoke", ROOT)
    p["lora"]["rank"] = 4
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p))
    demos = libero_90_demos.parent
    res = run_experts("libero_90", params, 1, demos, bb, tmp_path / "experts", tmp_path / "snaps", workers=1)
    assert [r["task_id"] for r in res] == ["libero_90/02"]
    assert sorted(p.parent.parent.name for p in (tmp_path / "experts").rglob("adapter_model.safetensors")) == ["02"]
    assert list(json.loads((tmp_path / "experts/libero_90/summary.json").read_text())["tasks"]) == ["libero_90/02"]
    snaps = run_experts("libero_90", params, 2, demos, bb, tmp_path / "experts", tmp_path / "snaps", workers=1)
    assert [r["task_id"] for r in snaps] == ["libero_90/02"] and (tmp_path / "snaps/libero_90/02/index.json").is_file()
    cfg = EmbedConfig(frames=2, cameras=["image"])
    run_embed(tiny_backbone, libero_90_demos, tmp_path / "emb" / "libero_90", cfg, "libero_90", progress=False)
    _, rows, meta = load_embeddings(tmp_path / "emb" / "libero_90")
    assert {r["task_id"] for r in rows} == {"libero_90/02"} and meta["episodes"] == 1
    run_embed(tiny_backbone, libero_90_demos, tmp_path / "emb2" / "libero_90", cfg, "libero_90", progress=False)
    for f in (tmp_path / "emb" / "libero_90").iterdir():  # no wall time in it: a rerun writes the same bytes
        assert f.read_bytes() == (tmp_path / "emb2" / "libero_90" / f.name).read_bytes(), f.name

    # no meta-training tasks: the libero_90 expert / snapshot / embed stages still leave their folders
    write_splits(libero_90_demos / "splits.json", make_splits(DemoSet(libero_90_demos).task_episodes(), SplitConfig(0, 0)))
    assert run_experts("libero_90", params, 1, demos, bb, tmp_path / "e0", tmp_path / "s0", workers=1) == []
    assert run_experts("libero_90", params, 2, demos, bb, tmp_path / "e0", tmp_path / "s0", workers=1) == []
    assert json.loads((tmp_path / "e0/libero_90/summary.json").read_text())["tasks"] == {}
    assert (tmp_path / "s0/libero_90/summary.json").is_file()
    meta = run_embed(tiny_backbone, libero_90_demos, tmp_path / "emb0" / "libero_90", cfg, "libero_90", progress=False)
    assert meta["episodes"] == 0 and (tmp_path / "emb0/libero_90/meta.json").is_file()
    with pytest.raises(ValueError, match="no evidence episodes"):  # an evaluation suite without evidence is an error
        run_embed(tiny_backbone, libero_90_demos, tmp_path / "emb0" / "libero_goal", cfg, "libero_goal", progress=False)


def test_the_baselines_read_the_meta_tasks_like_the_meta_network(libero_90_demos, tmp_path, monkeypatch):
    """The mean adapter averages the meta tasks' experts too, and the MT-VLA trains on their
    training episodes, never on a pretraining task's."""
    import wizard_core.experts as experts_mod
    from wizard_core.evaluate.baselines import mt_vla, training_experts
    from wizard_core.experts import PolicyTrainConfig

    for t in ("libero_90/02", "libero_goal/00", "libero_goal/01"):
        d = tmp_path / "experts" / t / "adapter"
        d.mkdir(parents=True)
        (d / "adapter_model.safetensors").write_bytes(b"")
    names = [f"{p.parent.parent.name}/{p.parent.name}" for p in training_experts("goal", tmp_path / "experts")]
    assert names == ["libero_90/02"]  # the goal fold holds both goal tasks out
    assert len(training_experts("tasks", tmp_path / "experts")) == 2  # libero_goal/01 is a tasks-fold held-out task

    seen = []

    class Stop(Exception):
        pass

    def capture(backbone, lora, sets, *a, **kw):
        seen.extend(ds.episode(i).task_id for ds, eps in sets for i in eps)
        raise Stop

    monkeypatch.setattr(experts_mod, "train_lora", capture)
    with pytest.raises(Stop):
        mt_vla("goal", libero_90_demos.parent, None, None, PolicyTrainConfig(), tmp_path / "mt-vla", progress=False)
    assert len(seen) == 3 and set(seen) == {"libero_90/02"}  # its 3 training episodes (5 less 1 held out, 1 evidence)
