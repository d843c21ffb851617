"""Attach LoRA adapters to the frozen pi0.5 with `peft`, save/load them, merge them.

Targets are regular expressions matched (fullmatch) against module names; the default
`all-linear` means *every* nn.Linear of the policy, lm_heads and adaRMS projections included,
as the paper trains (PEFT's own "all-linear" would skip the output layer). The resolved set is
handed to PEFT as one anchored regex, so `adapter_config.json` stays short and exact.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from wizard_core.errors import UserError
from wizard_core.io.atomic import atomic_dir

LORA_INITS = ("gaussian", "zeros_b", "default")


class LoraConfigError(UserError, ValueError):
    pass


@dataclass
class LoraSettings:
    """LoRA hyper-parameters (paper App. E: r=16, alpha=16, dropout 0, all linear, Gaussian)."""

    rank: int = 16
    alpha: float = 16.0
    dropout: float = 0.0
    # "all-linear" or a list of regexes over module names, e.g. [".*self_attn\\.q_proj"]
    targets: list[str] | str = "all-linear"
    init: str = "gaussian"

    def __post_init__(self):
        if self.rank <= 0:
            raise ValueError(f"lora.rank must be positive, got {self.rank}")
        if self.alpha <= 0:
            raise ValueError(f"lora.alpha must be positive, got {self.alpha}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"lora.dropout must be in [0, 1), got {self.dropout}")
        if self.init not in LORA_INITS:
            raise ValueError(f"lora.init must be one of {LORA_INITS}, got {self.init!r}")
        if isinstance(self.targets, str) and self.targets != "all-linear":
            self.targets = [self.targets]
        if isinstance(self.targets, list) and not self.targets:
            raise ValueError("lora.targets is empty")


def linear_module_names(model: nn.Module) -> list[str]:
    return [n for n, m in model.named_modules() if isinstance(m, nn.Linear)]


def name_patterns(names: list[str]) -> list[str]:
    """Module names with layer indices generalised: 'a.layers.3.q' -> 'a.layers.N.q'."""
    return sorted({re.sub(r"\.\d+(?=\.|$)", ".N", n) for n in names})


def resolve_targets(model: nn.Module, targets: list[str] | str) -> list[str]:
    """The Linear module names that `targets` selects; each pattern must match something."""
    names = linear_module_names(model)
    if targets == "all-linear":
        return names
    selected: set[str] = set()
    for pat in targets:
        try:
            rx = re.compile(pat)
        except re.error as e:
            raise LoraConfigError(f"lora target {pat!r} is not a valid regex: {e}") from e
        hit = {n for n in names if rx.fullmatch(n)}
        if not hit:
            raise LoraConfigError(
                f"lora target {pat!r} matches no Linear module of the policy "
                f"(e.g. {names[:3]} ... {len(names)} in all)"
            )
        selected |= hit
    return [n for n in names if n in selected]


def _targets_regex(names: list[str]) -> str:
    pats = name_patterns(names)
    return "^(?:" + "|".join(re.escape(p).replace(r"\.N", r"\.\d+") for p in pats) + ")$"


def lora_config(policy: nn.Module, settings: LoraSettings):
    """The PEFT LoraConfig of `settings` for this policy (targets resolved to an exact regex)."""
    from peft import LoraConfig

    names = resolve_targets(policy, settings.targets)
    regex = _targets_regex(names)
    wanted = set(names)
    covered = {n for n in linear_module_names(policy) if re.fullmatch(regex, n)}
    if covered != wanted:  # a generalised index pattern would reach unselected layers
        regex = "^(?:" + "|".join(re.escape(n) for n in names) + ")$"
    init = {"gaussian": "gaussian", "zeros_b": True, "default": True}[settings.init]
    return LoraConfig(
        r=settings.rank,
        lora_alpha=settings.alpha,
        lora_dropout=settings.dropout,
        target_modules=regex,
        init_lora_weights=init,
        bias="none",
    )


def attach_lora(policy: nn.Module, settings: LoraSettings, adapter_name: str = "default"):
    """Freeze `policy` and wrap it in a PEFT model with LoRA on the resolved targets."""
    from peft import get_peft_model

    cfg = lora_config(policy, settings)
    for p in policy.parameters():
        p.requires_grad_(False)
    return get_peft_model(policy, cfg, adapter_name=adapter_name)


def lora_state_dict(peft_model) -> dict[str, torch.Tensor]:
    """The adapter tensors under PEFT's saved key names (no adapter-name infix)."""
    from peft import get_peft_model_state_dict

    return get_peft_model_state_dict(peft_model, save_embedding_layers=False)


def save_adapter(peft_model, path: str | Path) -> Path:
    """PEFT's own format (adapter_config.json + adapter_model.safetensors), written atomically."""
    path = Path(path)
    with atomic_dir(path) as tmp:
        peft_model.save_pretrained(str(tmp), safe_serialization=True, save_embedding_layers=False)
    return path


class AdapterKeyError(LoraConfigError):
    """An adapter file whose tensors are not exactly the ones its config puts on the policy."""


def load_adapter(policy: nn.Module, path: str | Path, is_trainable: bool = False):
    """PEFT's loader, strict: a tensor the adapter's config expects but the file lacks (PEFT
    would leave it at its init, with only a warning), or one the file has but nothing takes,
    is an error naming the keys."""
    from peft import PeftModel
    from safetensors import safe_open

    path = Path(path)
    for f in ("adapter_config.json", "adapter_model.safetensors"):
        if not (path / f).is_file():
            raise FileNotFoundError(f"adapter directory {path} has no {f}")
    with safe_open(str(path / "adapter_model.safetensors"), framework="pt") as f:
        have = set(f.keys())
    model = PeftModel.from_pretrained(policy, str(path), is_trainable=is_trainable)
    want = set(lora_state_dict(model))
    missing, unexpected = sorted(want - have), sorted(have - want)
    if missing or unexpected:
        raise AdapterKeyError(f"adapter {path / 'adapter_model.safetensors'}: {len(missing)} missing key(s) "
                              f"{missing[:3]}, {len(unexpected)} unexpected key(s) {unexpected[:3]}")
    return model


def load_merged(policy: nn.Module, path: str | Path, copy_base: bool = True) -> nn.Module:
    """The policy with the adapter at `path` merged into its weights (no per-step LoRA cost)."""
    base = copy.deepcopy(policy) if copy_base else policy
    return load_adapter(base, path).merge_and_unload()
