"""`wizard check-device`: the paper check on an accelerator, plus the three rates the cost of
`make paper-table` rests on (`docs/benchmarks.md` estimates them from the CPU check).

It runs `paper_check`'s steps on the process's device (`WIZARD_DEVICE`, default the GPU) and
then measures, on the real-size policy:
  - `generate_timing`: one adapter generation at paper size (meta-network forward, rescale,
    detokenize to the 46.1M LoRA parameters), median of `generate_repeats` after a warm-up, next
    to the paper's 0.07 s on an A6000;
  - `rollout`: steps/s of `ChunkPolicy` (the generated adapter loaded) replanning every
    `replan_every` actions, through the simulator where robosuite is installed, else on the same
    observation rebuilt each step (the policy's share alone, named in the report);
  - `expert_throughput`: expert-training samples/s at `batch_size` (bf16 autocast on a GPU, the
    loop's `precision: auto`), from the difference of two runs of 2 and 2 + `throughput_steps`
    steps, so set-up, warm-up and checkpoint writes cancel (each length's fastest of up to
    `TIMING_ATTEMPTS` pairs, retried while noise leaves the longer run no slower; null if it
    always does); halved on out-of-memory, each refused batch size recorded.

Without robosuite (the device machine carries no LIBERO stack: its wheels exceed what a call
may carry) `select_action` acts on a synthetic observation in the evaluation path's layout and
`env_step` is skipped, with the reason in the report's `skipped`.
"""

from __future__ import annotations

import gc
import importlib.util
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from wizard_core.paper_check import TASK, PaperCheckConfig, paper_steps, run_check

MEASURE_NAMES = ("generate_timing", "rollout", "expert_throughput")
PAPER_GENERATE_S = 0.07  # the paper's one generation at r16 on an A6000
TIMING_ATTEMPTS = 3  # pairs of throughput runs at most, while the longer one is not the slower


