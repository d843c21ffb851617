"""Worker processes for the stages that fan out over tasks (demos, experts, evaluate).

`run_jobs` runs `fn(job)` for each job in `workers` fresh (spawn) processes, jobs dispatched in
the order given, and yields the results in job order or as they finish. It is built on
`concurrent.futures.ProcessPoolExecutor` rather than `multiprocessing.Pool` for one reason: when
a worker dies without raising (the kernel's out-of-memory killer, a crash in native code),
`Pool.imap` waits forever for the lost result, while the executor notices the dead process; here
that becomes a `WorkerDied` error naming the jobs that did not finish. Results already yielded
(and whatever the stage has saved of them) are kept, so a rerun resumes where it stopped.

On a machine with GPUs each worker is pinned to one of them (`CUDA_VISIBLE_DEVICES`, round
robin over the visible GPUs, before the worker imports torch), so with as many workers as GPUs
the experts stage trains one expert on each GPU at a time. Results do not depend on the worker
that ran a job: every job is seeded by its own identity.

When anything ends the run early (a job's error, a dead worker, Ctrl-C, or SIGTERM, which DVC
and schedulers send), the workers still running are terminated at once rather than awaited,
so none goes on writing after the stage has stopped.

With `workers.backend: ray` in params (`WorkersConfig`; every stage with a job pool reads it)
the jobs go to a Ray cluster instead (`wizard_core/io/ray_pool.py`): each a Ray task with the
stage's resource request and Ray's retries for a worker that dies.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

from wizard_core.errors import WorkerDied

BACKENDS = ("local", "ray")
POOL_STAGES = ("demos", "experts", "snapshots", "evaluate", "closed_loop", "warmstart")  # the stages that read `workers`


@dataclass
class JobResources:
    """What one job asks a Ray cluster for (the local pool ignores it)."""

    cpus: float = 1.0
    gpus: float = 0.0
    memory_gb: float = 0.0  # 0: no memory request

    def __post_init__(self):
        for k in ("cpus", "gpus", "memory_gb"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} must be >= 0, got {getattr(self, k)}")


@dataclass
class WorkersConfig:
    """The `workers` section: where the stages' jobs run. The per-stage `workers` counts stay the
    local pool's size; on Ray the cluster's free resources and each job's request set how many run
    at once."""

    backend: str = "local"  # local: spawn processes on this machine; ray: tasks on a Ray cluster
    address: str = ""       # ray: the cluster to join (`auto`, `ray://host:10001`, `host:6379`); "": a private one here
    max_retries: int = 2    # ray: reruns of a job whose worker process or node died (not of a job that raised)
    resources: JobResources = field(default_factory=JobResources)
    stages: dict[str, JobResources] = field(default_factory=dict)  # a stage's own request, e.g. {experts: {gpus: 1}}

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {list(BACKENDS)}, got {self.backend!r}")
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {self.max_retries}")
        bad = sorted(set(self.stages) - set(POOL_STAGES))
        if bad:
            raise ValueError(f"stages: {bad} have no job pool; one of {list(POOL_STAGES)}")

    def resources_for(self, stage: str) -> JobResources:
        return self.stages.get(stage, self.resources)


def _in_process(fn: Callable, jobs: list) -> Iterator:
    """Each job in this process, with the torch thread count it sets (a job pins one thread, as
    in a worker) put back after it, so the stage's own work after its jobs runs at the same
    count whether any job was left to run or not (a resumed run then writes the same floats)."""
    import torch

    for job in jobs:
        threads = torch.get_num_threads()
        try:
            result = fn(job)
        finally:
            torch.set_num_threads(threads)
        yield result


def run_jobs(fn: Callable, jobs: Iterable, workers: int, ordered: bool = False,
             describe: Callable[[object], str] = str, gpus: list[str] | None = None,
             pool: WorkersConfig | None = None, stage: str = "") -> Iterator:
    """Yield `fn(job)` for every job, computed in `workers` spawn processes (in this process when
    `workers` <= 1 or there is at most one job). `ordered`: yield in job order (else as each
    finishes). `describe(job)` names a job in the error raised when a worker dies. `gpus`: the
    `CUDA_VISIBLE_DEVICES` entries the workers are pinned to, round robin (default: the visible
    GPUs, none on a CPU machine). `pool` with `backend: ray`: every job is a task on that Ray
    cluster, with `stage`'s resource request (`workers` and `gpus` are then not used)."""
    jobs = list(jobs)
    if pool is not None and pool.backend == "ray":
        from wizard_core.io.ray_pool import run_on_ray

        yield from run_on_ray(fn, jobs, pool, stage, ordered, describe)
        return
    if workers <= 1 or len(jobs) <= 1:
        yield from _in_process(fn, jobs)
        return
    n = min(workers, len(jobs))
    ctx = mp.get_context("spawn")
    gpus = _visible_gpus() if gpus is None else list(gpus)
    if gpus:
        pins = ctx.Queue()
        for i in range(n):
            pins.put(gpus[i % len(gpus)])
        ex = ProcessPoolExecutor(n, mp_context=ctx, initializer=_pin_gpu, initargs=(pins,))
    else:
        ex = ProcessPoolExecutor(n, mp_context=ctx)
    futures: list[tuple[Future, object]] = [(ex.submit(fn, j), j) for j in jobs]  # FIFO dispatch
    old_term = term_as_exit()
    finished = False
    try:
        if ordered:
            for fut, job in futures:
                yield _result(fut, job, futures, describe)
        else:
            pending = {fut: job for fut, job in futures}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield _result(fut, pending.pop(fut), futures, describe)
        finished = True
    finally:
        restore_term(old_term)
        if not finished:  # an error, a kill or an abandoned generator: stop the running jobs now
            for proc in list((getattr(ex, "_processes", None) or {}).values()):
                if proc.is_alive():
                    proc.terminate()
        ex.shutdown(wait=True, cancel_futures=True)


