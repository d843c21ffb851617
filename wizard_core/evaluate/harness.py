"""Does the evaluation loop close? The scripted expert as a policy, through the evaluate path.

A loop that always reports 0% cannot tell a broken harness from a weak policy. Here the scripted
expert (which solves most tasks from official init states, `wizard demos check`) drives the
same scene, official init state, seeded settle steps, step limit and action path as every
evaluated method (`evaluate.run.episode_sim` + `rollout`). If it succeeds where its own check
does, the harness can report success.

`ScriptedPolicy` turns the expert's controller inside out: the expert runs in a worker thread
against a proxy of the live sim, whose `step` hands the action to the evaluation loop and waits
for the loop to step the real sim. The two threads alternate strictly, so the simulator is only
ever touched by one of them at a time. The expert reads privileged state, never pixels, so the
policy asks for no observation (`needs_observation` is False): nothing is rendered.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import asdict
from pathlib import Path

import numpy as np

from wizard_core.evaluate.protocol import EvalConfig
from wizard_core.io.atomic import atomic_write_text


class _Stop(BaseException):
    """Ends the expert's thread (not an Exception: the expert's own handlers must not catch it)."""


class _SteppedSim:
    """The live sim as the expert sees it: `reset` returns the current observation (the
    evaluation loop has reset already), `step` goes through the policy's hand-off."""

    def __init__(self, sim, owner: ScriptedPolicy):
        self._sim, self._owner = sim, owner

    def __getattr__(self, name):
        return getattr(self._sim, name)

    def reset(self, init_state=None, seed=None) -> dict:
        return self._owner._start_obs

    def step(self, action):
        self._owner._actions.put(np.asarray(action, dtype=np.float64))
        res = self._owner._results.get()
        if res is None:
            raise _Stop
        return res


class ScriptedPolicy:
    """The scripted expert behind the `Policy` protocol of `sim/rollout.py`."""

    def __init__(self, sim, max_steps: int = 600):
        self.sim, self.max_steps = sim, max_steps
        self._thread: threading.Thread | None = None
        self.trace = None  # the expert's Trace once its plan has ended
        self.error: Exception | None = None  # what the expert raised, if it crashed
        self._last = np.zeros(7)
        self._start_obs: dict = {}
        self._pending = False  # an action handed out whose step result the expert still awaits

    def reset(self) -> None:
        from wizard_core.sim.scripted import ScriptedExpert

        self.close()
        self._actions: queue.Queue = queue.Queue(maxsize=1)
        self._results: queue.Queue = queue.Queue(maxsize=1)
        self.trace, self.error, self._pending = None, None, False
        self._last = np.zeros(7)
        self._last[6] = -1.0  # LIBERO's open gripper
        expert = ScriptedExpert(_SteppedSim(self.sim, self), max_steps=self.max_steps, stop_on_success=True)

        def work():
            try:
                self.trace = expert.run()
            except _Stop:
                return
            except Exception as e:  # handed to the loop, which records the episode as an error
                self.error = e
            self._actions.put(None)  # the plan ended: the loop holds still from here

        self._thread = threading.Thread(target=work, name="scripted-policy", daemon=True)
        self._thread.start()

    def needs_observation(self) -> bool:
        return False

    def act(self, obs) -> np.ndarray:
        if self._pending:
            raise RuntimeError("ScriptedPolicy.act called twice without a sim step in between")
        a = self._next_of(self._thread) if self._thread is not None else None
        if a is None:  # the expert finished (or never started): hold the gripper as it is
            self._thread = None
            if self.error is not None:
                raise RuntimeError(f"scripted expert crashed: {type(self.error).__name__}: {self.error}") from self.error
            return np.concatenate([np.zeros(6), self._last[6:]])
        self._last = a
        self._pending = True
        return a

    def _next_of(self, thread: threading.Thread):
        """The expert's next action, or None once its plan has ended (or its thread died)."""
        while True:
            try:
                return self._actions.get(timeout=1.0)
            except queue.Empty:
                if not thread.is_alive():
                    return None

    def stepped(self, result) -> None:
        """The evaluation loop stepped the sim with the last action: hand the result back."""
        if self._pending:
            self._pending = False
            self._results.put(result)

    def close(self) -> None:
        """End the expert's thread (it waits on a step result) without touching the sim."""
        t, self._thread = self._thread, None
        if t is not None and t.is_alive():
            if not self._pending:  # it may be planning its next action: take it, then stop it
                self._next_of(t)
            self._pending = False
            self._results.put(None)
            t.join(timeout=30)


