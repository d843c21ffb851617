"""The typed sections of params.yaml that several packages share (backbone, lora, sim, workers), loaded by name."""

from __future__ import annotations

from pathlib import Path

from wizard_core.io.config import load_params, load_section


def backbone_config(params: str | Path | dict = "params.yaml"):
    from wizard_core.backbone.config import BackboneConfig

    return load_section(BackboneConfig, "backbone", params)


def lora_settings(params: str | Path | dict = "params.yaml"):
    from wizard_core.lora.adapters import LoraSettings

    return load_section(LoraSettings, "lora", params)


# keys of SimConfig that each stage sets from its own section, so `sim` must not carry them
STAGE_OWNED_SIM_KEYS = {"image_size": "demos.image_size (recording) and evaluate.image_size (evaluation)",
                        "init_noise": "demos.init_noise (evaluation starts from official init states, without noise)"}


def sim_config(params: str | Path | dict = "params.yaml"):
    """The shared rendering and physics settings; the frame size and start noise come from the
    demos and evaluate sections, and setting them under `sim` is an error, not a silent no-op."""
    from wizard_core.io.config import ConfigError
    from wizard_core.sim.config import SimConfig

    data = params if isinstance(params, dict) else load_params(params)
    for key, owner in STAGE_OWNED_SIM_KEYS.items():
        if key in (data.get("sim") or {}):
            raise ConfigError(f"sim.{key} is not read: set {owner} instead")
    return load_section(SimConfig, "sim", data)


def workers_config(params: str | Path | dict = "params.yaml"):
    """Where the job pools run (local processes or a Ray cluster), for the stages that have one."""
    from wizard_core.io.workers import WorkersConfig

    return load_section(WorkersConfig, "workers", params)


__all__ = ["backbone_config", "load_params", "load_section", "lora_settings", "sim_config", "workers_config"]
