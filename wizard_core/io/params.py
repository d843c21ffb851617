"""Loading the typed sections of params.yaml used across stages."""

from __future__ import annotations

from pathlib import Path

from wizard_core.io.config import load_params, load_section


def backbone_config(params: str | Path | dict = "params.yaml"):
    from wizard_core.backbone.config import BackboneConfig

    return load_section(BackboneConfig, "backbone", params)


def lora_settings(params: str | Path | dict = "params.yaml"):
    from wizard_core.lora.adapters import LoraSettings

    return load_section(LoraSettings, "lora", params)


def sim_config(params: str | Path | dict = "params.yaml"):
    from wizard_core.sim.config import SimConfig

    return load_section(SimConfig, "sim", params)


__all__ = ["backbone_config", "load_params", "load_section", "lora_settings", "sim_config"]
