"""Shared fixtures: a small tiny-pi0.5 backbone (built once per session) and offline env vars."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

import pytest
import torch

PROMPTS = ["put the bowl on the stove", "open the middle drawer of the cabinet",
           "turn on the stove", "put the cream cheese in the bowl"]


def small_config(**kw):
    from wizard_core.backbone import BackboneConfig, TinySpec

    spec = TinySpec(vlm_width=64, vlm_mlp_dim=128, expert_width=32, expert_mlp_dim=64, depth=2,
                    head_dim=8, vision_width=32, vision_depth=1, vision_heads=2, vision_mlp_dim=64,
                    patch_size=8)
    return BackboneConfig(image_size=32, chunk_size=4, n_action_steps=2, tokenizer_max_length=40,
                          num_inference_steps=3, tiny=spec, **kw)


@pytest.fixture(scope="session")
def small_cfg():
    return small_config()


@pytest.fixture(scope="session")
def tiny_backbone(small_cfg):
    from wizard_core.backbone import build_backbone

    return build_backbone(small_cfg, prompts=PROMPTS)


def make_obs(cfg, seed: int = 0, task: str = PROMPTS[0]) -> dict:
    g = torch.Generator().manual_seed(seed)
    s = cfg.image_size
    return {
        "observation.images.image": torch.rand(3, s, s, generator=g),
        "observation.images.image2": torch.rand(3, s, s, generator=g),
        "observation.state": torch.rand(8, generator=g) * 2 - 1,
        "task": task,
    }


def chunk(policy, pre, obs, seed: int = 123) -> torch.Tensor:
    """predict_action_chunk with a fixed noise seed (flow matching samples noise)."""
    torch.manual_seed(seed)
    with torch.no_grad():
        return policy.predict_action_chunk(pre(dict(obs)))
