"""`make data-efficiency`: the meta-network trained on seeded, suite-stratified fractions of a fold's
training tasks and scored on its held-out tasks (offline and rolled out), never trained on them; a
rerun resumes."""

from __future__ import annotations

import json

import pytest
import yaml
from pipeline_fixtures import build_all, stand_in_experts


def test_subsets_keep_each_suites_share_and_are_seeded():
    from wizard_core.evaluate.dataeff import DataEfficiencyConfig, task_subset

    tasks = [f"libero_spatial/0{i}" for i in range(8)] + [f"libero_object/0{i}" for i in range(4)]
    half = task_subset(tasks, 0.5, seed=0)
    assert len(half) == 6 and sum(t.startswith("libero_spatial") for t in half) == 4  # 8:4 kept as 4:2
    assert set(half) <= set(tasks) and task_subset(tasks, 0.5, seed=0) == half and task_subset(tasks, 0.5, seed=1) != half
    assert task_subset(tasks, 1.0, seed=3) == sorted(tasks)
    assert len(task_subset(tasks, 0.01, seed=0)) == 2  # never fewer than two tasks
    assert set(task_subset(tasks, 0.25, seed=0)) != set(task_subset(tasks, 0.25, seed=1))
    with pytest.raises(ValueError, match="fractions"):
        DataEfficiencyConfig(fractions=[0.0, 1.0])
    with pytest.raises(ValueError, match="seeds"):
        DataEfficiencyConfig(seeds=[])
    with pytest.raises(ValueError, match="init_states"):
        DataEfficiencyConfig(init_states=-1)


