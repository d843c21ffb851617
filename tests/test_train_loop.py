"""The shared Accelerate training loop: exact resume after a kill, 2-process data parallel
(gloo) equal to one process with the same global batch, NaN stops with the step named."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from wizard_core.train import TrainConfig, lr_lambda

HELPER = Path(__file__).parent / "helpers" / "train_toy.py"
BIN = Path(sys.executable).parent


def run(out, *extra, env=None, torchrun=False):
    e = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    if torchrun:
        cmd = [str(BIN / "torchrun"), "--nproc_per_node", "2", "--master_port", "29533", str(HELPER), str(out), *extra]
    else:
        cmd = [sys.executable, str(HELPER), str(out), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, env=e, timeout=300)


def weights(path):
    return load_file(str(path))


def test_kill_and_resume_gives_the_same_weights(tmp_path):
    ref = run(tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr[-2000:]
    killed = run(tmp_path / "run", env={"WIZARD_TEST_DIE_AT_STEP": "12"})
    assert killed.returncode == 17
    assert not (tmp_path / "run" / "final-rank0.safetensors").exists()
    resumed = run(tmp_path / "run")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed_from=10" in resumed.stdout
    a, b = weights(tmp_path / "ref" / "final-rank0.safetensors"), weights(tmp_path / "run" / "final-rank0.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_two_processes_match_one_with_the_same_global_batch(tmp_path):
    one = run(tmp_path / "one", "--steps", "10")
    assert one.returncode == 0, one.stderr[-2000:]
    two = run(tmp_path / "two", "--steps", "10", torchrun=True)
    assert two.returncode == 0, (two.stdout[-2000:], two.stderr[-3000:])
    r0, r1 = weights(tmp_path / "two" / "final-rank0.safetensors"), weights(tmp_path / "two" / "final-rank1.safetensors")
    assert all(torch.equal(r0[k], r1[k]) for k in r0)  # DDP keeps replicas identical
    single = weights(tmp_path / "one" / "final-rank0.safetensors")
    for k in single:  # dropout masks differ per process, so equal within tolerance, not bitwise
        torch.testing.assert_close(r0[k], single[k], atol=0.05, rtol=0.05)
    diff = sum((r0[k] - single[k]).abs().sum().item() for k in single)
    init = sum(v.abs().sum().item() for v in single.values())
    assert diff / init < 0.05


def test_nan_loss_stops_with_name_and_step_and_keeps_checkpoint(tmp_path):
    killed = run(tmp_path / "r", "--steps", "12", env={"WIZARD_TEST_DIE_AT_STEP": "6"})
    assert killed.returncode == 17
    before = (tmp_path / "r" / "checkpoint" / "trainable.safetensors").read_bytes()
    bad = run(tmp_path / "r", "--steps", "12", "--nan-at", "2")  # resumes at 5: the 3rd call is step 7
    assert bad.returncode != 0
    assert "toy: non-finite loss nan at step 7" in bad.stderr
    assert (tmp_path / "r" / "checkpoint" / "trainable.safetensors").read_bytes() == before


def test_a_finished_run_is_not_resumed_with_other_settings_or_data(tmp_path):
    first = run(tmp_path / "r")
    assert first.returncode == 0, first.stderr[-2000:]
    loss = first.stdout.split("loss=")[1].split()[0]
    again = run(tmp_path / "r")  # same settings: nothing to train, its own final loss (not NaN)
    assert "resumed_from=20" in again.stdout and f"loss={loss}" in again.stdout
    w0 = weights(tmp_path / "r" / "final-rank0.safetensors")
    for extra, fresh in ((["--lr", "5e-3"], "lr5e-3"), (["--data-seed", "7"], "data7")):
        changed = run(tmp_path / "r", *extra)
        assert changed.returncode == 0, changed.stderr[-2000:]
        assert "resumed_from=0" in changed.stdout and "removed, training from scratch" in changed.stdout
        ref = run(tmp_path / fresh, *extra)  # the same settings from an empty folder
        assert ref.returncode == 0, ref.stderr[-2000:]
        a, b = weights(tmp_path / "r" / "final-rank0.safetensors"), weights(tmp_path / fresh / "final-rank0.safetensors")
        assert all(torch.equal(a[k], b[k]) for k in a)
        assert not all(torch.equal(a[k], w0[k]) for k in a)
        w0 = a


def test_schedule_warmup_then_cosine_to_min():
    cfg = TrainConfig(steps=100, lr=1e-3, min_lr=1e-5, warmup_steps=10)
    f = lr_lambda(cfg)
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0)
    assert f(10) == pytest.approx(1.0) and f(100) == pytest.approx(1e-2)
    assert f(55) == pytest.approx(0.01 + 0.99 * 0.5, rel=1e-6)


def test_bad_train_config_is_named():
    with pytest.raises(ValueError, match="train.optimizer must be one of .*'sgd'"):
        TrainConfig(optimizer="sgd")
