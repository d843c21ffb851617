"""`wizard cv`: the fold's training tasks dealt into parts by suite, each recipe trained without the
part it is scored on, the fold's held-out tasks never read, and a rerun that resumes."""

from __future__ import annotations

import json

import pytest
import yaml
from pipeline_fixtures import build_all, stand_in_experts


def test_the_parts_deal_every_suite_across_them_and_are_seeded():
    from wizard_core.evaluate.crossval import cv_parts

    tasks = [f"libero_spatial/0{i}" for i in range(4)] + [f"libero_object/0{i}" for i in range(4)] + ["libero_10/00"]
    parts = cv_parts(tasks, 4, seed=0)
    assert sorted(t for p in parts for t in p) == sorted(tasks)  # disjoint and complete
    assert all({t.split("/")[0] for t in p} >= {"libero_spatial", "libero_object"} for p in parts)
    assert cv_parts(tasks, 4, seed=0) == parts and cv_parts(tasks, 4, seed=1) != parts
    with pytest.raises(ValueError, match="parts must be between 2"):
        cv_parts(tasks, 1)
    by_suite = cv_parts(tasks, 0, by_suite=True)
    assert [sorted({t.split("/")[0] for t in p}) for p in by_suite] == [["libero_10"], ["libero_object"], ["libero_spatial"]]
    assert sorted(t for p in by_suite for t in p) == sorted(tasks)
    with pytest.raises(ValueError, match="two suites"):
        cv_parts(tasks[:4], 0, by_suite=True)


def test_the_span_fit_recovers_a_target_in_the_span_and_falls_back_to_the_mean_outside_it():
    import torch

    from wizard_core.evaluate.crossval import fit_span

    g = torch.Generator().manual_seed(0)
    grids = torch.randn(4, 3, 2, 5, generator=g)  # (N, T, r, W)
    fit_on = torch.zeros(3, 1, 1, dtype=torch.bool)
    fit_on[:2] = True  # the weights read tokens 0 and 1; token 2 follows them
    mean = grids.mean(0)
    inside = mean + 0.7 * (grids[1] - mean) - 0.4 * (grids[3] - mean)
    fit, w, r2 = fit_span(grids, inside + 9 * (~fit_on), fit_on)  # token 2 of the target is not read
    assert r2 == pytest.approx(1.0, abs=1e-6) and torch.allclose(w[1] - w[0], torch.tensor(0.7), atol=1e-5)
    assert torch.allclose(fit, inside, atol=1e-5)  # token 2 too: mixed with the weights fitted on 0 and 1
    d = (grids - mean)[:, :2].flatten(1)  # (N, 20) over the fitted tokens
    q, _ = torch.linalg.qr(torch.cat([d.T, torch.randn(20, 1, generator=g)], 1))
    away = mean.clone()  # a departure orthogonal to every (G_i - mean): the span adds nothing
    away[:2] += q[:, -1].reshape(2, 2, 5) * 3
    fit, w, r2 = fit_span(grids, away, fit_on)
    assert r2 == pytest.approx(0.0, abs=1e-5) and torch.allclose(fit, mean, atol=1e-5)


