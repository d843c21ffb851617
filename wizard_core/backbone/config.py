"""Config of the frozen pi0.5 backbone: which one (tiny offline build or a local checkpoint)
and the sizes of the tiny one. Read from the `backbone` section of params.yaml."""

from __future__ import annotations

from dataclasses import dataclass, field

BACKBONE_KINDS = ("tiny", "pretrained")
# lerobot's pi0.5 attention reshapes with a literal 8 heads (modeling_pi05.compute_layer_complete).
PI05_NUM_HEADS = 8


@dataclass
class TinySpec:
    """Sizes of the tiny pi0.5: same module tree as the real one, small widths.

    VLM (PaliGemma's Gemma) and action expert must share depth, head count (8) and head_dim,
    because lerobot runs their attention jointly layer by layer.
    """

    # Gemma language model of the VLM (real: 2048 wide, 18 deep, MLP 16384)
    vlm_width: int = 128
    vlm_mlp_dim: int = 256
    # action expert Gemma (real: 1024 wide, MLP 4096)
    expert_width: int = 64
    expert_mlp_dim: int = 128
    # shared by both
    depth: int = 3
    head_dim: int = 16
    num_kv_heads: int = 1
    # SigLIP vision tower (real: so400m, 1152 wide, 27 deep, patch 14)
    vision_width: int = 64
    vision_depth: int = 2
    vision_heads: int = 4
    vision_mlp_dim: int = 128
    patch_size: int = 8

    def __post_init__(self):
        for name in ("vlm_width", "vlm_mlp_dim", "expert_width", "expert_mlp_dim", "depth",
                     "head_dim", "num_kv_heads", "vision_width", "vision_depth", "vision_heads",
                     "vision_mlp_dim", "patch_size"):
            v = getattr(self, name)
            if v <= 0:
                raise ValueError(f"tiny.{name} must be positive, got {v}")
        if PI05_NUM_HEADS % self.num_kv_heads:
            raise ValueError(f"tiny.num_kv_heads ({self.num_kv_heads}) must divide {PI05_NUM_HEADS}")
        if self.vision_width % self.vision_heads:
            raise ValueError(
                f"tiny.vision_width ({self.vision_width}) must be divisible by "
                f"tiny.vision_heads ({self.vision_heads})"
            )


def real_widths(depth: int = 18, vision_depth: int = 27) -> TinySpec:
    """pi0.5's own sizes (lerobot's gemma_2b VLM, gemma_300m action expert, SigLIP so400m at
    patch 14), at the given depths: the real widths of every layer, fewer layers."""
    return TinySpec(vlm_width=2048, vlm_mlp_dim=16384, expert_width=1024, expert_mlp_dim=4096, depth=depth,
                    head_dim=256, num_kv_heads=1, vision_width=1152, vision_depth=vision_depth, vision_heads=16,
                    vision_mlp_dim=4304, patch_size=14)


@dataclass
class BackboneConfig:
    """Which backbone, and the policy-level settings shared by every stage that runs it."""

    # "tiny": random init, built offline; "pretrained": a local lerobot checkpoint directory
    kind: str = "tiny"
    checkpoint: str | None = None
    # policy I/O
    image_size: int = 64
    chunk_size: int = 10
    n_action_steps: int = 5
    tokenizer_max_length: int = 48
    num_inference_steps: int = 10
    dtype: str = "float32"
    seed: int = 0
    tiny: TinySpec = field(default_factory=TinySpec)

    def __post_init__(self):
        if self.kind not in BACKBONE_KINDS:
            raise ValueError(f"backbone.kind must be one of {BACKBONE_KINDS}, got {self.kind!r}")
        if self.kind == "pretrained" and not self.checkpoint:
            raise ValueError("backbone.checkpoint is required when backbone.kind is 'pretrained'")
        if self.n_action_steps > self.chunk_size:
            raise ValueError(
                f"backbone.n_action_steps ({self.n_action_steps}) exceeds chunk_size ({self.chunk_size})"
            )
        if self.dtype not in ("float32", "bfloat16"):
            raise ValueError(f"backbone.dtype must be float32 or bfloat16, got {self.dtype!r}")
        if self.kind == "tiny" and self.image_size % self.tiny.patch_size:
            raise ValueError(
                f"backbone.image_size ({self.image_size}) must be a multiple of "
                f"tiny.patch_size ({self.tiny.patch_size})"
            )
