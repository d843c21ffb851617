"""The demos stage: scripted episodes from fresh layouts recorded as a LeRobotDataset that
reads back; no official init state is ever used; a killed run leaves nothing partial; the
LeRobot source imports an existing dataset; bad suite / task ids are named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytestmark = [pytest.mark.sim, pytest.mark.slow]

CFG = dict(tasks=[2], episodes_per_task=3, heldout=1, evidence=1, image_size=32, workers=1, max_attempts_factor=4)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from wizard_core.sim.demos import DemosConfig, generate_suite

    out = tmp_path_factory.mktemp("demos") / "libero_object"
    rep = generate_suite("libero_object", DemosConfig(**CFG), out, progress=False)
    return out, rep


def test_dataset_reads_back(demos):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, rep = demos
    assert rep["episodes"] == 3 and rep["tasks"][0]["kept"] == 3
    ds = LeRobotDataset("wizard/libero_object", root=out)
    assert ds.num_episodes == 3
    item = ds[0]
    assert item["observation.images.image"].shape == (3, 32, 32)
    assert item["observation.images.image2"].shape == (3, 32, 32)
    assert item["observation.state"].shape == (8,) and item["action"].shape == (7,)
    assert item["task"] == "pick up the salad dressing and place it in the basket"
    side = json.loads((out / "wizard.json").read_text())
    assert side["scripted"] is True and side["source"] == "scripted"
    assert set(side["episode_task"].values()) == {"libero_object/02"}
    assert ds.meta.fps == 20
    splits = json.loads((out / "splits.json").read_text())
    assert sorted(splits["tasks"]["libero_object/02"].values()) == ["evidence", "heldout", "train"]
    report = json.loads((out / "demos_report.json").read_text())  # no wall time: a rerun writes the same bytes
    assert report["episodes"] == 3 and "seconds" not in report and "seconds" not in report["tasks"][0]
    assert rep["seconds"] >= 0  # the caller (the stage's log) still gets it


def test_an_episodes_frames_decode_in_one_pass_to_the_pixels_of_item_access(demos):
    """`DemoSet.images` (one decode per camera video) gives the frames `LeRobotDataset[i]` gives,
    bit for bit, for every frame of every episode and for a few offsets; bad offsets are named."""
    from wizard_core.data.demos import IMAGE_KEYS, DemoDataError, DemoSet

    out, _ = demos
    ds = DemoSet(out)
    for e in ds.episodes:
        imgs = ds.images(e, list(range(e.length)), ["image", "image2"])
        assert imgs["image"].shape == (e.length, 3, 32, 32) and imgs["image"].dtype == torch.float32
        for j in range(e.length):
            item = ds.dataset[e.start + j]
            for c, key in IMAGE_KEYS.items():
                assert torch.equal(imgs[c][j], item[key]), (e.index, j, c)
        few = ds.frames(e, [e.length - 1, 0], ["image2"])
        assert few["image2"].shape == (2, 3, 32, 32)
        assert np.array_equal(few["image2"][0], ds.dataset[e.stop - 1]["observation.images.image2"].numpy())
    with pytest.raises(DemoDataError, match="offsets"):
        ds.images(ds.episodes[0], [ds.episodes[0].length], ["image"])
    with pytest.raises(DemoDataError, match="unknown camera"):
        ds.images(ds.episodes[0], [0], ["wrist"])


def test_no_demo_uses_an_official_init_state(demos):
    from wizard_core.libero.tasks import load_init_states, parse_task_id
    from wizard_core.sim.config import SimConfig
    from wizard_core.sim.demos import official_distance
    from wizard_core.sim.env import LiberoSim

    out, _ = demos
    side = json.loads((out / "wizard.json").read_text())
    task = parse_task_id("libero_object/02")
    official = load_init_states(task)
    with LiberoSim(task, SimConfig(image_size=32, init_noise=0.01)) as sim:
        for seed in side["episode_seed"].values():
            sim.cfg.settle_steps = 10
            sim.reset(seed=seed)
            assert official_distance(sim.sim_state(), official) > 1e-3
    # and the recorded first states are not those of an official state's layout either
    from wizard_core.data.demos import DemoSet

    ds = DemoSet(out)
    first_states = [ds.actions_states(e)[1][0] for e in ds.episodes]
    assert len({tuple(np.round(s, 4)) for s in first_states}) == 3  # three distinct fresh layouts


def test_killed_run_leaves_no_partial_dataset_and_rerun_completes(tmp_path, monkeypatch):
    """A kill while the dataset is written leaves nothing at the output path; the rerun writes
    it from the per-task cache without recording again (the recorder is faked: the simulator's
    recording is the `demos` fixture's, and scripts/faults.sh kills the real stage)."""
    from wizard_core.data import write as w
    from wizard_core.sim import demos as d

    calls = []
    monkeypatch.setattr(d, "record_task", _fake_recorder(calls))
    out = tmp_path / "libero_object"
    n = {"added": 0}
    real = w.DemoWriter.add_episode

    def dying(self, *a, **k):
        n["added"] += 1
        if n["added"] == 2:
            raise KeyboardInterrupt("killed")
        return real(self, *a, **k)

    monkeypatch.setattr(w.DemoWriter, "add_episode", dying)
    cfg = d.DemosConfig(**CFG)
    with pytest.raises(KeyboardInterrupt):
        d.generate_suite("libero_object", cfg, out, progress=False)
    assert not out.exists() and calls == [("libero_object/02", 0)]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".libero_object.") and p.suffix == ".tmp"]
    monkeypatch.setattr(w.DemoWriter, "add_episode", real)
    calls.clear()
    rep = d.generate_suite("libero_object", cfg, out, progress=False)  # resumes from the per-task cache
    assert calls == [] and rep["episodes"] == 3 and (out / "meta" / "info.json").is_file()