def test_cross_validation_scores_each_recipe_on_tasks_it_never_trained_on(tmp_path, tiny_backbone, monkeypatch):

    import wizard_core.experts as experts_mod
    import wizard_core.metanet.train as train_mod
    from wizard_core.evaluate.crossval import render_cv, run_cv

    build_all(tmp_path, tiny_backbone)
    art = tmp_path
    tiny_backbone.save(art / "backbone")
    stand_in_experts(art, tiny_backbone)  # each task's last snapshot stands in for its expert
    recipe = tmp_path / "residual.yaml"
    recipe.write_text(yaml.safe_dump({
        "metanet": {"channels": [4, 4], "block_heights": [4, 4], "kernel": 3, "dropout": 0.0, "scale_hidden": 8,
                    "target": "residual", "decoder": "linear", "code_dim": 4},
        "loss": {}, "train_meta": {"steps": 4, "batch_size": 2, "lr": 0.01, "log_every": 2}, "evidence": {}}))
    trained_on = []
    fit = train_mod.fit_metanet

    def spy(md, rows, *a, **kw):
        trained_on.append(sorted({r["task_id"] for r in rows}))
        return fit(md, rows, *a, **kw)

    monkeypatch.setattr(train_mod, "fit_metanet", spy)
    out = tmp_path / "cv"
    rec = run_cv("goal", art, {"residual": recipe}, out, parts=3, bandwidths=(1.0,), progress=False, ridges=(0.5,),
                 kernel_slices=("both", "language"))
    train_tasks = ["libero_object/00", "libero_object/01", "libero_spatial/00"]
    assert sorted(t for p in rec["parts"] for t in p) == train_tasks
    for row in ("base", "expert", "mean-adapter", "kernel-mean@1", "kernel-ridge@1/0.5", "kernel-mean@1:language",
                "kernel-ridge@1/0.5:language", "residual"):
        assert sorted(rec["errors"][row]) == train_tasks, row  # no held-out goal task anywhere
    assert sorted(rec["errors"]["suite-mean"]) == ["libero_object/00", "libero_object/01"]  # spatial has no sibling
    assert len(trained_on) == 3 and all(set(tr).isdisjoint(p) for tr, p in zip(trained_on, rec["parts"], strict=True))
    assert rec["errors"]["residual"] != rec["errors"]["base"]
    s = rec["summary"]
    assert s["base"]["gain_of_means"] == pytest.approx(0.0) and s["expert"]["gain_of_means"] == pytest.approx(1.0)
    assert s["residual"]["tasks"] == 3 and "beats_base" in s["residual"]
    md = render_cv(rec)
    assert "| residual | 3 |" in md and "| suite-mean | 2 |" in md
    assert json.loads((out / "cv.json").read_text())["errors"] == rec["errors"]

    suites = run_cv("goal", art, {}, tmp_path / "cv-suite", by_suite=True, bandwidths=(1.0,), progress=False)
    assert suites["parts"] == [["libero_object/00", "libero_object/01"], ["libero_spatial/00"]]
    assert "suite-mean" not in suites["errors"]  # a new suite has no training task of its own suite
    assert sorted(suites["errors"]["kernel-mean@1"]) == ["libero_spatial/00"]  # one training task: no kernel
    assert "One part per suite" in render_cv(suites)

    def boom(*a, **kw):
        raise AssertionError("a resumed cross-validation re-scored a task")

    monkeypatch.setattr(experts_mod, "offline_action_error", boom)
    again = run_cv("goal", art, {"residual": recipe}, out, parts=3, bandwidths=(1.0,), progress=False, ridges=(0.5,),
                   kernel_slices=("both", "language"))
    assert again["errors"] == rec["errors"] and len(trained_on) == 3
    shrunk = tmp_path / "shrunk.yaml"
    shrunk.write_text(recipe.read_text().replace("code_dim: 4", "code_dim: 4\n  shrink: inner"))
    with pytest.raises(ValueError, match="evidence.slice must be one of .*'audio'"):
        run_cv("goal", art, {}, tmp_path / "cv3", parts=3, progress=False, kernel_slices=("audio",))
    with pytest.raises(ValueError, match="uses metanet.shrink"):
        run_cv("goal", art, {"shrunk": shrunk}, tmp_path / "cv2", parts=3, bandwidths=(), progress=False)
    with pytest.raises(ValueError, match="another fold or split"):
        run_cv("goal", art, {"residual": recipe}, out, parts=2, progress=False)


