"""Fingerprints of the inputs that params name by path: `demos.root` (an imported LeRobot
dataset) and `backbone.checkpoint` (a local pi0.5). DVC sees a param's value, not the files
behind it; the `sources` stage (always run, a stat walk) writes these fingerprints, and the
stages that read the paths depend on them, so changed files rerun those stages and nothing else.

A file counts by its relative path, size and sha256; files over `HASH_BELOW` bytes (videos,
weights) by path, size and mtime instead, so a large dataset costs a stat per file. A touched or
copied large file therefore reruns its stages: stale results never, a spare rerun at worst.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from wizard_core.errors import UserError
from wizard_core.io.atomic import atomic_write_text

HASH_BELOW = 1 << 20
SOURCES = {"demos": ("demos", "root"), "backbone": ("backbone", "checkpoint")}  # file -> params key


class SourceError(UserError, FileNotFoundError):
    pass


def fingerprint(path: str | Path | None, key: str) -> dict | None:
    """None for an unset path; else {"path", "files", "sha256"} over the tree (or the file)."""
    if path is None:
        return None
    root = Path(path).expanduser()
    if not root.exists():
        raise SourceError(f"{key}: {root} does not exist")
    files = sorted(p for p in ([root] if root.is_file() else root.rglob("*")) if p.is_file())
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        rel = f.name if f == root else str(f.relative_to(root))
        if st.st_size < HASH_BELOW:
            h.update(f"{rel}\0{st.st_size}\0{hashlib.sha256(f.read_bytes()).hexdigest()}\n".encode())
        else:
            h.update(f"{rel}\0{st.st_size}\0mtime {st.st_mtime_ns}\n".encode())
    return {"path": str(root), "files": len(files), "sha256": h.hexdigest()}


def run_sources(params: dict, out_dir: Path) -> dict[str, dict | None]:
    """out_dir/<name>.json for each entry of SOURCES (rewritten only when its content changes)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    got = {}
    for name, (section, field) in SOURCES.items():
        got[name] = fingerprint((params.get(section) or {}).get(field), f"{section}.{field}")
        text = json.dumps({"param": f"{section}.{field}", "source": got[name]}, indent=1) + "\n"
        f = out_dir / f"{name}.json"
        if not f.is_file() or f.read_text() != text:
            atomic_write_text(f, text)
    return got
