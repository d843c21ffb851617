"""The offline LIBERO env: builds, steps physics-only, renders on demand bit-identically to the
env's own cameras, converts observations as lerobot does, and runs rollouts with success."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wizard_core.libero.tasks import load_init_states, parse_task_id, suite_tasks
from wizard_core.sim.config import SimConfig

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def goal_sim():
    from wizard_core.sim.env import LiberoSim

    task = next(t for t in suite_tasks("libero_goal") if t.language == "turn on the stove")
    sim = LiberoSim(task, SimConfig(image_size=64))
    yield sim
    sim.close()


def test_task_ids_and_clear_errors():
    assert parse_task_id("libero_object/03").task_id == "libero_object/03"
    assert len(suite_tasks("libero_90")) == 90
    with pytest.raises(ValueError, match="unknown LIBERO suite 'libero_fake'"):
        parse_task_id("libero_fake/00")
    with pytest.raises(ValueError, match="libero_goal has tasks 00..09"):
        parse_task_id("libero_goal/12")
    with pytest.raises(ValueError, match="bad task id"):
        parse_task_id("libero_goal")


def test_official_init_state_and_physics_only_step(goal_sim):
    states = load_init_states(goal_sim.task)
    assert states.shape[0] == 50
    goal_sim.cfg.settle_steps = 0
    try:
        goal_sim.reset(init_state=states[3])
        np.testing.assert_allclose(goal_sim.sim_state()[1:], states[3][1:], atol=1e-8)
    finally:
        goal_sim.cfg.settle_steps = 10
    res = goal_sim.step([0, 0, 0, 0, 0, 0, -1])
    assert not any(k.endswith("_image") for k in res.obs)  # stepping renders nothing
    assert "robot0_eef_pos" in res.obs


def test_an_init_state_gives_the_same_episode_whatever_the_global_rng():
    """The fresh reset under an init state is seeded: its layout is overwritten, but its physics
    carries into the episode, so an unseeded one made the same init state give other episodes
    (the scripted expert's took 138 to 153 steps on goal/07's init state 0)."""
    from wizard_core.sim.env import LiberoSim

    task = parse_task_id("libero_goal/07")
    state = load_init_states(task)[0]
    actions = np.tile([0.3, -0.2, -0.4, 0.0, 0.0, 0.0, 1.0], (30, 1))
    ends = []
    for k in range(2):
        np.random.seed(k)
        with LiberoSim(task, SimConfig(image_size=32)) as sim:
            sim.reset(init_state=state)
            for a in actions:
                sim.step(a)
            ends.append(sim.sim_state())
    assert np.array_equal(ends[0], ends[1])


def test_an_episode_does_not_depend_on_the_one_before_it_in_the_same_sim():
    """Evaluation workers cache one sim per task and soft-reset it, and which episode follows
    which depends on the pool's timing. The grippers integrate their command across steps, so
    without zeroing it an episode after a gripper-closing one ended ~1e-6 from the same episode
    in a fresh sim (and closed-loop control amplifies that)."""
    from wizard_core.sim.env import LiberoSim

    task = parse_task_id("libero_goal/07")
    states = load_init_states(task)
    close = np.tile([0.2, 0.1, -0.3, 0.0, 0.0, 0.0, 1.0], (25, 1))
    probe = np.tile([-0.2, 0.3, 0.1, 0.0, 0.0, 0.1, -1.0], (15, 1))

    def episode(sim, state, actions):
        sim.reset(init_state=state, seed=3)
        for a in actions:
            sim.step(a)
        return sim.sim_state()

    with LiberoSim(task, SimConfig(image_size=32)) as sim:
        first = episode(sim, states[1], probe)
        episode(sim, states[0], close)  # ends with the gripper command closed
        again = episode(sim, states[1], probe)
    assert np.array_equal(first, again), np.abs(first - again).max()


def test_render_matches_env_camera_and_is_not_blank(goal_sim):
    goal_sim.reset(seed=11)
    frames = goal_sim.render()
    assert set(frames) == {"agentview", "robot0_eye_in_hand"}
    for f in frames.values():
        assert f.shape == (64, 64, 3) and f.dtype == np.uint8 and f.std() > 5
    inner = goal_sim.env.env
    names = [f"{c}_image" for c in goal_sim.cfg.cameras]
    for n in names:
        inner.modify_observable(observable_name=n, attribute="enabled", modifier=True)
    try:
        obs = inner._get_observations(force_update=True)
    finally:
        for n in names:
            inner.modify_observable(observable_name=n, attribute="enabled", modifier=False)
    for c in goal_sim.cfg.cameras:
        assert np.array_equal(obs[f"{c}_image"], frames[c])


def test_msaa_switch(goal_sim):
    goal_sim.render()
    assert goal_sim.env.sim._render_context_offscreen.con.offSamples == 0
    from wizard_core.sim.env import LiberoSim

    with LiberoSim(goal_sim.task, SimConfig(image_size=32, msaa=True)) as s:
        s.reset(seed=0)
        s.render()
        assert s.env.sim._render_context_offscreen.con.offSamples > 0


def test_render_mesh_faces_lightens_frames_not_physics(goal_sim):
    """`render_mesh_faces` decimates the meshes of the GL context only: the same actions give
    bit-identical physics, the context holds far fewer triangles, and frames stay close."""
    from wizard_core.sim.env import LiberoSim
    from wizard_core.sim.render_mesh import simplified_render_model

    with pytest.raises(ValueError, match="render_mesh_faces must be >= 0"):
        SimConfig(render_mesh_faces=-1)
    acts = [[0.4, 0.2, -0.3, 0, 0, 0.1, -1]] * 15 + [[-0.2, 0.1, 0.4, 0.1, 0, 0, 1]] * 15
    runs = []
    for cap in (0, 2000):
        with LiberoSim(goal_sim.task, SimConfig(image_size=64, render_mesh_faces=cap)) as s:
            s.reset(seed=3)
            frames = [s.render()]
            for a in acts:
                s.step(a)
            frames.append(s.render())
            runs.append((s.sim_state(), frames, s.render_stats))
            if cap:
                model = s.env.sim.model._model
                assert s.env.sim._render_context_offscreen.con is s._own_con
    (full_state, full_frames, none), (lite_state, lite_frames, stats) = runs
    assert none is None and np.array_equal(full_state, lite_state)
    assert stats.faces_before == int(model.mesh_facenum.sum()) > 3 * stats.faces_after
    rm, _ = simplified_render_model(model, 2000)
    assert rm.mesh_facenum.max() <= 2000 * 1.05 and model.mesh_facenum.max() > 2000  # physics model untouched
    for a, b in zip(full_frames, lite_frames, strict=True):
        for c in a:
            diff = np.abs(a[c].astype(int) - b[c].astype(int)).mean()
            assert 0 < diff < 8, (c, diff)  # changed, slightly (0-255 scale)


def test_policy_observation_matches_lerobot_convention(goal_sim):
    from wizard_core.sim.env import state_vector, to_policy_observation

    raw = goal_sim.reset(seed=5)
    frames = goal_sim.render()
    obs = to_policy_observation(raw, frames, goal_sim.task.language)
    img = obs["observation.images.image"]
    assert img.shape == (1, 3, 64, 64) and img.dtype == torch.float32
    want = torch.from_numpy(frames["agentview"][::-1, ::-1].copy()).permute(2, 0, 1).float() / 255
    assert torch.equal(img[0], want)  # rotated 180 degrees, [0, 1]
    state = obs["observation.state"][0]
    assert state.shape == (8,)
    np.testing.assert_allclose(state[:3].numpy(), raw["robot0_eef_pos"], atol=1e-6)
    np.testing.assert_allclose(state[6:].numpy(), raw["robot0_gripper_qpos"], atol=1e-6)
    np.testing.assert_allclose(state.numpy(), state_vector(raw), atol=1e-6)
    assert obs["task"] == "turn on the stove"


def test_rollout_max_steps_and_error_are_failures(goal_sim):
    from wizard_core.sim.rollout import ReplayPolicy, run_episode

    r = run_episode(goal_sim, ReplayPolicy([[0, 0, 0, 0, 0, 0, -1]], observe_every=4), max_steps=10, seed=1)
    assert (r.success, r.steps, r.reason, r.frames_rendered) == (False, 10, "max_steps", 3)

    class Broken(ReplayPolicy):
        def act(self, obs):
            if self.i == 2:
                raise RuntimeError("policy exploded")
            return super().act(obs)

    r = run_episode(goal_sim, Broken([[0, 0, 0, 0, 0, 0, -1]]), max_steps=10, seed=1)
    assert not r.success and r.reason.startswith("error: RuntimeError: policy exploded")


def test_rollout_detects_success(goal_sim):
    """Turning the stove knob past its on-threshold during an episode ends it as a success."""
    from wizard_core.sim.rollout import ReplayPolicy, run_episode

    class TurnKnob(ReplayPolicy):
        def act(self, obs):
            if self.i == 3:
                goal_sim.env.sim.data.set_joint_qpos("flat_stove_1_button", 0.9)
            return super().act(obs)

    r = run_episode(goal_sim, TurnKnob([[0, 0, 0, 0, 0, 0, -1]]), max_steps=20, seed=2)
    assert r.success and r.reason == "success" and r.steps == 4


def test_chunk_policy_renders_once_per_chunk(goal_sim, tiny_backbone, small_cfg):
    from wizard_core.sim.rollout import ChunkPolicy, run_episode

    pol = ChunkPolicy(tiny_backbone)
    r = run_episode(goal_sim, pol, max_steps=6, seed=3)
    assert r.reason == "max_steps", r.reason
    assert r.frames_rendered == 6 // small_cfg.n_action_steps
    assert all(np.isfinite(a).all() and a.shape == (7,) for a in r.actions)


def test_zero_sampling_gives_one_chunk_per_observation_whatever_the_seed(tiny_backbone, small_cfg):
    """`sample: zero` starts each chunk's flow from zero noise: the torch seed no longer changes
    the chunk, where lerobot's random draw does; any other value is refused by name."""
    from conftest import make_obs

    from wizard_core.evaluate.protocol import EvalConfig
    from wizard_core.sim.rollout import ChunkPolicy

    obs = {k: (v[None] if torch.is_tensor(v) else v) for k, v in make_obs(small_cfg, seed=4).items()}

    def first_chunk(sample: str, seed: int) -> np.ndarray:
        pol = ChunkPolicy(tiny_backbone, sample=sample)
        torch.manual_seed(seed)
        return np.stack([pol.act(obs if i == 0 else None) for i in range(pol.k)])

    zero = [first_chunk("zero", s) for s in (0, 1)]
    rand = [first_chunk("random", s) for s in (0, 1)]
    assert np.array_equal(zero[0], zero[1]) and np.isfinite(zero[0]).all()
    assert not np.allclose(rand[0], rand[1]) and not np.allclose(zero[0], rand[0])
    with pytest.raises(ValueError, match="sample"):
        ChunkPolicy(tiny_backbone, sample="mean")
    with pytest.raises(ValueError, match="evaluate.sample"):
        EvalConfig(sample="mean")