def test_unknown_suite_and_task_are_named(tmp_path):
    from wizard_core.sim.demos import DemosConfig, generate_suite

    with pytest.raises(ValueError, match="unknown LIBERO suite 'libero_moon'"):
        generate_suite("libero_moon", DemosConfig(**CFG), tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match=r"unknown task index\(es\) \[42\]"):
        generate_suite("libero_goal", DemosConfig(**{**CFG, "tasks": [42]}), tmp_path / "x", progress=False)


def test_lerobot_source_imports_an_existing_dataset(tmp_path):
    """A small dataset in the community-conversion layout (prompts of libero_goal) is imported."""
    from wizard_core.data.demos import DemoSet
    from wizard_core.data.write import DemoWriter
    from wizard_core.libero.tasks import suite_tasks
    from wizard_core.sim.demos import DemosConfig, import_lerobot

    src = tmp_path / "community"
    rng = np.random.default_rng(0)
    goal = suite_tasks("libero_goal")
    with DemoWriter(src, "libero", fps=10, image_size=48, scripted=False) as w:
        for t in (goal[1], goal[4], suite_tasks("libero_object")[0]):  # one task of another suite
            for _ in range(4):
                n = 6
                frames = {k: rng.integers(0, 255, size=(n, 48, 48, 3)).astype(np.uint8) for k in ("image", "image2")}
                w.add_episode(frames, rng.normal(size=(n, 8)).astype(np.float32),
                              rng.uniform(-1, 1, size=(n, 7)).astype(np.float32), t.language.upper(), "?")
    (src / "wizard.json").unlink()  # a foreign dataset has no sidecar of ours
    cfg = DemosConfig(source="lerobot", root=str(src), episodes_per_task=3, heldout=1, evidence=1, image_size=32)
    rep = import_lerobot("libero_goal", cfg, tmp_path / "out")
    assert rep["episodes"] == 6 and {t["task"] for t in rep["tasks"]} == {"libero_goal/01", "libero_goal/04"}
    ds = DemoSet(tmp_path / "out")
    assert ds.sidecar["scripted"] is False
    assert ds.dataset[0]["observation.images.image"].shape == (3, 32, 32)


def test_recording_falls_back_to_plan_then_replay_on_a_failing_task(monkeypatch):
    """Frames are rendered during the plan while at least half the plans succeed; otherwise
    plans run physics-only and only a successful one is replayed with rendering. Both
    ways record one frame and one state per kept action."""
    from wizard_core.libero.tasks import parse_task_id
    from wizard_core.sim import demos as D
    from wizard_core.sim.config import SimConfig
    from wizard_core.sim.scripted import ScriptedExpert, Trace

    real_run, real_replay = ScriptedExpert.run, D._replay
    live, replays = [], []

    def flaky(self, init_state=None, seed=None, noise_seed=None):
        live.append(self.before_step is not None)
        if len(live) == 1:
            self.before_step(self.sim.reset(seed=seed))  # a frame recorded, then the plan fails
            return Trace(success=False, reason="forced failure")
        return real_run(self, init_state=init_state, seed=seed, noise_seed=noise_seed)

    monkeypatch.setattr(ScriptedExpert, "run", flaky)
    monkeypatch.setattr(D, "_replay", lambda *a: replays.append(1) or real_replay(*a))
    cfg = D.DemosConfig(tasks=[2], episodes_per_task=2, heldout=0, evidence=0, image_size=32, workers=1)
    rec = D.record_task(parse_task_id("libero_object/02"), cfg, SimConfig(image_size=32))
    assert live == [True, False, True]  # 0 of 1 kept -> physics-only plan; 1 of 2 kept -> live again
    assert replays == [1] and rec["report"]["failures"] == {"forced failure": 1}
    assert rec["report"]["kept"] == 2
    for e in rec["episodes"]:
        n = len(e["action"])
        assert n > 50 and e["image"].shape == (n, 32, 32, 3) and e["image2"].shape[0] == n and e["state"].shape == (n, 8)


