"""The shared training loop (Accelerate), its config and checkpoints."""

from wizard_core.train.config import TrainConfig
from wizard_core.train.loop import TrainingError, TrainResult, load_optimizer_state, lr_lambda, train

__all__ = ["TrainConfig", "TrainResult", "TrainingError", "load_optimizer_state", "lr_lambda", "train"]
