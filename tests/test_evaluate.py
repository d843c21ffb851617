"""Evaluation harness: protocol constants, LIBERO-10 sub-goals, table layout from a synthetic
metrics file, a crashed episode is recorded (not fatal), evaluation never uses a demo layout."""

from __future__ import annotations

import csv
import json

import pytest

from wizard_core.evaluate.protocol import METHODS, EvalConfig, max_steps


def test_protocol_constants():
    assert {s: max_steps(s) for s in ("libero_spatial", "libero_object", "libero_goal", "libero_10")} == {
        "libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}
    from wizard_core.sim.config import SimConfig

    assert SimConfig().settle_steps == 10
    with pytest.raises(ValueError, match="init_states must be in"):
        EvalConfig(init_states=60)


@pytest.mark.sim
def test_libero10_subgoal_split():
    """LIBERO-10 goals are conjunctions: A and B are the first two parts; libero_10/05 (the book
    into the caddy) has a single part (A only); libero_10/08 has a third (the stove turned on),
    which counts only towards full success."""
    from wizard_core.evaluate.protocol import subgoals
    from wizard_core.libero.install import ensure_libero
    from wizard_core.libero.tasks import suite_tasks

    ensure_libero()
    from libero.libero.envs.bddl_utils import get_problem_info, robosuite_parse_problem

    counts = {}
    for t in suite_tasks("libero_10"):
        goal = robosuite_parse_problem(str(t.bddl_file))["goal_state"]
        parts = subgoals(goal)
        assert parts == [list(g) for g in goal] and all(len(p) in (2, 3) for p in parts)
        counts[t.task_id] = len(parts)
        assert get_problem_info(str(t.bddl_file))["language_instruction"]
    assert {k: v for k, v in counts.items() if v != 2} == {"libero_10/05": 1, "libero_10/08": 3}


def synthetic_metrics():
    m = {}
    for i, meth in enumerate(METHODS):
        succ = {f"libero_goal/{k:02d}": (k + i) % 3 / 2 for k in range(10)}
        err = {f"libero_goal/{k:02d}": 0.1 * (i + 1) for k in range(10)}
        m[meth] = {"success": {**succ, "avg": sum(succ.values()) / 10}, "action_error": {**err, "avg": 0.1 * (i + 1)}}
    return m


def test_a_cut_horizon_is_recorded_and_reported(tmp_path):
    from wizard_core.evaluate.protocol import max_steps
    from wizard_core.evaluate.report import run_report
    from wizard_core.evaluate.stage import summarize

    assert max_steps("libero_goal") == max_steps("libero_goal", EvalConfig()) == 300
    assert max_steps("libero_goal", EvalConfig(max_steps=60)) == 60
    with pytest.raises(ValueError, match="evaluate.max_steps"):
        EvalConfig(max_steps=0)
    rows = [{"method": "base", "task": "libero_goal/01", "success": False, "failure": "max_steps",
             "subgoal_a": None, "subgoal_b": None}]
    assert "max_steps" not in summarize(rows, {}, ["base"], ["libero_goal/01"])["base"]
    m = summarize(rows, {}, ["base"], ["libero_goal/01"], max_steps=60)
    assert m["base"]["max_steps"] == 60
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "metrics.json").write_text(json.dumps(m))
    run_report(tmp_path / "eval", "goal", tmp_path / "report")
    assert "cut at 60 steps" in (tmp_path / "report" / "table.md").read_text()