def _fake_recorder(calls):
    """record_task without the simulator: episodes whose seed is the demos seed (what changed)."""
    def record(task, cfg, sim_cfg=None, progress=None):
        calls.append((task.task_id, cfg.seed))
        s = cfg.image_size
        eps = [{"image": np.full((8, s, s, 3), 60 * i, np.uint8), "image2": np.full((8, s, s, 3), 90, np.uint8),
                "state": np.zeros((8, 8), np.float32), "action": np.full((8, 7), cfg.seed, np.float32),
                "seed": cfg.seed * 100 + i, "official_distance": 1.0} for i in range(cfg.episodes_per_task)]
        return {"episodes": eps, "report": {"task": task.task_id, "kept": len(eps), "attempts": len(eps)}}
    return record


def test_changed_settings_after_a_killed_run_record_afresh(tmp_path, monkeypatch, capsys):
    """The per-task cache is keyed by the settings: a killed run's recordings under seed 0 never
    enter a rerun under seed 1, and an unreadable cache file is recorded again."""
    from wizard_core.data import write as w
    from wizard_core.data.demos import DemoSet
    from wizard_core.sim import demos as d

    calls = []
    monkeypatch.setattr(d, "record_task", _fake_recorder(calls))
    out = tmp_path / "libero_object"
    real = w.DemoWriter.add_episode

    def dying(self, *a, **k):
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(w.DemoWriter, "add_episode", dying)
    cfg = d.DemosConfig(**{**CFG, "tasks": [2, 3]})
    with pytest.raises(KeyboardInterrupt):
        d.generate_suite("libero_object", cfg, out, progress=False)
    work = tmp_path / ".libero_object.work"
    assert len(list(work.glob("*.npz"))) == 1  # task 02 recorded and cached under seed 0 before the kill
    monkeypatch.setattr(w.DemoWriter, "add_episode", real)
    calls.clear()
    rep = d.generate_suite("libero_object", d.DemosConfig(**{**vars(cfg), "seed": 1}), out, progress=False)
    assert sorted(calls) == [("libero_object/02", 1), ("libero_object/03", 1)]  # nothing reused
    ds = DemoSet(out)
    assert {float(ds.actions_states(e)[0][0, 0]) for e in ds.episodes} == {1.0}
    assert rep["episodes"] == 6

    # a torn cache file (a kill mid-write on an older version, a full disk) is recorded again
    from wizard_core.libero.tasks import suite_tasks

    cfg2 = d.DemosConfig(**{**vars(cfg), "seed": 2})
    out2 = tmp_path / "x" / "libero_object"
    work2 = out2.parent / ".libero_object.work"
    work2.mkdir(parents=True)
    path = d.task_cache_path(work2, suite_tasks("libero_object")[2], cfg2, None)
    path.write_bytes(b"PK\x03\x04 torn")
    path.with_suffix(".json").write_text("{")
    calls.clear()
    d.generate_suite("libero_object", cfg2, out2, progress=False)
    assert "unreadable task cache" in capsys.readouterr().out
    assert sorted(calls) == [("libero_object/02", 2), ("libero_object/03", 2)]


def test_the_cache_key_follows_what_a_recording_depends_on():
    from wizard_core.libero.tasks import suite_tasks
    from wizard_core.sim.config import SimConfig
    from wizard_core.sim.demos import DemosConfig, task_cache_key

    t = suite_tasks("libero_object")[2]
    base = task_cache_key(t, DemosConfig(**CFG), SimConfig())
    assert task_cache_key(t, DemosConfig(**{**CFG, "workers": 4}), SimConfig()) == base
    for change in ({"seed": 1}, {"init_noise": 0.02}, {"episodes_per_task": 4}, {"max_steps": 300},
                   {"action_noise": 0.05}):
        assert task_cache_key(t, DemosConfig(**{**CFG, **change}), SimConfig()) != base, change
    assert task_cache_key(t, DemosConfig(**CFG), SimConfig(msaa=not SimConfig().msaa)) != base
    assert task_cache_key(suite_tasks("libero_object")[3], DemosConfig(**CFG), SimConfig()) != base
