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
    info = memorise("libero_goal/07", tmp_path / "bb", tmp_path / "m", params, steps=3, seeds=1, max_steps=10,
                    progress=False)
    assert info["replay_success"] is True  # the demo's own actions from its layout: the harness reproduces it
    assert info["train_steps"] == 3 and len(info["rows"]) == 1 and info["successes"] == 0  # 3 steps memorise nothing
    f = info["teacher_forced_error"]
    assert f["points"] == -(-info["demo_steps"] // 10) and f["recorded_frames"] > 0 and f["live_frames"] > 0
    assert json.loads((tmp_path / "m" / "memorise.json").read_text())["layout_seed"] == info["layout_seed"]
