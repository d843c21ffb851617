"""The stages' worker pool: results in order or as finished, errors passed on, and a worker
killed mid-job (as the OOM killer does) an error naming the job instead of a hang."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wizard_core.io.workers import WorkerDied, run_jobs


@pytest.fixture
def jobs_module(monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).parent / "helpers"))  # spawn children inherit sys.path
    import worker_jobs

    return worker_jobs


def test_results_in_order_or_as_finished(jobs_module):
    assert list(run_jobs(jobs_module.square_or_die, range(7), 2, ordered=True)) == [x * x for x in range(7)]
    assert sorted(run_jobs(jobs_module.square_or_die, range(7), 2)) == [x * x for x in range(7)]
    assert list(run_jobs(jobs_module.square_or_die, [3, 4], 1)) == [9, 16]  # in process


def test_job_error_is_raised(jobs_module):
    for ordered in (False, True):
        with pytest.raises(ValueError, match="bad job 1"):
            list(run_jobs(jobs_module.fail_odd, [1, 2, 4], 2, ordered=ordered))


def test_killed_worker_names_the_job_instead_of_hanging(jobs_module):
    got = []
    with pytest.raises(WorkerDied, match=r"task -1 .*did not finish") as e:
        for r in run_jobs(jobs_module.square_or_die, [0, -1, 2, 4], 2, ordered=True, describe=lambda j: f"task {j}"):
            got.append(r)
    assert got == [0]  # what finished before the death was handed back
    assert "dmesg" in str(e.value)


def test_an_error_stops_the_running_siblings_instead_of_waiting(jobs_module, tmp_path, monkeypatch):
    monkeypatch.setenv("WORKER_JOBS_MARKER", str(tmp_path / "marker"))
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="bad job 0"):
        list(run_jobs(jobs_module.fail_fast_or_sleep, [0, 60], 2))
    assert time.monotonic() - t0 < 45  # not the sibling's 60 s
    time.sleep(1)
    assert not (tmp_path / "marker").exists()  # the sibling was terminated, not left running


def test_sigterm_terminates_the_workers(tmp_path):
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent / 'helpers')!r}); "
            "import worker_jobs; from wizard_core.io.workers import run_jobs; "
            "print('started', flush=True); list(run_jobs(worker_jobs.fail_fast_or_sleep, [4, 4], 2))")
    env = {**os.environ, "WORKER_JOBS_MARKER": str(tmp_path / "marker")}
    p = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "started"
    time.sleep(2)  # the workers are up and sleeping
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=60) == 128 + signal.SIGTERM
    time.sleep(5)  # past the jobs' 4 s
    assert not (tmp_path / "marker").exists()


def test_each_worker_is_pinned_to_one_gpu_round_robin(jobs_module):
    """With GPUs, worker i sees GPU i mod k alone (one expert per GPU); without, nothing is pinned."""
    got = list(run_jobs(jobs_module.pinned_gpu, range(6), 3, gpus=["0", "1"]))
    by_worker = dict(got)
    assert len(by_worker) == 3, got
    assert sorted(by_worker.values()) == ["0", "0", "1"]
    unpinned = list(run_jobs(jobs_module.pinned_gpu, range(2), 2, gpus=[]))
    assert {gpu for _, gpu in unpinned} == {os.environ.get("CUDA_VISIBLE_DEVICES")}


def _one_thread(x: int) -> int:
    import torch

    torch.set_num_threads(1)  # as every stage's job does
    if x < 0:
        raise ValueError("bad job")
    return x


def test_a_job_run_in_process_leaves_the_stage_thread_count_alone():
    """A resumed stage with one job left runs it in process; the stage's own work after it (the
    offline pass) must keep its thread count, whose floats differ from one thread's (faults.py)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert list(run_jobs(_one_thread, [3], 2)) == [3]
        assert torch.get_num_threads() == 2
        with pytest.raises(ValueError, match="bad job"):
            list(run_jobs(_one_thread, [-1], 1))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
