"""Configs, atomic file writes and small I/O helpers shared by every stage."""

from wizard_core.io.atomic import atomic_dir, atomic_write_bytes, atomic_write_text
from wizard_core.io.config import ConfigError, from_dict, load_params, load_section

__all__ = [
    "ConfigError",
    "atomic_dir",
    "atomic_write_bytes",
    "atomic_write_text",
    "from_dict",
    "load_params",
    "load_section",
]