def _visible_gpus() -> list[str]:
    import os

    if not os.path.isdir("/proc/driver/nvidia/gpus") and "CUDA_VISIBLE_DEVICES" not in os.environ:
        return []  # no NVIDIA driver: skip importing torch in the stage's parent
    from wizard_core.io.device import visible_gpus

    return visible_gpus()


def _pin_gpu(pins) -> None:
    """Worker initializer: see one GPU only (runs before the first job imports torch)."""
    import os
    import queue

    try:
        os.environ["CUDA_VISIBLE_DEVICES"] = pins.get(timeout=30)
    except queue.Empty:  # more workers started than pins put (never by run_jobs): leave it unpinned
        pass


def term_as_exit():
    """In the main thread, make SIGTERM raise SystemExit (so `finally` blocks stop the jobs);
    returns the handler to give back to `restore_term`."""
    if threading.current_thread() is threading.main_thread():
        return signal.signal(signal.SIGTERM, _raise_on_term)
    return None


def restore_term(old) -> None:
    if old is not None:
        signal.signal(signal.SIGTERM, old)


def _raise_on_term(signum, frame):
    raise SystemExit(128 + signum)


def _result(fut: Future, job, futures: list, describe: Callable) -> object:
    try:
        return fut.result()
    except BrokenProcessPool as e:
        lost = [describe(j) for f, j in futures if not (f.done() and not f.cancelled() and f.exception() is None)]
        raise WorkerDied(
            f"a worker process died while running {describe(job)} (killed for memory by the kernel "
            f"or crashed in native code: `dmesg | grep -i oom` tells which); {len(lost)} job(s) did "
            f"not finish: {', '.join(lost[:8])}{' ...' if len(lost) > 8 else ''}. Finished results "
            f"are kept; rerun to resume with fewer workers or more memory.") from e