def test_the_policy_sees_in_evaluation_what_the_demos_recorded(tmp_path):
    """One pixel convention: for the same simulator states, the frames and state the demos
    recorder keeps are bit-identical to the evaluation observation (same render, same 180-degree
    turn, same 8-D state). Training reads them back through AV1 video: that difference is bounded."""
    from wizard_core.data.demos import DemoSet
    from wizard_core.data.write import DemoWriter
    from wizard_core.sim.demos import _Recorder
    from wizard_core.sim.env import LiberoSim, to_policy_observation

    # a scene of its own, as each stage process renders one at a time (this module's shared scene
    # has seen other scenes' GL contexts come and go, after which its first render differs)
    goal_sim = LiberoSim(next(t for t in suite_tasks("libero_goal") if t.language == "turn on the stove"),
                         SimConfig(image_size=64))
    rec = _Recorder(goal_sim)
    raw = goal_sim.reset(seed=3)
    evals = []
    for i in range(12):
        rec(raw)
        evals.append(to_policy_observation(raw, goal_sim.render(), goal_sim.task.language))
        raw = goal_sim.step(np.array([0.3 * np.sin(i), 0.2, -0.1, 0, 0, 0, -1.0])).obs
    for k, obs in enumerate(evals):
        for key, frames in (("image", rec.images), ("image2", rec.wrist)):
            seen = (obs[f"observation.images.{key}"][0].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
            assert np.array_equal(seen, frames[k]), (key, k)
        assert torch.equal(obs["observation.state"][0], torch.from_numpy(rec.states[k])), k
    with DemoWriter(tmp_path / "d", "libero_goal", fps=20, image_size=64) as w:
        w.add_episode({"image": np.stack(rec.images), "image2": np.stack(rec.wrist)}, np.stack(rec.states),
                      np.zeros((12, 7), np.float32), goal_sim.task.language, goal_sim.task.task_id)
    ds = DemoSet(tmp_path / "d")
    e = ds.episodes[0]
    got = ds.frames(e, list(range(e.length)), ["image", "image2"])
    for key, frames in (("image", rec.images), ("image2", rec.wrist)):
        decoded = got[key] * 255  # (N, 3, H, W) or (N, H, W, 3) float in [0, 1]
        if decoded.shape[1] == 3:
            decoded = decoded.transpose(0, 2, 3, 1)
        err = np.abs(decoded - np.stack(frames).astype(np.float64))
        assert err.mean() < 4.0, (key, err.mean())  # AV1 at the writer's quality, 64 px LIBERO frames
    np.testing.assert_array_equal(ds.actions_states(e)[1], np.stack(rec.states))  # states are not compressed
    goal_sim.close()
