"""Atomic writes: a killed folder swap is repaired by the next writer, stale leftovers never block
a swap, the umask decides permissions, and a meta-network folder refuses a mixed model/config."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from wizard_core.io.atomic import atomic_dir, atomic_write_text, recover_dir

SWAP = """
import sys
from wizard_core.io.atomic import atomic_dir
with atomic_dir(sys.argv[1]) as tmp:
    (tmp / "v.txt").write_text("new")
"""


def _files(p: Path) -> dict[str, str]:
    return {f.name: f.read_text() for f in p.iterdir()}


def test_a_kill_between_the_renames_is_repaired_by_the_next_writer(tmp_path):
    target = tmp_path / "out"
    with atomic_dir(target) as tmp:
        (tmp / "v.txt").write_text("old")
    env = {**os.environ, "WIZARD_TEST_DIE_IN_SWAP": "1", "PYTHONPATH": str(Path(__file__).parents[1])}
    r = subprocess.run([sys.executable, "-c", SWAP, str(target)], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 17, r.stderr
    assert not target.exists()  # the kill fell between the two renames
    assert [p.name.startswith(".out.old-") for p in tmp_path.iterdir()].count(True) == 1
    recover_dir(target)
    assert _files(target) == {"v.txt": "old"}  # the last good copy is back
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # the unfinished new copy is swept


def test_stale_leftovers_do_not_block_a_swap(tmp_path):
    target = tmp_path / "out"
    with atomic_dir(target) as tmp:
        (tmp / "v.txt").write_text("1")
    # what earlier kills leave: an old copy with a PID-like name (PIDs repeat in containers), a partial new one
    (tmp_path / f".out.old-{os.getpid()}").mkdir()
    (tmp_path / ".out.new-abc.tmp").mkdir()
    with atomic_dir(target) as tmp:
        (tmp / "v.txt").write_text("2")
    assert _files(target) == {"v.txt": "2"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_an_exception_leaves_the_old_folder(tmp_path):
    target = tmp_path / "out"
    with atomic_dir(target) as tmp:
        (tmp / "v.txt").write_text("1")
    with pytest.raises(RuntimeError), atomic_dir(target) as tmp:
        (tmp / "v.txt").write_text("2")
        raise RuntimeError("boom")
    assert _files(target) == {"v.txt": "1"}
    with pytest.raises(FileExistsError, match="already exists"), atomic_dir(target, overwrite=False):
        pass


def test_permissions_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        f = atomic_write_text(tmp_path / "params.yaml", "a: 1\n")
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "x").write_text("x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(f.stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755
    assert stat.S_IMODE((tmp_path / "d" / "x").stat().st_mode) == 0o644


def test_a_metanet_model_from_another_run_is_refused(tmp_path):
    from wizard_core.metanet.train import CONFIG_FILE, MODEL_FILE, load_metanet, save_metanet

    save_metanet(tmp_path, {"w": torch.zeros(2)}, {"run": 1})
    model = (tmp_path / MODEL_FILE).read_bytes()
    save_metanet(tmp_path, {"w": torch.ones(2)}, {"run": 2})
    (tmp_path / MODEL_FILE).write_bytes(model)  # run 1's model beside run 2's config (a kill between writes)
    with pytest.raises(ValueError, match=f"{MODEL_FILE} was not written with this {CONFIG_FILE}"):
        load_metanet(tmp_path)


def test_safetensors_bytes_do_not_depend_on_the_process(tmp_path):
    """safetensors writes `__metadata__` from a hash map (its key order varies per process); the
    project's writer sorts it, so the same tensors and metadata give the same bytes, and the
    file loads as the library's own."""
    import subprocess
    import sys

    from safetensors import safe_open

    meta = {k: str(i) for i, k in enumerate(["task", "step", "lr", "loss", "fold", "parent"])}
    code = ("import sys, torch; from wizard_core.io.tensors import save_file; "
            "save_file({'b': torch.arange(6.).reshape(2, 3), 'a': torch.ones(2, dtype=torch.int64)}, sys.argv[1], "
            f"metadata={meta!r})")
    files = [tmp_path / f"{i}.safetensors" for i in range(4)]
    for f in files:
        subprocess.run([sys.executable, "-c", code, str(f)], check=True)
    assert len({f.read_bytes() for f in files}) == 1
    with safe_open(str(files[0]), "pt") as g:
        assert g.metadata() == meta
        assert g.get_tensor("b").tolist() == [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]