class _HandBack:
    """The sim as the evaluation loop drives it: the reset's observation and each step's result
    reach the ScriptedPolicy's expert thread."""

    def __init__(self, sim, policy: ScriptedPolicy):
        self._sim, self._policy = sim, policy

    def __getattr__(self, name):
        return getattr(self._sim, name)

    def reset(self, init_state=None, seed=None) -> dict:
        obs = self._sim.reset(init_state=init_state, seed=seed)
        self._policy._start_obs = obs
        return obs

    def step(self, action):
        res = self._sim.step(action)
        self._policy.stepped(res)
        return res


def scripted_episode(task_id: str, init_idx: int, cfg: EvalConfig, sim_d: dict | None = None) -> dict:
    """One evaluation episode of the scripted expert: the evaluate stage's scene, init state,
    seed and step limit (`rollout`), the expert in place of a VLA."""
    from wizard_core.evaluate.stage import episode_sim, rollout

    task, sim = episode_sim(task_id, cfg, sim_d or {})
    pol = ScriptedPolicy(sim)
    try:
        res = rollout(_HandBack(sim, pol), pol, task, init_idx, cfg)
    finally:
        pol.close()
    tr = pol.trace
    return {"task": task_id, "init_state": init_idx, "success": res.success, "steps": res.steps,
            "failure": "" if res.success else res.reason,
            "expert": None if tr is None else tr.reason}


def check_harness(task_ids: list[str], init_states: int, cfg: EvalConfig, sim_d: dict | None = None,
                  progress: bool = True) -> dict:
    """The scripted expert through the evaluation loop on `init_states` official states of each task."""
    from wizard_core.evaluate.stage import _close_scenes

    rows = []
    for t in task_ids:
        for k in range(init_states):
            r = scripted_episode(t, k, cfg, sim_d)
            rows.append(r)
            if progress:
                print(f"harness {t} #{k:02d}: {'success' if r['success'] else 'fail'} ({r['steps']} steps) "
                      f"{r['failure'][:60]}", flush=True)
    _close_scenes()  # episode_sim keeps one scene, dropping the previous task's
    by_task = {t: sum(r["success"] for r in rows if r["task"] == t) / init_states for t in task_ids}
    return {"evaluate": asdict(cfg), "init_states": init_states, "rows": rows, "success": by_task,
            "avg": sum(by_task.values()) / len(by_task) if by_task else None}


def write_harness_report(res: dict, out: Path) -> None:
    """out/harness.json and out/harness.md."""
    import json

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "harness.json", json.dumps(res, indent=1))
    md = ["# The scripted expert through the evaluation loop", "",
          f"Official init states 0..{res['init_states'] - 1} of each task; the evaluate stage's scene, "
          "settle steps, seeds, step limits and action path; the expert in place of a VLA.", "",
          "| task | success | episodes (steps; failure) |", "|---|---|---|"]
    for t, v in res["success"].items():
        eps = "; ".join(f"#{r['init_state']}: {r['steps']}" + (f" {r['failure']}" if r["failure"] else "")
                        for r in res["rows"] if r["task"] == t)
        md.append(f"| {t} | {100 * v:.0f}% | {eps} |")
    md += ["", f"Average: {100 * res['avg']:.0f}%" if res["avg"] is not None else "", ""]
    atomic_write_text(out / "harness.md", "\n".join(md))


