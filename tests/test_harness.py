"""The evaluation loop can report success: the scripted expert as the policy, through the
evaluate stage's scene, official init states, seeded settle steps, step limit and action path."""

from __future__ import annotations

import numpy as np
import pytest

from wizard_core.evaluate.protocol import EvalConfig

pytestmark = pytest.mark.sim


def test_the_scripted_expert_succeeds_through_the_evaluation_loop():
    from wizard_core.evaluate.harness import check_harness

    res = check_harness(["libero_goal/01", "libero_goal/07"], 2, EvalConfig(image_size=32), progress=False)
    assert res["success"] == {"libero_goal/01": 1.0, "libero_goal/07": 1.0}, res["rows"]
    assert all(r["expert"] == "success" and 0 < r["steps"] < 300 for r in res["rows"])


def test_a_broken_action_path_fails_the_check(monkeypatch):
    """The check can fail: with the horizontal axes of the action turned 180 degrees on the way
    to the simulator (a frame-convention bug), the same closed-loop expert no longer solves the task."""
    from wizard_core.evaluate import harness

    real = harness._HandBack.step

    def inverted(self, action):
        a = np.array(action, dtype=np.float64)
        a[:2] = -a[:2]
        return real(self, a)

    monkeypatch.setattr(harness._HandBack, "step", inverted)
    r = harness.scripted_episode("libero_goal/01", 0, EvalConfig(image_size=32, max_steps=150))
    assert not r["success"] and r["failure"] == "max_steps", r


def test_a_crashing_expert_is_an_error_episode(monkeypatch):
    from wizard_core.evaluate import harness
    from wizard_core.sim import scripted

    def boom(self, step):
        raise KeyError("no such object")

    monkeypatch.setattr(scripted.ScriptedExpert, "execute", boom)
    r = harness.scripted_episode("libero_goal/01", 0, EvalConfig(image_size=32, max_steps=50))
    assert not r["success"] and r["failure"].startswith("error:") and "scripted expert crashed" in r["failure"], r


