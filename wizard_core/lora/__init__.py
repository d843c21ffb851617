"""LoRA on the frozen policy with PEFT: attach, save/load in PEFT's own format, merge."""

from wizard_core.lora.adapters import (
    AdapterKeyError,
    LoraConfigError,
    LoraSettings,
    attach_lora,
    linear_module_names,
    load_adapter,
    load_merged,
    lora_config,
    lora_state_dict,
    name_patterns,
    resolve_targets,
    save_adapter,
)

__all__ = [
    "AdapterKeyError",
    "LoraConfigError", "LoraSettings", "attach_lora", "linear_module_names", "load_adapter",
    "load_merged", "lora_config", "lora_state_dict", "name_patterns", "resolve_targets", "save_adapter",
]
