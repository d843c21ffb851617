"""The LIBERO evaluation protocol (DESIGN §3, openpi's LIBERO example) and LIBERO-10 sub-goals."""

from __future__ import annotations

from dataclasses import dataclass

from wizard_core.sim.rollout import MAX_STEPS, SAMPLES

METHODS = ("base", "expert", "mean-adapter", "nearest-neighbour", "mt-vla", "wizard")
SETTLE_STEPS = 10
EPISODE_FIELDS = ("replan_every", "seed", "image_size", "max_steps", "sample")  # what an episode depends on


@dataclass
class EvalConfig:
    """The `evaluate` section of params.yaml."""

    init_states: int = 5  # official init states per task (the paper: all 50)
    replan_every: int = 5  # execute this many actions of each predicted chunk
    methods: list[str] | None = None  # default: all of METHODS
    workers: int = 2
    seed: int = 0
    videos_per_method: int = 1  # rollouts saved as mp4 + MCAP per method
    image_size: int = 64  # rendered size, resized to the policy's input (like the demos)
    ladder_train_tasks: int = 6  # training tasks in the oracle ladder's reconstruction rows
    max_error_fraction: float = 0.1  # the stage fails when more episodes than this crashed
    max_steps: int | None = None  # steps per episode; None: the suite's official horizon (MAX_STEPS)
    sample: str = "random"  # each chunk's flow-matching start: random N(0, I) (lerobot's) | zero (deterministic)

    def __post_init__(self):
        if not 1 <= self.init_states <= 50:
            raise ValueError(f"evaluate.init_states must be in [1, 50], got {self.init_states}")
        bad = [m for m in self.methods or [] if m not in METHODS]
        if bad:
            raise ValueError(f"evaluate.methods: unknown {bad}; known {list(METHODS)}")
        if self.ladder_train_tasks < 0:
            raise ValueError(f"evaluate.ladder_train_tasks must be >= 0, got {self.ladder_train_tasks}")
        if not 0.0 <= self.max_error_fraction <= 1.0:
            raise ValueError(f"evaluate.max_error_fraction must be in [0, 1], got {self.max_error_fraction}")
        if self.replan_every <= 0:
            raise ValueError(f"evaluate.replan_every must be positive, got {self.replan_every}")
        if self.max_steps is not None and self.max_steps <= 0:
            raise ValueError(f"evaluate.max_steps must be positive or null (the suite's horizon), got {self.max_steps}")
        if self.sample not in SAMPLES:
            raise ValueError(f"evaluate.sample must be one of {list(SAMPLES)}, got {self.sample!r}")


def max_steps(suite: str, cfg: EvalConfig | None = None) -> int:
    """Steps per episode: `evaluate.max_steps` when set, else the suite's official horizon."""
    return cfg.max_steps if cfg is not None and cfg.max_steps is not None else MAX_STEPS[suite]


def subgoals(goal: list[list[str]]) -> list[list[str]]:
    """A LIBERO goal's conjuncts, each evaluated separately (LIBERO-10's A/B columns)."""
    return [list(g) for g in goal]


def check_predicate(env, pred: list[str]) -> bool:
    """Evaluate one BDDL goal predicate in a LIBERO env, as its _check_success does."""
    return bool(env._eval_predicate(pred))