def test_memorise_records_trains_and_tells_the_harness_from_the_policy(tiny_backbone, tmp_path):
    """The memorisation check at toy size: one scripted demo from one fresh layout, a few LoRA
    steps, closed-loop rollouts from that layout; its replay check proves the layout and action
    path reproduce the demo, and the teacher-forced errors are measured on both pixel paths."""
    import json

    import yaml

    from wizard_core.evaluate.harness import memorise
    from wizard_core.io.profiles import render_profile

    p = render_profile("smoke")
    p["experts"]["compile"] = False
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p))
    tiny_backbone.save(tmp_path / "bb")
    with pytest.raises(ValueError, match="sample must be one of.*'noisy'"):
        memorise("libero_goal/07", tmp_path / "bb", tmp_path / "bad", params, sample="noisy", progress=False)
    assert not (tmp_path / "bad").exists()  # refused before any work
    info = memorise("libero_goal/07", tmp_path / "bb", tmp_path / "m", params, steps=3, seeds=3, max_steps=10,
                    sample="zero", progress=False)
    assert info["replay_success"] is True  # the demo's own actions from its layout: the harness reproduces it
    assert info["sample"] == "zero" and info["seeds"] == 1  # a zero flow start is deterministic: one rollout
    assert info["train_steps"] == 3 and len(info["rows"]) == 1 and info["successes"] == 0  # 3 steps memorise nothing
    f = info["teacher_forced_error"]
    assert f["points"] == -(-info["demo_steps"] // 10) and f["recorded_frames"] > 0 and f["live_frames"] > 0
    assert json.loads((tmp_path / "m" / "memorise.json").read_text())["layout_seed"] == info["layout_seed"]


def test_the_closed_loop_stage_records_trains_and_tables_base_references_and_expert(tiny_backbone, tmp_path):
    """`stages.closed_loop` at toy size: DART demos for two tasks, their experts, the reference
    adapters built from them, one official-init episode per row and task, and the table in the
    fold tables' layout."""
    import csv
    import json
    import subprocess
    import sys
    from pathlib import Path

    import torch
    import yaml
    from safetensors.torch import load_file

    from wizard_core.io.profiles import render_profile

    p = render_profile("smoke")
    p["demos"]["workers"] = p["evaluate"]["workers"] = 1
    p["closed_loop"].update(tasks=[1, 7], mean_of_others=True, scales=[0.5])
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(p))
    tiny_backbone.save(tmp_path / "bb")
    out, rep = tmp_path / "cl", tmp_path / "report"
    r = subprocess.run([sys.executable, "-m", "stages.closed_loop", "--params", str(params), "--backbone",
                        str(tmp_path / "bb"), "--out", str(out), "--report", str(rep)],
                       capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr[-2000:]
    tasks = ["libero_goal/01", "libero_goal/07"]
    assert [t["task"] for t in json.loads((out / "demos" / "demos_report.json").read_text())["tasks"]] == tasks
    m = json.loads((out / "metrics.json").read_text())
    assert m["config"]["action_noise"] == 0.1 and m["config"]["tasks"] == [1, 7] and m["config"]["sample"] == "zero"
    methods = ["base", "mean-of-others", "expert-x0.5", "expert"]
    assert {k: m[k]["episodes"] for k in methods} == dict.fromkeys(methods, 2)
    expert = json.loads((out / "experts" / "01" / "expert.json").read_text())
    assert expert["steps"] == 3 and expert["episodes"] == 3 - 1  # the held-out demo never trains
    assert expert["train"]["num_threads"] == 0  # tasks train one at a time: all cores, not the stage's one
    assert m["expert"]["action_error"]["libero_goal/01"] == expert["heldout_action_error"]["expert"]
    assert all(m[k]["action_error"][t] > 0 for k in methods for t in tasks)
    sd = {n: load_file(str(out / d / "adapter" / "adapter_model.safetensors"))
          for n, d in (("01", "experts/01"), ("07", "experts/07"), ("mean", "references/mean-of-others/01"),
                       ("half", "references/expert-x0.5/01"))}
    for k in sd["01"]:  # task 01's mean of others is task 07's expert; its x0.5 halves B only
        assert torch.equal(sd["mean"][k], sd["07"][k])
        torch.testing.assert_close(sd["half"][k], sd["01"][k] * (0.5 if ".lora_B." in k else 1.0))
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert sorted((x["method"], x["task"]) for x in rows) == sorted((k, t) for k in methods for t in tasks)
    assert all(x["steps"] <= 20 for x in rows)
    table = list(csv.reader((rep / "table.csv").read_text().splitlines()))
    assert table[0] == ["method", "measure", "T1", "T2", "Avg"]
    assert [row[:2] for row in table[1:]] == [[k, x] for k in methods for x in ("success", "action_error")]
    assert "T1 = libero_goal/01; T2 = libero_goal/07" in (rep / "table.md").read_text()


def test_the_closed_loop_caption_names_only_the_reference_rows_it_has(tmp_path):
    from wizard_core.evaluate.closed_loop import write_table

    tasks = ["libero_goal/01"]
    m = {k: {"success": {tasks[0]: 0.5, "avg": 0.5}, "action_error": {tasks[0]: 0.3, "avg": 0.3}}
         for k in ("base", "mean-of-others", "expert-x0.5", "expert")}
    write_table(m, ["base", "expert"], tasks, tmp_path / "a")
    bare = (tmp_path / "a" / "table.md").read_text()
    assert "reference rows" not in bare and "trained on DART demos. T1 = libero_goal/01." in bare
    write_table(m, ["base", "expert-x0.5", "expert"], tasks, tmp_path / "b")
    scaled = (tmp_path / "b" / "table.md").read_text()
    assert "between them: expert-x<s>, the task's expert with its update scaled by s. T1" in scaled
    assert "mean-of-others, the mean" not in scaled


def test_the_closed_loop_section_names_a_bad_sample_scale_or_task_count():
    import pytest

    from wizard_core.evaluate.closed_loop import ClosedLoopConfig

    assert ClosedLoopConfig(sample=None).sample is None  # null: the evaluate section's
    with pytest.raises(ValueError, match="closed_loop.sample"):
        ClosedLoopConfig(sample="mean")
    assert ClosedLoopConfig(scales=[2.0, 0.2]).methods() == ["base", "mean-of-others", "expert-x0.2", "expert-x2",
                                                            "expert"]
    for bad in ([1.0], [0.0], [0.5, 0.5]):
        with pytest.raises(ValueError, match=r"closed_loop.scales .*got \["):
            ClosedLoopConfig(scales=bad)
    with pytest.raises(ValueError, match=r"mean_of_others needs at least 2 tasks, got tasks \[1\]"):
        ClosedLoopConfig(tasks=[1])
    assert ClosedLoopConfig(tasks=[1], mean_of_others=False, scales=[]).methods() == ["base", "expert"]
