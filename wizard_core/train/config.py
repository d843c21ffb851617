"""Settings of the one training loop (pretrain, experts, snapshots, MT-VLA, meta-network)."""

from __future__ import annotations

from dataclasses import dataclass

OPTIMIZERS = ("auto", "adamw", "adamw8bit")
PRECISIONS = ("auto", "no", "bf16")


@dataclass
class TrainConfig:
    """Optimiser, schedule and bookkeeping.

    Schedule: linear warm-up over `warmup_steps` to `lr`, then cosine decay to `min_lr` at
    `steps`. The defaults, torch AdamW in fp32, mean the same run on every machine (the DVC run
    cache is shared between CPU and GPU machines); the paper profile asks for `adamw8bit` and
    `bf16` explicitly. `auto` (8-bit AdamW and bf16 autocast when CUDA and bitsandbytes are
    present, else AdamW in fp32) depends on the machine, so a cached result made with it may
    have been made differently.
    `batch_size` is the global batch (split across processes), per optimiser micro-step.
    """

    steps: int = 1000
    batch_size: int = 8
    grad_accum: int = 1
    lr: float = 1e-4
    min_lr: float = 0.0
    warmup_steps: int = 0
    weight_decay: float = 0.0
    beta1: float = 0.9
    beta2: float = 0.999
    grad_clip: float = 1.0
    optimizer: str = "adamw"
    precision: str = "no"
    checkpoint_every: int = 500  # 0: only at the end
    log_every: int = 10
    seed: int = 0
    num_threads: int = 0  # torch threads per process; 0 leaves torch's default

    def __post_init__(self):
        if self.steps <= 0:
            raise ValueError(f"train.steps must be positive, got {self.steps}")
        if self.batch_size <= 0 or self.grad_accum <= 0:
            raise ValueError(f"train.batch_size / grad_accum must be positive, got {self.batch_size}, {self.grad_accum}")
        if self.lr <= 0 or self.min_lr < 0 or self.min_lr > self.lr:
            raise ValueError(f"need 0 <= train.min_lr <= train.lr and lr > 0, got lr={self.lr}, min_lr={self.min_lr}")
        if not 0 <= self.warmup_steps <= self.steps:
            raise ValueError(f"train.warmup_steps must be in [0, steps], got {self.warmup_steps}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"train.optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"train.precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.grad_clip < 0:
            raise ValueError(f"train.grad_clip must be >= 0, got {self.grad_clip}")