def memorise(task_id: str, backbone_dir: Path, out: Path, params: Path, steps: int = 1500, seeds: int = 5,
             demo_seed: int = 0, max_steps: int | None = None, demos: int = 1, action_noise: float | None = None,
             sample: str | None = None, progress: bool = True) -> dict:
    """Can the action path reproduce its demonstrations? Record the scripted expert from one
    fresh layout (the demos stage's recorder and settings), train a LoRA expert on those `demos`
    episodes alone (the experts' recipe, `steps` steps), then roll it out in closed loop from the
    same layout with `seeds` flow-matching noise seeds. A policy that memorised its demos and
    still fails points at the action path or the harness, not at generalisation.

    The first demo is noise-free. The scripted expert is deterministic, so without action noise
    the other demos are copies of it; with `action_noise` (default: `demos.action_noise` of the
    params) they are DART demos from the same layout (`wizard_core.sim.scripted`), which show
    the corrections a closed-loop policy needs. Two checks tell the harness from the
    policy: `replay_success`, the demo's own actions replayed open loop from the layout (the
    harness and the action path reproduce the demo), and `teacher_forced_error`, the mean
    absolute error of the policy's first `replan_every` actions against the demo's every 10 steps
    along the demo, from the recorded (AV1-decoded) frames and from the live render of the same
    states (the pixels the policy gets in the loop). `sample`: how each chunk's flow starts
    (`wizard_core.sim.rollout.SAMPLES`; default the evaluate section's). With "zero" the rollout
    is deterministic, so one is run instead of `seeds`. Writes out/memorise.json.
    """
    import json
    import time
    from dataclasses import replace

    import torch

    from wizard_core.backbone import load_backbone
    from wizard_core.data.demos import DemoSet
    from wizard_core.data.write import DemoWriter
    from wizard_core.experts import PolicyTrainConfig, train_lora
    from wizard_core.io.config import load_params, load_section
    from wizard_core.libero.tasks import parse_task_id
    from wizard_core.lora import load_merged
    from wizard_core.params import lora_settings, sim_config
    from wizard_core.sim.demos import DemosConfig, record_task
    from wizard_core.sim.env import LiberoSim
    from wizard_core.sim.rollout import MAX_STEPS, SAMPLES, ChunkPolicy, ReplayPolicy, run_episode

    t0 = time.perf_counter()
    p = load_params(params)
    cfg = load_section(EvalConfig, "evaluate", p)
    sample = cfg.sample if sample is None else sample
    if sample not in SAMPLES:
        raise ValueError(f"memorise: sample must be one of {list(SAMPLES)}, got {sample!r}")
    seeds = 1 if sample == "zero" else seeds
    task = parse_task_id(task_id)
    dcfg = replace(load_section(DemosConfig, "demos", p), episodes_per_task=1, heldout=0, evidence=0,
                   seed=demo_seed, workers=1)
    noise = dcfg.action_noise if action_noise is None else action_noise
    rec = record_task(task, replace(dcfg, action_noise=0.0), sim_config(p))
    if not rec["episodes"]:
        raise RuntimeError(f"memorise: the scripted expert recorded no demo of {task_id}: {rec['report']}")
    ep = rec["episodes"][0]
    eps = [ep]
    if demos > 1:
        more = record_task(task, replace(dcfg, episodes_per_task=demos - 1, action_noise=noise, seed=demo_seed + 1),
                           sim_config(p), layout_seed=ep["seed"])
        eps += more["episodes"]
    demos_dir = out / "demo"
    with DemoWriter(demos_dir, task.suite, fps=dcfg.fps, image_size=dcfg.image_size) as w:
        for e in eps:
            w.add_episode({"image": e["image"], "image2": e["image2"]}, e["state"], e["action"], task.language,
                          task_id, seed=e["seed"])
    bb = load_backbone(backbone_dir)
    ecfg = load_section(PolicyTrainConfig, "experts", p)
    ecfg = replace(ecfg, epochs=None, min_steps=0,
                   train=replace(ecfg.train, steps=steps, checkpoint_every=0, warmup_steps=min(ecfg.train.warmup_steps, steps)))
    _, res = train_lora(bb, lora_settings(p), [(DemoSet(demos_dir), list(range(len(eps))))], ecfg, out / "expert",
                        f"memorise[{task_id}]",
                        progress)
    policy = load_merged(bb.policy, out / "expert" / "adapter")
    sim_cfg = replace(sim_config(p), image_size=dcfg.image_size, init_noise=dcfg.init_noise)
    horizon = max_steps or MAX_STEPS[task.suite]
    rows = []
    with LiberoSim(task, sim_cfg) as sim:
        replay = run_episode(sim, ReplayPolicy(ep["action"]), max_steps=len(ep["action"]) + 5, seed=ep["seed"])
        forced = _teacher_forced(sim, bb, policy, DemoSet(demos_dir), ep, task, cfg.replan_every)
        for k in range(seeds):
            torch.manual_seed(k)
            r = run_episode(sim, ChunkPolicy(bb, policy, replan_every=cfg.replan_every, sample=sample), max_steps=horizon,
                            seed=ep["seed"])
            rows.append({"noise_seed": k, "success": r.success, "steps": r.steps, "failure": "" if r.success else r.reason})
            if progress:
                print(f"memorise {task_id} noise seed {k}: {'success' if r.success else 'fail'} ({r.steps} steps)", flush=True)
    info = {"task": task_id, "layout_seed": ep["seed"], "demo_steps": len(ep["action"]), "demos": len(eps),
            "demo_lengths": [len(e["action"]) for e in eps], "action_noise": noise,
            "sample": sample, "replay_success": replay.success, "teacher_forced_error": forced,
            "mean_abs_demo_action": float(np.abs(ep["action"]).mean()), "train_steps": res.steps,
            "final_loss": res.final_loss, "successes": sum(r["success"] for r in rows), "seeds": seeds, "rows": rows,
            "seconds": time.perf_counter() - t0, "backbone": str(backbone_dir)}
    atomic_write_text(out / "memorise.json", json.dumps(info, indent=1))
    return info


