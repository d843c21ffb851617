"""Synthetic tasks (`wizard_core/io/synthetic_catalogue.py`, `wizard_core/libero/synthetic.py`): new
goals in LIBERO-Goal's scene and in LIBERO-Spatial's layouts, recorded by the scripted expert from
fresh layouts, meta-training only; a fold never trains on one whose scene only its held-out tasks
have, and no fold scores them."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SYN = "libero_goal_syn"


def _scene(text: str) -> str:
    """A BDDL problem without its language, objects of interest and goal."""
    text = re.sub(r"\(:language [^)]*\)", "", text)
    text = re.sub(r"\(:obj_of_interest.*?\)", "", text, flags=re.S)
    return re.sub(r"\(:goal.*$", "", text, flags=re.S)


def _init(text: str) -> list[tuple[str, ...]]:
    """The (:init ...) predicates of a BDDL problem, lower-cased, as tuples."""
    block = re.search(r"\(:init(.*?)\n  \)", text, flags=re.S).group(1)
    return [tuple(p.lower().split()) for p in re.findall(r"\(([^()]*)\)", block)]


@pytest.mark.parametrize("syn", ["libero_goal_syn", "libero_spatial_syn"])
def test_synthetic_tasks_are_new_goals_in_the_parent_suites_own_scene(syn):
    from wizard_core.backbone.tokenizer import words
    from wizard_core.io.folds import SUITES, SYNTHETIC_SUITES
    from wizard_core.io.synthetic_catalogue import CATALOGUE, scene_tasks
    from wizard_core.libero.synthetic import goal_predicates
    from wizard_core.libero.tasks import all_prompts, suite_tasks

    assert {s: c.parent for s, c in CATALOGUE.items()} == SYNTHETIC_SUITES
    official = suite_tasks(SYNTHETIC_SUITES[syn])
    tasks = suite_tasks(syn)
    assert len(tasks) >= 10 and [t.index for t in tasks] == list(range(len(tasks)))
    official_goals = [goal_predicates(t.bddl_file.read_text()) for t in official]
    vocab = {w for p in all_prompts(SUITES) for w in words(p)}
    prompts = {t.language.strip().lower() for t in official}
    for t in tasks:
        text = t.bddl_file.read_text()
        same = [o.task_id for o in official if _scene(text) == _scene(o.bddl_file.read_text())]
        assert same == list(scene_tasks(t.task_id)), t  # the scene is exactly theirs
        goal = goal_predicates(text)
        assert goal and not any(g <= goal for g in official_goals), t  # no official goal, whole or as a sub-goal
        init = _init(text)
        for g in goal:  # not true at the start, and the destination is free
            pred = tuple(g.strip("()").split())
            assert pred not in init, (t.task_id, g)
            if len(pred) == 3:
                assert not [p for p in init if len(p) == 3 and p[2] == pred[2]], (t.task_id, g)
        assert t.language.lower() not in prompts and set(words(t.language)) <= vocab, t.language  # new to the suite
        assert f"(:language {t.language})" in text and t.init_states_file is None
    assert len({t.language for t in tasks}) == len(tasks)
    assert len({(goal_predicates(t.bddl_file.read_text()), scene_tasks(t.task_id)) for t in tasks}) == len(tasks)


def test_a_synthetic_task_has_no_official_init_states():
    from wizard_core.libero.tasks import load_init_states, parse_task_id

    with pytest.raises(ValueError, match="synthetic task: it has no official init states"):
        load_init_states(parse_task_id(f"{SYN}/00"))


def test_no_fold_trains_on_a_synthetic_task_whose_scene_only_its_heldout_tasks_have_and_none_scores_one():
    from wizard_core.io.folds import (
        EXPERT_SUITES,
        FOLDS,
        META_SUITES,
        SYNTHETIC_SUITES,
        TASKS_FOLD,
        heldout_task_ids,
        is_heldout,
        is_scored,
        trains_beside,
    )
    from wizard_core.io.synthetic_catalogue import CATALOGUE

    assert all(s in META_SUITES and s in EXPERT_SUITES for s in SYNTHETIC_SUITES)
    t = f"{SYN}/03"  # LIBERO-Goal's one scene: held out with the suite only
    assert is_heldout("goal", t) and not is_scored("goal", t)  # never trains, never scored
    for fold in ("spatial", "object", "10", "tasks"):
        assert not is_heldout(fold, t)
    for fold in FOLDS:
        for syn in SYNTHETIC_SUITES:
            assert not any(is_scored(fold, f"{syn}/{i:02d}") for i in range(len(CATALOGUE[syn].tasks)))
            assert not any(h.startswith(f"{syn}/") for h in heldout_task_ids(fold))
    assert is_scored("goal", "libero_goal/03") and is_scored("tasks", "libero_goal/01")

    # LIBERO-Spatial's layouts are the tasks' own: a synthetic task on a held-out task's layout never trains
    spatial = CATALOGUE["libero_spatial_syn"].tasks
    for i, task in enumerate(spatial):
        s = f"libero_spatial_syn/{i:02d}"
        assert is_heldout("spatial", s) and not is_heldout("goal", s)
        assert is_heldout("tasks", s) == (task.template in TASKS_FOLD["libero_spatial"])
    assert sum(is_heldout("tasks", f"libero_spatial_syn/{i:02d}") for i in range(len(spatial))) >= 4

    # cross-validation parts and inner folds: a synthetic task leaves with the tasks whose scene it has
    first = next(i for i, task in enumerate(spatial) if task.template == 1)
    s = f"libero_spatial_syn/{first:02d}"
    assert trains_beside("tasks", s, {"libero_spatial/02"}) and not trains_beside("tasks", s, {"libero_spatial/01"})
    assert not trains_beside("tasks", "libero_spatial/01", {"libero_spatial/01"})
    assert trains_beside("tasks", t, {"libero_goal/00", "libero_goal/08"})  # LIBERO-Goal's scene: others still have it
    goal_train = {f"libero_goal/{i:02d}" for i in range(10)} - {f"libero_goal/{i:02d}" for i in TASKS_FOLD["libero_goal"]}
    assert not trains_beside("tasks", t, goal_train)  # a part that is the whole suite (cv --by-suite)


def test_synthetic_tasks_are_recorded_only_where_the_config_names_them():
    from wizard_core.sim.demos import DemosConfig, chosen_tasks, episodes_wanted, is_meta_task, split_sizes

    cfg = DemosConfig(tasks=[0, 1], episodes_per_task=5, episodes_by_suite={"libero_90": 3}, heldout=1, evidence=1)
    assert chosen_tasks(cfg, SYN) == [] and chosen_tasks(cfg, "libero_goal") == [0, 1]
    cfg = DemosConfig(tasks_by_suite={SYN: [2, 5]}, episodes_per_task=5, heldout=1, evidence=1)
    assert chosen_tasks(cfg, SYN) == [2, 5] and chosen_tasks(cfg, "libero_goal") is None
    assert is_meta_task(cfg, SYN, 2) and not is_meta_task(cfg, "libero_goal", 2)
    assert (episodes_wanted(cfg, SYN, 2), split_sizes(cfg, SYN, 2)) == (5, (1, 1))
    with pytest.raises(ValueError, match="unknown suite"):
        DemosConfig(tasks_by_suite={"libero_goal_synth": [0]})


def test_a_synthetic_task_is_recorded_split_and_adapted_and_an_unnamed_suite_leaves_empty_folders(
        tiny_backbone, tmp_path):
    from wizard_core.data.demos import DemoSet
    from wizard_core.data.splits import expert_tasks, read_splits
    from wizard_core.embed.encoder import EmbedConfig
    from wizard_core.embed.stage import load_embeddings, run_embed
    from wizard_core.experts.stage import run_experts
    from wizard_core.io.profiles import render_profile
    from wizard_core.sim.config import SimConfig
    from wizard_core.sim.demos import DemosConfig, generate_suite

    # "put the cream cheese in front of the stove": ~95 steps a demo
    cfg = DemosConfig(tasks_by_suite={SYN: [9]}, episodes_per_task=3, heldout=1, evidence=1, image_size=32,
                      max_steps=300, workers=1)
    demos = tmp_path / "demos"
    rep = generate_suite(SYN, cfg, demos / SYN, progress=False, sim_cfg=SimConfig(image_size=32))
    assert rep["episodes"] == 3 and rep["tasks"][0]["task"] == f"{SYN}/09"
    splits = read_splits(demos / SYN)
    assert splits["meta_tasks"] == expert_tasks(splits, SYN) == [f"{SYN}/09"]
    assert sorted(splits["tasks"][f"{SYN}/09"].values()) == ["evidence", "heldout", "train"]
    ds = DemoSet(demos / SYN)
    assert {ds.episode(i).prompt for i in range(3)} == {"put the cream cheese in front of the stove"}

    bb = tiny_backbone.save(tmp_path / "backbone")
    p = render_profile("smoke", ROOT)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p))
    res = run_experts(SYN, params, 1, demos, bb, tmp_path / "experts", tmp_path / "snaps", workers=1)
    assert [r["task_id"] for r in res] == [f"{SYN}/09"]
    assert (tmp_path / "experts" / SYN / "09" / "adapter" / "adapter_model.safetensors").is_file()
    ecfg = EmbedConfig(frames=2, cameras=["image"])
    run_embed(tiny_backbone, demos / SYN, tmp_path / "emb" / SYN, ecfg, SYN, progress=False)
    _, rows, meta = load_embeddings(tmp_path / "emb" / SYN)
    assert {r["task_id"] for r in rows} == {f"{SYN}/09"} and meta["episodes"] == 1

    # a synthetic suite the config does not name: an empty splits.json and no dataset, and the
    # experts / snapshots / embed stages still leave their folders
    empty = tmp_path / "demos0"
    rep = generate_suite(SYN, DemosConfig(tasks=[1], episodes_per_task=3, heldout=1, evidence=1), empty / SYN,
                         progress=False)
    assert rep["episodes"] == 0 and read_splits(empty / SYN)["tasks"] == {}
    assert sorted(f.name for f in (empty / SYN).iterdir()) == ["demos_report.json", "splits.json"]
    assert run_experts(SYN, params, 1, empty, bb, tmp_path / "e0", tmp_path / "s0", workers=1) == []
    assert run_experts(SYN, params, 2, empty, bb, tmp_path / "e0", tmp_path / "s0", workers=1) == []
    assert json.loads((tmp_path / "e0" / SYN / "summary.json").read_text())["tasks"] == {}
    meta = run_embed(tiny_backbone, empty / SYN, tmp_path / "emb0" / SYN, ecfg, SYN, progress=False)
    assert meta["episodes"] == 0
