"""Closed-loop rollouts: a policy acting in a `LiberoSim` until success or the step limit.

The loop renders only on the steps where the policy reads an observation (once per executed
action chunk), so a policy that replans every k steps costs one frame per k physics steps.
A simulator or policy exception ends the episode as a failure with its reason.
"""

from __future__ import annotations

import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from wizard_core.sim.env import LiberoSim, to_policy_observation

# Max steps per suite (DESIGN §3; openpi's LIBERO example).
MAX_STEPS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520,
             "libero_90": 400}
SAMPLES = ("random", "zero")  # each action chunk's flow-matching start (`ChunkPolicy`)


class Policy(Protocol):
    def reset(self) -> None: ...
    def needs_observation(self) -> bool: ...
    def act(self, obs: dict | None) -> np.ndarray: ...


@dataclass
class EpisodeResult:
    success: bool
    steps: int
    reason: str  # "success" | "max_steps" | "error: ..."
    frames_rendered: int = 0
    seconds: float = 0.0
    actions: list = field(default_factory=list)


def run_episode(
    sim: LiberoSim,
    policy: Policy,
    max_steps: int | None = None,
    init_state: np.ndarray | None = None,
    seed: int | None = None,
    on_step: Callable[[int, dict | None, np.ndarray, bool], None] | None = None,
) -> EpisodeResult:
    """Reset `sim` (to `init_state` if given), then act until success or `max_steps`."""
    max_steps = max_steps or MAX_STEPS.get(sim.task.suite, 500)
    t0 = time.perf_counter()
    rendered, steps = 0, 0
    actions = []
    try:
        raw = sim.reset(init_state=init_state, seed=seed)
        policy.reset()
        for steps in range(1, max_steps + 1):
            obs = None
            if policy.needs_observation():
                obs = to_policy_observation(raw, sim.render(), sim.task.language)
                rendered += 1
            action = np.asarray(policy.act(obs), dtype=np.float64).reshape(-1)
            res = sim.step(action)
            actions.append(action)
            raw = res.obs
            if on_step is not None:
                on_step(steps, obs, action, res.success)
            if res.success:
                return EpisodeResult(True, steps, "success", rendered, time.perf_counter() - t0, actions)
        return EpisodeResult(False, steps, "max_steps", rendered, time.perf_counter() - t0, actions)
    except Exception as e:  # one bad episode must not crash a stage
        tb = traceback.format_exception_only(type(e), e)[-1].strip()
        return EpisodeResult(False, steps, f"error: {tb}", rendered, time.perf_counter() - t0, actions)


def predict_chunk(policy, batch: dict, sample: str):
    """pi0.5's normalised action chunk (B, H, A) for a processed batch; `sample` (SAMPLES): the
    flow-matching start, lerobot's N(0, I) draw ("random") or zero noise (B, H, max_action_dim)."""
    import torch

    if sample not in SAMPLES:
        raise ValueError(f"sample must be one of {list(SAMPLES)}, got {sample!r}")
    if sample == "random":
        return policy.predict_action_chunk(batch)
    c, state = policy.config, batch["observation.state"]
    return policy.predict_action_chunk(batch, noise=torch.zeros(state.shape[0], c.chunk_size, c.max_action_dim,
                                                                device=state.device))


class ChunkPolicy:
    """A pi0.5 backbone (optionally with merged adapter) behind the `Policy` protocol.

    Predicts an action chunk through lerobot's pre/post-processors when its queue is empty
    and executes the first `replan_every` actions of it (openpi's replanning). `sample`: the
    flow-matching start of each chunk, "random" (lerobot's N(0, I) draw) or "zero" (the same
    observation always gives the same chunk).
    """

    def __init__(self, backbone, policy=None, replan_every: int | None = None, stats=None, sample: str = "random"):
        import torch

        if sample not in SAMPLES:
            raise ValueError(f"ChunkPolicy: sample must be one of {list(SAMPLES)}, got {sample!r}")
        self.torch = torch
        self.sample = sample
        self.backbone = backbone
        self.policy = policy if policy is not None else backbone.policy
        self.policy.eval()
        self.pre, self.post = backbone.make_processors(stats)
        self.k = replan_every or self.policy.config.n_action_steps
        self.queue: deque = deque()

    def reset(self) -> None:
        self.queue.clear()
        if hasattr(self.policy, "reset"):
            self.policy.reset()

    def needs_observation(self) -> bool:
        return not self.queue

    def act(self, obs: dict | None) -> np.ndarray:
        if not self.queue:
            if obs is None:
                raise RuntimeError("ChunkPolicy needs an observation to plan a new chunk")
            with self.torch.no_grad():
                batch = self.pre(obs)
                chunk = predict_chunk(self.policy, batch, self.sample)[:, : self.k]  # (1, k, 7)
                for i in range(chunk.shape[1]):
                    self.queue.append(self.post(chunk[:, i])[0].numpy())
        return self.queue.popleft()


class ReplayPolicy:
    """Replays a fixed action sequence (for tests and demo replay)."""

    def __init__(self, actions, observe_every: int = 0):
        self.actions = [np.asarray(a) for a in actions]
        self.i = 0
        self.every = observe_every

    def reset(self) -> None:
        self.i = 0

    def needs_observation(self) -> bool:
        return bool(self.every) and self.i % self.every == 0

    def act(self, obs):
        a = self.actions[min(self.i, len(self.actions) - 1)]
        self.i += 1
        return a
