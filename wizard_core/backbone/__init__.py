"""The frozen pi0.5 backbone: tiny offline build or a local lerobot checkpoint."""

from wizard_core.backbone.build import (
    ACTION_DIM,
    ACTION_KEY,
    IMAGE_KEYS,
    STATE_DIM,
    STATE_KEY,
    Backbone,
    BackboneError,
    build_backbone,
    load_backbone,
    policy_config,
    tiny_pi05_patch,
)
from wizard_core.backbone.config import BackboneConfig, TinySpec

__all__ = [
    "ACTION_DIM", "ACTION_KEY", "IMAGE_KEYS", "STATE_DIM", "STATE_KEY", "Backbone", "BackboneConfig",
    "BackboneError", "TinySpec", "build_backbone", "load_backbone", "policy_config", "tiny_pi05_patch",
]