def test_a_meta_training_task_trains_every_part_and_is_never_scored(tmp_path, tiny_backbone, monkeypatch):
    import pipeline_fixtures
    from conftest import PROMPTS

    import wizard_core.metanet.train as train_mod
    from wizard_core.evaluate.crossval import render_cv, run_cv

    monkeypatch.setitem(pipeline_fixtures.SUITE_TASKS, "libero_90", {"libero_90/02": PROMPTS[1] + " " + PROMPTS[3]})
    build_all(tmp_path, tiny_backbone)
    tiny_backbone.save(tmp_path / "backbone")
    stand_in_experts(tmp_path, tiny_backbone)
    recipe = tmp_path / "linear.yaml"
    recipe.write_text(yaml.safe_dump({
        "metanet": {"channels": [4, 4], "block_heights": [4, 4], "kernel": 3, "dropout": 0.0, "scale_hidden": 8,
                    "target": "residual", "decoder": "linear", "code_dim": 4},
        "loss": {}, "train_meta": {"steps": 2, "batch_size": 2, "log_every": 1}, "evidence": {}}))
    trained_on = []
    fit = train_mod.fit_metanet

    def spy(md, rows, *a, **kw):
        trained_on.append({r["task_id"] for r in rows})
        return fit(md, rows, *a, **kw)

    monkeypatch.setattr(train_mod, "fit_metanet", spy)
    rec = run_cv("tasks", tmp_path, {"linear": recipe}, tmp_path / "cv", parts=2, bandwidths=(), progress=False,
                 oracle=True)
    assert rec["meta_tasks"] == ["libero_90/02"]
    # the oracle row: each task's best same-suite training expert of its part, read on its held-out episodes
    part_of = {t: k for k, p in enumerate(rec["parts"]) for t in p}
    assert rec.get("oracle"), "the fixture's two object tasks fall in different parts: each has a sibling"
    for t, per in rec["oracle"].items():
        assert per and all(u.split("/")[0] == t.split("/")[0] and part_of[u] != part_of[t] for u in per)
        assert rec["errors"]["oracle-sibling"][t] == min(per.values())
        # picked on the task's training episodes instead, and scored on its held-out ones
        train = rec["oracle_train"][t]
        assert sorted(train) == sorted(per) and train != per
        assert rec["errors"]["oracle-sibling:train"][t] == per[min(train, key=train.get)]
    assert sorted(rec["errors"]["oracle-sibling"]) == sorted(rec["oracle"]) == [
        t for t in part_of if any(u != t and u.split("/")[0] == t.split("/")[0] and part_of[u] != part_of[t] for u in part_of)]
    # the span oracle: fitted to each scored task's expert over its part's training tasks only
    assert sorted(rec["errors"]["oracle-span"]) == sorted(part_of) == sorted(rec["oracle_span"])
    for t, span in rec["oracle_span"].items():
        assert t not in span["weights"] and "libero_90/02" in span["weights"]
        assert {part_of[u] for u in span["weights"] if u in part_of} <= set(range(2)) - {part_of[t]}
        assert span["r2_b"] <= 1.0
    assert "libero_90/02" not in {t for p in rec["parts"] for t in p}
    assert not any("libero_90/02" in per for per in rec["errors"].values())  # never scored
    assert len(trained_on) == 2 and all("libero_90/02" in tr for tr in trained_on)  # trained in every part
    assert "beside the 1 meta-training-only tasks" in render_cv(rec)
    # the same split without the meta-training suite: no part trains on its task
    trained_on.clear()
    alone = run_cv("tasks", tmp_path, {"linear": recipe}, tmp_path / "cv-alone", parts=2, bandwidths=(),
                   progress=False, leave_out=("libero_90",))
    assert alone["parts"] == rec["parts"] and alone["meta_tasks"] == [] and alone["left_out_suites"] == ["libero_90"]
    assert len(trained_on) == 2 and not any("libero_90/02" in tr for tr in trained_on)
    assert "without the suites libero_90" in render_cv(alone)
    for suite in ("libero_goal", "libero_nowhere"):  # an evaluation suite is scored, not left out
        with pytest.raises(ValueError, match=f"leave_out names meta-training-only suites .*{suite}"):
            run_cv("tasks", tmp_path, {}, tmp_path / "cv-bad", parts=2, bandwidths=(), progress=False, leave_out=(suite,))
    with pytest.raises(ValueError, match="other meta-training tasks"):  # a resumed cv keeps its suites
        run_cv("tasks", tmp_path, {"linear": recipe}, tmp_path / "cv", parts=2, bandwidths=(), progress=False,
               leave_out=("libero_90",))
    with pytest.raises(ValueError, match="other meta-training tasks"):
        monkeypatch.setitem(rec, "meta_tasks", [])
        (tmp_path / "cv" / "cv.json").write_text(json.dumps(rec))
        run_cv("tasks", tmp_path, {"linear": recipe}, tmp_path / "cv", parts=2, bandwidths=(), progress=False)


