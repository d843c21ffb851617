"""Profiles: `profiles/default.yaml` is complete; `smoke`, `paper` and `closed-loop` are
deep-merged over it. The active profile is rendered into `params.yaml`, the file DVC tracks,
so DVC always sees the values a run used (switching profiles changes params.yaml and DVC
reruns what they affect; switching back restores from the cache)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import yaml

from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.config import ConfigError

PROFILES = ("default", "smoke", "paper", "closed-loop")
HEADER = ("# Rendered from profiles/ by `wizard profile {name}` — edit profiles/*.yaml, not this file.\n"
          "# profile: {name}\n# sha256: {sha}\n")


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


def hand_edited(path: Path) -> bool:
    """True when params.yaml's body no longer matches the sha256 its header recorded (or it has
    no such header): someone edited it, and rendering a profile over it would lose the edits."""
    lines = path.read_text().splitlines(keepends=True)
    head = [ln for ln in lines[:3] if ln.startswith("# ")]
    body = "".join(lines[len(head):])
    rec = next((ln.split(": ", 1)[1].strip() for ln in head if ln.startswith("# sha256: ")), None)
    if rec is None:  # rendered before headers carried a sha256: compare with its profile's rendering
        name = active_profile(path.parent)
        try:
            return name is None or body != yaml.safe_dump(render_profile(name, path.parent), sort_keys=False, width=110)
        except (ConfigError, OSError):
            return True
    return rec != hashlib.sha256(body.encode()).hexdigest()


def use_profile(name: str, root: str | Path = ".", force: bool = False) -> bool:
    """Render profile `name` into params.yaml; True if the file changed. A hand-edited
    params.yaml is refused (ConfigError) unless `force`, which keeps it as params.yaml.bak."""
    body = yaml.safe_dump(render_profile(name, root), sort_keys=False, width=110)
    text = HEADER.format(name=name, sha=hashlib.sha256(body.encode()).hexdigest()) + body
    p = Path(root) / "params.yaml"
    if p.is_file() and p.read_text() == text:
        return False
    if p.is_file() and hand_edited(p):
        if not force:
            raise ConfigError(f"{p} was edited by hand (it differs from the profile it was rendered from); "
                              f"rendering profile {name!r} would lose the edits. Move them into profiles/*.yaml, "
                              "or pass --force (the edited file is kept as params.yaml.bak)")
        atomic_write_text(p.with_name("params.yaml.bak"), p.read_text())
    atomic_write_text(p, text)
    return True
