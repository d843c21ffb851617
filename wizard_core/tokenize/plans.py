"""Token plans of the backbones we know: the real pi0.5 (shapes from lerobot's PI05 on the
`meta` device, no weights) and the embedded tiny one (sizes from params)."""

from __future__ import annotations

from functools import cache

from wizard_core.tokenize.rulebook import Rulebook, TokenPlan, linear_shapes

BACKBONE_RULEBOOKS = {"pi05": "pi05", "tiny": "tiny"}


@cache
def pi05_shapes() -> dict[str, tuple[int, int]]:
    import torch
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    from wizard_core.backbone import BackboneConfig, policy_config

    config = policy_config(BackboneConfig(), image_size=224)
    config.device = "meta"
    with torch.device("meta"):
        return linear_shapes(PI05Policy(config))


def tiny_shapes(backbone_cfg=None, vocab_size: int | None = None) -> dict[str, tuple[int, int]]:
    import torch
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    from wizard_core.backbone import BackboneConfig, policy_config, tiny_pi05_patch

    cfg = backbone_cfg or BackboneConfig()
    if vocab_size is None:
        from wizard_core.backbone.tokenizer import build_tokenizer
        from wizard_core.libero.tasks import all_prompts

        vocab_size = len(build_tokenizer(all_prompts()))
    config = policy_config(cfg)
    config.device = "meta"
    with torch.device("meta"), tiny_pi05_patch(cfg.tiny, vocab_size):
        return linear_shapes(PI05Policy(config))


def plan_for(backbone: str, rank: int, backbone_cfg=None, rulebook: str | None = None) -> TokenPlan:
    if backbone not in BACKBONE_RULEBOOKS:
        raise ValueError(f"unknown backbone {backbone!r}; known: {sorted(BACKBONE_RULEBOOKS)}")
    shapes = pi05_shapes() if backbone == "pi05" else tiny_shapes(backbone_cfg)
    return TokenPlan.build(Rulebook.load(rulebook or BACKBONE_RULEBOOKS[backbone]), shapes, rank)


def plan_for_model(model, rank: int, rulebook: str | Rulebook, targets: list[str] | str = "all-linear") -> TokenPlan:
    """Plan for an actual (base, un-wrapped) policy module, over the Linear modules that the
    experts' `lora.targets` selects (each pattern must match one)."""
    from wizard_core.lora import resolve_targets

    rb = rulebook if isinstance(rulebook, Rulebook) else Rulebook.load(rulebook)
    shapes = linear_shapes(model)
    return TokenPlan.build(rb, {n: shapes[n] for n in resolve_targets(model, targets)}, rank)