def _teacher_forced(sim, bb, policy, ds, ep, task, k: int, every: int = 10) -> dict:
    """The policy's first k actions against the demo's, along the demo (see `memorise`)."""
    import torch

    from wizard_core.sim.env import to_policy_observation

    pre, post = bb.make_processors()
    e = ds.episodes[0]
    actions, states = ds.actions_states(e)
    frames = ds.frames(e, list(range(e.length)), ["image", "image2"])

    def err(obs, t):
        torch.manual_seed(0)
        with torch.no_grad():
            c = policy.predict_action_chunk(pre(obs))[:, :k]
        got = np.stack([post(c[:, i])[0].numpy() for i in range(c.shape[1])])
        n = min(len(got), len(actions) - t)  # a chunk shorter than k, the demo's last steps
        return float(np.abs(got[:n] - actions[t:t + n]).mean())

    raw = sim.reset(seed=ep["seed"])
    live, recorded = [], []
    for t in range(len(actions)):
        if t % every == 0:
            obs = to_policy_observation(raw, sim.render(), task.language)
            live.append(err(obs, t))
            rec = dict(obs)
            for key, cam in (("observation.images.image", "image"), ("observation.images.image2", "image2")):
                x = torch.as_tensor(np.asarray(frames[cam][t]), dtype=torch.float32)
                rec[key] = (x.permute(2, 0, 1) if x.shape[-1] == 3 else x)[None]
            rec["observation.state"] = torch.as_tensor(states[t])[None]
            recorded.append(err(rec, t))
        raw = sim.step(actions[t]).obs
    return {"recorded_frames": float(np.mean(recorded)), "live_frames": float(np.mean(live)), "points": len(live)}