@dataclass
class DeviceCheckConfig(PaperCheckConfig):
    """The paper check's sizes plus the measurements'. `frames`: per episode of the written
    dataset; its 2 training episodes must hold a training batch's frames."""

    frames: int = 40
    batch_size: int = 32
    throughput_steps: int = 4
    generate_repeats: int = 10
    rollout_actions: int = 50
    replan_every: int = 5

    def __post_init__(self):
        super().__post_init__()
        for name in ("batch_size", "throughput_steps", "generate_repeats", "rollout_actions", "replan_every"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


def sim_available() -> str | None:
    """None when the LIBERO simulator can run here, else why not."""
    for mod in ("robosuite", "mujoco"):
        if importlib.util.find_spec(mod) is None:
            return f"{mod} is not installed"
    return None


def synthetic_observation(image_size: int, seed: int) -> dict:
    """A policy observation in the evaluation path's layout (`to_policy_observation`) from
    seeded random frames and a plausible robot state."""
    from wizard_core.libero.tasks import parse_task_id
    from wizard_core.sim.env import CAMERA_KEYS, to_policy_observation

    rng = np.random.default_rng(seed)
    frames = {c: rng.integers(0, 255, size=(image_size, image_size, 3)).astype(np.uint8) for c in CAMERA_KEYS}
    quat = rng.normal(size=4)
    raw = {"robot0_eef_pos": rng.normal(scale=0.1, size=3), "robot0_eef_quat": quat / np.linalg.norm(quat),
           "robot0_gripper_qpos": np.array([0.02, -0.02])}
    return to_policy_observation(raw, frames, parse_task_id(TASK).language)


def _sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def device_steps(cfg: DeviceCheckConfig, work: Path, state: dict, report: dict) -> list[tuple[str, Callable[[], str]]]:
    """`paper_steps` (select_action on a synthetic observation and no env step where the
    simulator is missing), then `MEASURE_NAMES`."""
    from wizard_core.experts.train import PolicyTrainConfig, train_expert
    from wizard_core.lora import LoraSettings
    from wizard_core.sim.rollout import ChunkPolicy
    from wizard_core.train import TrainConfig

    steps = dict(paper_steps(cfg, work, state, report))
    no_sim = sim_available()
    report["skipped"] = {}
    if no_sim:
        report["skipped"]["env_step"] = f"no LIBERO simulator: {no_sim}"
        del steps["env_step"]

        def select_action():
            pol = ChunkPolicy(state["bb"], state["pm"], replan_every=cfg.replan_every)
            pol.reset()
            action = pol.act(synthetic_observation(cfg.image_size, cfg.seed))
            return f"action {np.round(action, 3).tolist()} (synthetic observation: {no_sim})"

        steps["select_action"] = select_action

    def generate_timing():
        from wizard_core.tokenize import detokenize

        net, target = state["net"].eval(), state["target"]  # on the policy's device (metanet_step)
        z = state["z"][None]  # (1, S, D)

        def once():
            pt, ps = net(z)  # (1, T, r, W), (1, T, 2)
            detokenize(state["plan"], target.decode(pt, ps, z)[0].float().cpu())
            _sync()

        times = []
        with torch.inference_mode():
            once()  # warm-up
            for _ in range(cfg.generate_repeats):
                t0 = time.perf_counter()
                once()
                times.append(time.perf_counter() - t0)
        report["generate_s"] = round(float(np.median(times)), 4)
        report["generate_paper_s"] = PAPER_GENERATE_S
        return f"{report['generate_s']:.4f} s median of {len(times)} on {z.device} (paper, A6000: {PAPER_GENERATE_S} s)"

    def expert_throughput():
        if "pm" in state:  # the generated adapter, loaded in place by peft_load: off the base first
            state.pop("pm").unload()
        lora = LoraSettings(rank=cfg.rank, alpha=float(cfg.rank), targets="all-linear", init="gaussian")
        demos = work / "demos" / "libero_goal"
        refused, bs, best = [], cfg.batch_size, None
        k = cfg.throughput_steps
        while best is None:
            if bs < 1:
                raise RuntimeError(f"expert_throughput: out of memory at every batch size (refused {refused})")
            try:
                best, attempts = {}, 0
                while attempts < TIMING_ATTEMPTS:  # noise can swamp the difference: keep each length's fastest
                    attempts += 1
                    for n in (2, 2 + k):
                        tc = TrainConfig(steps=n, batch_size=bs, warmup_steps=0, log_every=n, seed=cfg.seed,
                                         precision="auto", checkpoint_every=0)
                        info = train_expert(state["bb"], lora, TASK, demos, work / f"throughput-b{bs}-s{n}",
                                            PolicyTrainConfig(train=tc, image_shift=0), progress=False, offline=False,
                                            copy_base=False)
                        best[n] = min(best.get(n, float("inf")), info["seconds"])
                    if best[2 + k] > best[2]:
                        break
            except torch.cuda.OutOfMemoryError:
                refused.append(bs)
                best = None
            if best is None:  # outside the handler, so the failed step's tensors are unreferenced
                gc.collect()
                torch.cuda.empty_cache()
                bs //= 2
        per_step = (best[2 + k] - best[2]) / k
        report["expert_batch_size"], report["expert_oom_batch_sizes"] = bs, refused
        report["expert_timing_attempts"] = attempts
        if per_step <= 0:
            report["expert_step_s"] = report["expert_samples_per_s"] = None
            return (f"not measured: {2 + k} steps took no longer than 2 in each of {attempts} attempts "
                    f"(fastest {best[2 + k]:.3f} s against {best[2]:.3f} s); the machine is too noisy, "
                    "raise throughput_steps")
        report["expert_step_s"] = round(per_step, 4)
        report["expert_samples_per_s"] = round(bs / per_step, 2)
        precision = "bf16 autocast" if torch.cuda.is_available() else "float32"
        return (f"{report['expert_samples_per_s']} samples/s at batch {bs} ({per_step:.3f} s a step, {precision})"
                + (f"; out of memory at batch {refused}" if refused else ""))

    def rollout():
        pol = ChunkPolicy(state["bb"], state["pm"], replan_every=cfg.replan_every)
        pol.reset()
        if no_sim:
            def obs_fn():
                return synthetic_observation(cfg.image_size, cfg.seed)

            def step_fn(action):
                pass

            report["rollout_source"] = f"synthetic observations, no simulator ({no_sim}): the policy's share"
        else:
            from wizard_core.evaluate.protocol import EvalConfig
            from wizard_core.evaluate.stage import _close_scenes, episode_sim
            from wizard_core.libero.tasks import load_init_states
            from wizard_core.sim.env import to_policy_observation

            task, sim = episode_sim(TASK, EvalConfig(image_size=cfg.image_size), {})
            raw = {"obs": sim.reset(init_state=load_init_states(task)[0], seed=cfg.seed)}

            def obs_fn():
                return to_policy_observation(raw["obs"], sim.render(), task.language)

            def step_fn(action):
                raw["obs"] = sim.step(action).obs

            report["rollout_source"] = "LIBERO simulator"
        step_fn(pol.act(obs_fn()))  # warm-up: the first chunk
        pol.reset()
        t0 = time.perf_counter()
        for _ in range(cfg.rollout_actions):
            step_fn(pol.act(obs_fn()))
        _sync()
        dt = time.perf_counter() - t0
        if not no_sim:
            _close_scenes()
        chunks = -(-cfg.rollout_actions // cfg.replan_every)
        report["rollout_steps_per_s"] = round(cfg.rollout_actions / dt, 2)
        report["rollout_chunk_s"] = round(dt / chunks, 4)
        return (f"{report['rollout_steps_per_s']} steps/s over {cfg.rollout_actions} actions, replanning every "
                f"{cfg.replan_every} ({report['rollout_chunk_s']:.3f} s a chunk; {report['rollout_source']})")

    steps.update(zip(MEASURE_NAMES, (generate_timing, rollout, expert_throughput), strict=True))
    return list(steps.items())


def run_device_check(cfg: DeviceCheckConfig, out_json: Path, work: Path | None = None,
                     log: Callable[[str], None] = print) -> dict:
    """Run the check's steps and measurements on this process's device, writing `out_json`
    after each; -> the report."""
    return run_check(cfg, out_json, work, log, steps=device_steps)
