"""The policies the meta-network learns from: the pretrained base VLA, per-task LoRA experts
(phase 1) and their variance snapshots (phase 2), paper App. E.

train     pretraining, LoRA experts and snapshots on the shared training loop
offline   offline action error on held-out demo episodes (experts, evaluate, ladder)
stage     the experts / snapshots stages: every task of a suite in worker processes
"""

from wizard_core.experts.offline import offline_action_error
from wizard_core.experts.train import (
    PolicyTrainConfig,
    SnapshotConfig,
    pretrain,
    run_pretrain,
    train_expert,
    train_lora,
    train_snapshots,
    training_sets,
)

__all__ = ["PolicyTrainConfig", "SnapshotConfig", "offline_action_error", "pretrain", "run_pretrain", "train_expert",
           "train_lora", "train_snapshots", "training_sets"]
