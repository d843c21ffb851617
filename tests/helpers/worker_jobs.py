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


def fail(x: int) -> int:
    raise ValueError(f"bad job {x}")