def test_table_layout(tmp_path):
    from wizard_core.evaluate.report import run_report

    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "metrics.json").write_text(json.dumps(synthetic_metrics()))
    run_report(tmp_path / "eval", "goal", tmp_path / "report")
    with open(tmp_path / "report" / "table.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["method", "measure"] + [f"T{i}" for i in range(1, 11)] + ["Avg"]
    assert [r["method"] for r in rows if r["measure"] == "success"] == list(METHODS)
    assert {r["measure"] for r in rows} == {"success", "action_error"}
    md = (tmp_path / "report" / "table.md").read_text()
    assert "## Success rate (%)" in md and "| wizard |" in md
    tex = (tmp_path / "report" / "table.tex").read_text()
    assert "\\toprule" in tex and "\\bottomrule" in tex
    assert (tmp_path / "report" / "success.png").stat().st_size > 1000


@pytest.mark.sim
def test_crashed_episode_is_recorded(tmp_path):
    from wizard_core.evaluate.stage import EpisodeJob, _episode_job

    row = _episode_job(EpisodeJob("wizard", "libero_goal/01", 0, str(tmp_path / "nope"), str(tmp_path / "no-backbone"),
                        EvalConfig().__dict__, {}, None))
    assert row["success"] is False and row["failure"].startswith("missing adapter")
    row = _episode_job(EpisodeJob("base", "libero_goal/01", 0, None, str(tmp_path / "no-backbone"), EvalConfig().__dict__,
                                  {}, None))
    assert row["success"] is False and row["failure"].startswith("error: BackboneError")


def test_summary_and_nearest_neighbour_logic():
    from wizard_core.evaluate.stage import summarize

    rows = [{"method": "base", "task": "libero_10/00", "success": s, "failure": "", "subgoal_a": a, "subgoal_b": b}
            for s, a, b in ((True, True, True), (False, True, False))]
    m = summarize(rows, {"base": {"libero_10/00": 0.5}}, ["base"], ["libero_10/00"])
    assert m["base"]["success"]["avg"] == 0.5 and m["base"]["subgoal_a"]["avg"] == 1.0
    assert m["base"]["subgoal_b"]["avg"] == 0.5 and m["base"]["action_error"]["avg"] == 0.5


@pytest.mark.sim
def test_evaluation_starts_from_official_init_states_only(tiny_backbone, tmp_path, monkeypatch):
    """The evaluate job resets to official init state k (demos start from fresh layouts, whose
    distance to every official state tests/test_demos.py checks): spy on the reset it performs."""
    import numpy as np

    from wizard_core.evaluate import stage
    from wizard_core.libero.tasks import load_init_states, parse_task_id
    from wizard_core.sim.env import LiberoSim

    tiny_backbone.save(tmp_path / "bb")
    seen = []

    def spy(self, init_state=None, seed=None):
        seen.append((None if init_state is None else np.asarray(init_state).copy(), seed))
        raise RuntimeError("stop after reset")

    monkeypatch.setattr(LiberoSim, "reset", spy)
    stage._CACHE.clear()
    row = stage._episode_job(stage.EpisodeJob("base", "libero_goal/01", 2, None, str(tmp_path / "bb"), EvalConfig().__dict__,
                                          {}, None))
    stage._CACHE.clear()
    assert row["failure"] == "error: RuntimeError: stop after reset"
    official = load_init_states(parse_task_id("libero_goal/01"))
    assert len(seen) == 1 and seen[0][0] is not None
    assert np.array_equal(seen[0][0], official[2])


@pytest.mark.sim
def test_rollouts_are_deterministic_for_a_fixed_seed(tiny_backbone, tmp_path):
    """Same (seed, method, task, init state) -> the same action sequence, in a fresh worker
    state; another evaluation seed changes the flow-matching noise and so the actions."""
    from wizard_core.evaluate import stage

    tiny_backbone.save(tmp_path / "bb")

    def once(seed):
        stage._CACHE.clear()
        cfg = EvalConfig(seed=seed, image_size=32, max_steps=25).__dict__  # cut short of goal's 300
        r = stage._episode_job(stage.EpisodeJob("base", "libero_goal/01", 0, None, str(tmp_path / "bb"), cfg, {}, None))
        stage._CACHE.clear()
        assert r["failure"] == "max_steps" and r["steps"] == 25, r
        return r["actions_sha1"]

    a, b, c = once(0), once(0), once(1)
    assert a == b and len(a) == 40
    assert a != c


def test_worker_keeps_only_the_current_tasks_scene(monkeypatch):
    """A LIBERO scene costs ~0.8 GB in a worker: moving on to a task closes the others' scenes
    (a worker that kept a suite's ten reached ~10 GB and was killed for memory)."""
    from wizard_core.evaluate import stage

    class Scene:
        closed = 0

        def close(self):
            Scene.closed += 1

    keep = ("sim", "libero_goal/01", 64, "{}")
    policy = ("policy", "bb", "base", "None", None)
    cache = {("sim", "libero_goal/00", 64, "{}"): Scene(), keep: Scene(), policy: object()}
    monkeypatch.setattr(stage, "_CACHE", cache)
    stage._drop_other_scenes(keep)
    assert set(cache) == {keep, policy} and Scene.closed == 1


def _fake_fold(tmp_path, monkeypatch, outcome):
    """evaluate_fold with rollouts replaced by `outcome(method, task, k) -> failure string`."""
    from wizard_core.evaluate import stage

    calls = []

    def job(args):
        m, t, k = args.method, args.task_id, args.init_state
        calls.append((m, t, k))
        f = outcome(m, t, k)
        return {"method": m, "suite": t.split("/")[0], "task": t, "init_state": k, "success": f == "",
                "steps": 3, "failure": f, "subgoal_a": None, "subgoal_b": None, "actions_sha1": ""}

    monkeypatch.setattr(stage, "_episode_job", job)
    monkeypatch.setattr(stage, "offline_errors", lambda *a, **k: {})
    ad = tmp_path / "experts" / "libero_goal" / "01" / "adapter"
    ad.mkdir(parents=True)
    (ad / "adapter_model.safetensors").write_bytes(b"v1")
    (ad / "adapter_config.json").write_text("{}")
    roots = {k: tmp_path / k for k in ("experts", "baselines", "generated", "demos")}

    def go(**cfg):
        calls.clear()
        c = EvalConfig(**{"methods": ["base", "expert"], "init_states": 2, "workers": 1, **cfg})
        return stage.evaluate_fold("goal", c, roots, tmp_path / "bb", tmp_path / "eval", tasks=["libero_goal/01"],
                                 progress=False)
    return go, calls, ad


def test_a_crash_is_an_error_counted_per_method_and_fails_the_stage(tmp_path, monkeypatch):
    from wizard_core.evaluate.stage import EvaluationError

    go, calls, _ = _fake_fold(tmp_path, monkeypatch, lambda m, t, k: "error: BackboneError: gone" if m == "expert" else "")
    with pytest.raises(EvaluationError, match=r"2 of 4 episodes errored .*'expert': 2"):
        go()
    m = json.loads((tmp_path / "eval" / "metrics.json").read_text())  # what was measured is still written
    assert m["expert"]["errors"] == 2 and m["expert"]["success"]["avg"] is None  # not a 0% success
    assert m["base"]["errors"] == 0 and m["base"]["success"]["avg"] == 1.0
    go(max_error_fraction=0.5)  # at the threshold: the stage passes, the errors stay counted
    assert sorted(calls) == [("expert", "libero_goal/01", 0), ("expert", "libero_goal/01", 1)]  # errors are retried


def test_the_resume_log_keeps_only_rows_of_todays_inputs(tmp_path, monkeypatch):
    from wizard_core.evaluate.stage import PARTIAL

    go, calls, ad = _fake_fold(tmp_path, monkeypatch, lambda m, t, k: "max_steps")
    go(init_states=3)
    assert len(calls) == 6
    log = tmp_path / "eval" / PARTIAL
    log.write_text(log.read_text() + '{"method": "base", "task": "libero_go')  # a kill mid-line
    go(init_states=2)  # fewer init states: nothing to run, and rows #02 leave the table
    assert calls == []
    assert len(__import__("pyarrow.parquet").parquet.read_table(tmp_path / "eval" / "episodes.parquet")) == 4
    (ad / "adapter_model.safetensors").write_bytes(b"v2")  # a new expert adapter: its rows are stale
    go(init_states=2)
    assert sorted(calls) == [("expert", "libero_goal/01", 0), ("expert", "libero_goal/01", 1)]
    go(init_states=2, seed=1)  # another evaluation seed: every episode again
    assert len(calls) == 4


def test_a_workers_cached_scene_and_policy_are_those_of_the_asked_settings(tmp_path, tiny_backbone):
    """A process that evaluates at another image size or with another backbone (the paper check
    after an evaluation, in one test worker) must not get the scene or policy built before."""
    from dataclasses import asdict

    from wizard_core.evaluate import stage
    from wizard_core.sim.config import SimConfig

    stage._CACHE.clear()
    sim_d = asdict(SimConfig())
    try:
        _, a = stage.episode_sim("libero_goal/00", EvalConfig(image_size=64), sim_d)
        assert stage.episode_sim("libero_goal/00", EvalConfig(image_size=64), sim_d)[1] is a  # kept
        _, b = stage.episode_sim("libero_goal/00", EvalConfig(image_size=56), sim_d)
        assert b is not a and (a.cfg.image_size, b.cfg.image_size) == (64, 56)
        assert sum(k[0] == "sim" for k in stage._CACHE) == 1  # one scene held at a time
        tiny_backbone.save(tmp_path / "one")
        tiny_backbone.save(tmp_path / "two")
        bb1, _ = stage._policy("base", None, str(tmp_path / "one"))
        assert stage._policy("base", None, str(tmp_path / "one"))[0] is bb1
        bb2, p2 = stage._policy("base", None, str(tmp_path / "two"))
        assert bb2 is not bb1 and p2 is bb2.policy
    finally:
        stage._close_scenes()
        stage._CACHE.clear()
