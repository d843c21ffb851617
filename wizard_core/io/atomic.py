"""Atomic writes: every output goes to a temporary name in the same folder, then is renamed.

A killed process therefore leaves either the old artifact or the new one, never half of one.
Files are fsynced before their rename and the parent folder after it, so the swap survives a
power cut too, and everything comes out with the permissions the umask gives (not the 0600 /
0700 of `tempfile`). Folders are swapped in two renames (the old one to a unique
`.NAME.old-*` name, the new one into place); a kill between them is repaired by the next
writer of that folder, which puts the old copy back before starting. One writer per path.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fchmod(f.fileno(), 0o666 & ~_umask())
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def recover_dir(path: str | Path) -> None:
    """Repair what a killed `atomic_dir` left beside `path`: with no `path`, the newest
    `.NAME.old-*` copy is put back (the kill fell between the two renames); every other
    `.NAME.old-*` and unfinished `.NAME.new-*.tmp` folder is removed."""
    path = Path(path)
    if not path.parent.is_dir():
        return
    olds = sorted(path.parent.glob(f".{path.name}.old-*"), key=lambda p: p.stat().st_mtime)
    if olds and not path.exists():
        os.replace(olds.pop(), path)
    for p in [*olds, *path.parent.glob(f".{path.name}.new-*.tmp")]:
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def _finish_tree(root: Path) -> None:
    """Permissions from the umask, then fsync every file and folder under `root`."""
    mask = _umask()
    for d, _, files in os.walk(root):
        os.chmod(d, 0o777 & ~mask)
        for name in files:
            f = Path(d) / name
            os.chmod(f, 0o666 & ~mask)
            fd = os.open(f, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(Path(d))


@contextlib.contextmanager
def atomic_dir(path: str | Path, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary sibling folder; on success it replaces `path`.

    On an exception the temporary folder is removed and `path` is untouched. `overwrite=False`
    refuses an existing `path` (FileExistsError).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    recover_dir(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.new-", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        _finish_tree(tmp)
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}-{secrets.token_hex(4)}")
            os.replace(path, old)
            if os.environ.get("WIZARD_TEST_DIE_IN_SWAP"):  # test hook: a kill between the renames
                os._exit(17)
            os.replace(tmp, path)
            _fsync_dir(path.parent)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
            _fsync_dir(path.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