def test_each_subset_trains_on_its_tasks_only_and_scores_the_heldout_tasks(tmp_path, tiny_backbone, monkeypatch):

    import wizard_core.evaluate.stage as stage_mod
    import wizard_core.metanet.train as train_mod
    from wizard_core.evaluate.dataeff import DataEfficiencyConfig, run_data_efficiency, write_outputs
    from wizard_core.evaluate.protocol import EvalConfig

    build_all(tmp_path, tiny_backbone)
    art = tmp_path
    tiny_backbone.save(art / "backbone")
    stand_in_experts(art, tiny_backbone)  # each task's last snapshot stands in for its expert
    params = tmp_path / "recipe.yaml"
    params.write_text(yaml.safe_dump({
        "metanet": {"channels": [4, 4], "block_heights": [4, 4], "kernel": 3, "dropout": 0.0, "scale_hidden": 8,
                    "target": "residual", "decoder": "linear", "code_dim": 4, "shrink": "inner"},
        "loss": {}, "train_meta": {"steps": 4, "batch_size": 2, "lr": 0.01, "log_every": 2}, "evidence": {}}))
    trained_on = []
    fit = train_mod.fit_metanet

    def spy(md, rows, *a, **kw):
        trained_on.append(sorted({r["task_id"] for r in rows}))
        return fit(md, rows, *a, **kw)

    monkeypatch.setattr(train_mod, "fit_metanet", spy)
    rolled = []  # the rollouts themselves: test_success_rates_*

    def rollouts(adapters, init_states, cfg, backbone_dir, where, *a, **kw):
        assert init_states == 1 and cfg.max_steps == 10 and where == out / "dataeff.json"
        for ad in adapters.values():
            assert ad is None or (ad / "adapter_model.safetensors").is_file()  # written before it is rolled out
        rolled.append(sorted(adapters))
        rates = {}
        for m, t in adapters:
            rates.setdefault(m, {})[t] = 0.5 if m == "wizard" else 0.0
        return rates

    monkeypatch.setattr(stage_mod, "success_rates", rollouts)
    cfg = DataEfficiencyConfig(fractions=[0.5, 1.0], seeds=[0, 1], init_states=1)
    out = tmp_path / "de"
    ev = EvalConfig(init_states=1, max_steps=10, workers=1)
    rec = run_data_efficiency("goal", art, params, out, cfg, progress=False, evaluate=ev)
    train_tasks = ["libero_object/00", "libero_object/01", "libero_spatial/00"]
    held = rec["heldout_tasks"]
    assert rec["train_tasks"] == train_tasks and held and all(t.startswith("libero_goal/") for t in held)
    assert sorted(rec["subsets"]) == ["0.5:0", "0.5:1", "1:0"] and len(trained_on) == 3
    assert rec["shrink_left_out"] == "inner" and rec["recipe"]["metanet"]["shrink"] == "none"  # no inner fold
    for sub, tr in zip(rec["subsets"].values(), trained_on, strict=True):
        assert sub["tasks"] == tr and set(tr) <= set(train_tasks)  # no held-out task reaches training
        assert len(tr) == (3 if sub["fraction"] == 1 else 2)
        assert sorted(sub["errors"]["wizard"]) == held == sorted(sub["errors"]["mean-adapter"])
        assert sub["success"] == {"wizard": dict.fromkeys(held, 0.5), "mean-adapter": dict.fromkeys(held, 0.0)}
    # the reference once, then each subset's WIZARD and mean adapters on every held-out task
    assert rolled == [sorted([("base", t) for t in held] + [("expert", t) for t in held])] + [
        sorted([("mean-adapter", t) for t in held] + [("wizard", t) for t in held])] * 3
    assert rec["reference_success"] == {"base": dict.fromkeys(held, 0.0), "expert": dict.fromkeys(held, 0.0)}
    assert rec["rollouts"]["init_states"] == 1 and rec["rollouts"]["max_steps"] == 10
    s = rec["summary"]
    assert sorted(s["fractions"]) == ["0.5", "1"] and s["fractions"]["0.5"]["subsets"] == 2
    assert s["fractions"]["1"]["tasks"] == 3 and s["base"] > 0
    assert s["base_success"] == 0.0 and all(r["wizard"]["success"] == 0.5 and r["mean-adapter"]["success"] == 0.0
                                            for r in s["fractions"].values())
    md = write_outputs(rec, out)
    assert "scored unshrunk" in md and "| 0.5 | 2 | 2 |" in md and "1 official init state(s)" in md
    assert "WIZARD success" in md and "wizard_success" in (out / "dataeff.csv").read_text().splitlines()[0]
    assert (out / "dataeff.png").stat().st_size > 1000 and (out / "dataeff.csv").is_file()
    tex = (out / "dataeff.tex").read_text()
    assert "\n0.5 & 2 & 2 & " in tex and "\n1 & 3 & 1 & " in tex and tex.rstrip().endswith(r"\end{tabular}")

    again = run_data_efficiency("goal", art, params, out, cfg, progress=False, evaluate=ev)  # resumes: nothing retrains
    assert len(trained_on) == 3 and again["subsets"] == json.loads((out / "dataeff.json").read_text())["subsets"]
    assert len(rolled) == 4  # nor is anything rolled out again
    other = tmp_path / "other.yaml"
    other.write_text(params.read_text().replace("code_dim: 4", "code_dim: 2"))
    with pytest.raises(ValueError, match="another fold, recipe, upstream or rollout settings"):
        run_data_efficiency("goal", art, other, out, cfg, progress=False, evaluate=ev)
    with pytest.raises(ValueError, match="rollout settings"):  # success from other episodes is not mixed in
        run_data_efficiency("goal", art, params, out, DataEfficiencyConfig(fractions=[0.5, 1.0], seeds=[0, 1]),
                            progress=False, evaluate=ev)


def test_success_rates_roll_out_each_adapter_and_fail_on_crashed_episodes(tmp_path, tiny_backbone):
    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.evaluate.stage import EvaluationError, success_rates

    tiny_backbone.save(tmp_path / "backbone")
    ev = EvalConfig(max_steps=3, workers=1)
    rates = success_rates({("base", "libero_goal/00"): None}, 2, ev, tmp_path / "backbone", tmp_path / "x.json",
                          progress=False)
    assert rates == {"base": {"libero_goal/00": 0.0}}  # two real 3-step episodes of the tiny policy
    with pytest.raises(EvaluationError, match=r"dataeff\.json.*missing adapter"):
        success_rates({("wizard", "libero_goal/00"): tmp_path / "nowhere"}, 1, EvalConfig(max_steps=5, workers=1),
                      tmp_path / "backbone", tmp_path / "dataeff.json", progress=False)
