"""Profiles: `profiles/default.yaml` is complete; `smoke` and `paper` are deep-merged over it.
The active profile is rendered into `params.yaml`, the file DVC tracks, so DVC always sees the
values a run used (switching profiles changes params.yaml and DVC reruns what they affect;
switching back restores from the cache)."""

from __future__ import annotations

from pathlib import Path

import yaml

from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.config import ConfigError

PROFILES = ("default", "smoke", "paper")
HEADER = "# Rendered from profiles/ by `wizard profile {name}` — edit profiles/*.yaml, not this file.\n# profile: {name}\n"


def deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def render_profile(name: str, root: str | Path = ".") -> dict:
    root = Path(root)
    if name not in PROFILES:
        raise ConfigError(f"unknown profile {name!r}; one of {list(PROFILES)}")
    base = yaml.safe_load((root / "profiles" / "default.yaml").read_text())
    if name == "default":
        return base
    return deep_merge(base, yaml.safe_load((root / "profiles" / f"{name}.yaml").read_text()) or {})


def active_profile(root: str | Path = ".") -> str | None:
    p = Path(root) / "params.yaml"
    if not p.is_file():
        return None
    for line in p.read_text().splitlines()[:3]:
        if line.startswith("# profile: "):
            return line.split(": ", 1)[1].strip()
    return None


def use_profile(name: str, root: str | Path = ".") -> bool:
    """Render profile `name` into params.yaml; True if the file changed."""
    text = HEADER.format(name=name) + yaml.safe_dump(render_profile(name, root), sort_keys=False, width=110)
    p = Path(root) / "params.yaml"
    if p.is_file() and p.read_text() == text:
        return False
    atomic_write_text(p, text)
    return True
