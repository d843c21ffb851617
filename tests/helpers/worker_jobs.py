"""Jobs for tests/test_workers.py, importable by spawned worker processes."""

import os
import signal
import time


def square_or_die(x: int) -> int:
    """x squared; x < 0 kills the worker with SIGKILL, as the kernel's OOM killer does."""
    if x < 0:
        time.sleep(0.2)
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.05 * (x % 3))  # finish out of order
    return x * x


def fail_odd(x: int) -> int:
    """Odd x raises; even x is returned (so exactly the odd jobs fail, whatever the finishing order)."""
    if x % 2:
        raise ValueError(f"bad job {x}")
    return x


def fail_fast_or_sleep(x: float) -> float:
    """0 raises at once; any other x sleeps x seconds, then writes a marker file next to this
    module named by the PID of the test that runs it (so a test sees whether it finished)."""
    if x == 0:
        raise ValueError("bad job 0")
    time.sleep(x)
    marker = os.environ.get("WORKER_JOBS_MARKER")
    if marker:
        with open(marker, "w") as f:
            f.write("finished")
    return x


def pinned_gpu(x: int) -> tuple[int, str | None]:
    """(this worker's pid, its CUDA_VISIBLE_DEVICES)."""
    time.sleep(0.3)  # long enough that every worker of the pool takes a job
    return os.getpid(), os.environ.get("CUDA_VISIBLE_DEVICES")


def square_or_die_once(job: tuple[int, str]) -> int:
    """(x, marker): x squared; x < 0 kills the worker with SIGKILL the first time (the marker
    file records it), so a retry of the same job succeeds."""
    x, marker = job
    if x < 0 and not os.path.exists(marker):
        with open(marker, "w") as f:
            f.write("died")
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


def fail_beside_a_sleeper(job: tuple[float, str]) -> float:
    """(x, folder): x > 0 writes this worker's PID to folder/pid, then sleeps x seconds; 0 waits
    until folder/pid exists (its sibling runs), then raises."""
    x, folder = job
    pid = os.path.join(folder, "pid")
    if x == 0:
        deadline = time.monotonic() + 120
        while not os.path.exists(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        raise ValueError("bad job 0")
    with open(pid + ".tmp", "w") as f:
        f.write(str(os.getpid()))
    os.replace(pid + ".tmp", pid)
    time.sleep(x)
    return x