def test_a_twin_expert_repeats_its_experts_recipe_with_another_seed(tmp_path, tiny_backbone, monkeypatch):
    import wizard_core.experts as experts_mod
    from wizard_core.evaluate.crossval import render_cv, run_cv
    from wizard_core.experts import PolicyTrainConfig, train_expert
    from wizard_core.lora import LoraSettings
    from wizard_core.train import TrainConfig

    build_all(tmp_path, tiny_backbone)
    tiny_backbone.save(tmp_path / "backbone")
    stand_in_experts(tmp_path, tiny_backbone)
    train = {"steps": 3, "batch_size": 4, "lr": 1e-2, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 0}
    cfg = PolicyTrainConfig(train=TrainConfig(**train), image_shift=2, compile=False)
    tasks = ["libero_object/00", "libero_object/01", "libero_spatial/00"]  # the goal fold's training tasks
    for t in tasks:
        train_expert(tiny_backbone, LoraSettings(rank=4, alpha=4), t, tmp_path / "demos" / t.split("/")[0],
                     tmp_path / "experts" / t, cfg, progress=False, offline=False)
    params = PolicyTrainConfig(train=TrainConfig(**{**train, "steps": 50}), image_shift=2)  # steps and seed: expert.json
    out = tmp_path / "cv"
    rec = run_cv("goal", tmp_path, {}, out, parts=3, bandwidths=(), progress=False, twin_seed=1, twin_options=params)
    assert sorted(rec["errors"]["expert-seed1"]) == sorted(rec["twins"]) == tasks
    for t in tasks:
        twin = json.loads((out / "twins-seed1" / t / "expert.json").read_text())
        orig = json.loads((tmp_path / "experts" / t / "expert.json").read_text())
        assert twin["steps"] == orig["steps"] == 3 and (twin["train"]["seed"], orig["train"]["seed"]) == (1, 0)
        assert twin["adapter_hash"] != orig["adapter_hash"]
        assert -1 <= rec["twins"][t]["dw_cosine"] < 0.9999 and rec["twins"][t]["norm_ratio"] > 0
    assert "A second expert of each task" in render_cv(rec)

    def boom(*a, **kw):
        raise AssertionError("a resumed cross-validation retrained a twin")

    monkeypatch.setattr(experts_mod, "train_expert", boom)
    assert run_cv("goal", tmp_path, {}, out, parts=3, bandwidths=(), progress=False, twin_seed=1,
                  twin_options=params)["twins"] == rec["twins"]
    with pytest.raises(AssertionError, match="retrained a twin"):  # another seed is another twin, not the cached one
        run_cv("goal", tmp_path, {}, out, parts=3, bandwidths=(), progress=False, twin_seed=2, twin_options=params)
    with pytest.raises(ValueError, match="twin_seed needs twin_options"):
        run_cv("goal", tmp_path, {}, tmp_path / "cv1", parts=3, bandwidths=(), progress=False, twin_seed=1)
    with pytest.raises(ValueError, match="expert's own seed"):
        run_cv("goal", tmp_path, {}, tmp_path / "cv0", parts=3, bandwidths=(), progress=False, twin_seed=0,
               twin_options=params)
    for t in tasks:  # experts that did not come from the experts stage
        (tmp_path / "experts" / t / "expert.json").unlink()
    with pytest.raises(ValueError, match="expert.json is missing"):
        run_cv("goal", tmp_path, {}, tmp_path / "cv2", parts=3, bandwidths=(), progress=False, twin_seed=1,
               twin_options=params)
