"""The Ray backend of `run_jobs` (`workers.backend: ray`): every job is one Ray task.

Each task carries the stage's resource request (`workers.resources`, or `workers.stages.<stage>`:
CPUs, GPUs, memory) and Ray's `max_retries`, so a job whose worker process or node dies is rerun
by Ray; a job that raises is not retried, and its own exception reaches the stage with a note
naming the job. Results come back in job order (`ordered`) or as they finish, as with the local
pool. Jobs are seeded by their own identity, so what they compute does not depend on the node.

Where outputs go: the driver sends each task its working directory and `sys.path`, and the task
runs there. The job function travels by name ("module:qualname", imported by the task after it has
the driver's path) and each job as a plain task argument, so a job's type must be importable from
the project's install (the stages' jobs are `wizard_core` dataclasses). The experts and snapshots
jobs write their task's folder themselves, and the demos jobs their task's recording in the
stage's work folder (atomically, as locally); the evaluate, closed-loop and warm-start jobs return
their episodes or curves to the driver, which writes the stage's outputs (a warm-start run trains
in a scratch folder under it). On a multi-node cluster the repository must therefore sit on
storage that every node mounts at the same path (NFS, a shared home); a node that cannot see it
fails the job with an error naming the node and the path. Every node needs the project's
virtualenv (`make setup`).

`address: ""` starts a private Ray instance on this machine for the run (all its cores);
otherwise `ray.init(address=...)` joins an existing cluster (`ray start --head`, `ray up`).

When a job fails (or the stage is killed), the tasks still queued or running are stopped. A private
instance is shut down, which stops them all at once. On a cluster they are force-cancelled, the last
submitted first, so that a killed task's freed slot does not start a queued one. Ray 2.61's driver
can abort (`Check failed: ... Tried to complete task that was not pending`) when `ray.cancel` meets
a task whose result is arriving at that moment; a private instance never calls it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator

from wizard_core.errors import UserError, WorkerDied
from wizard_core.io.workers import WorkersConfig, restore_term, term_as_exit

# driver environment the workers need (rendering, offline hubs, thread counts)
FORWARD_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "HF_HUB_OFFLINE", "HF_HOME", "TOKENIZERS_PARALLELISM",
               "LP_NUM_THREADS")
OBJECT_STORE_BYTES = 256 * 2**20  # a private instance: jobs pass paths and small dicts, not tensors
_private = False  # whether `connect` started this process's Ray instance itself


class RayUnavailable(UserError):
    """`workers.backend: ray` without Ray installed, or a cluster that cannot be joined."""


def connect(cfg: WorkersConfig, num_cpus: int | None = None):
    """The `ray` module, initialised once per process: `cfg.address`, or a private instance with
    `num_cpus` CPUs (default: all of this machine's)."""
    global _private
    try:
        import ray
    except ImportError as e:
        raise RayUnavailable("workers.backend is 'ray' but Ray is not installed: pip install '.[ray]' "
                             "(requirements.lock pins it; `make setup` installs it)") from e
    if ray.is_initialized():
        return ray
    import logging

    env = {k: os.environ[k] for k in FORWARD_ENV if k in os.environ}
    kw = dict(runtime_env={"env_vars": env}, logging_level=logging.WARNING, include_dashboard=False)
    try:
        if cfg.address:
            _check_reachable(cfg.address)
            ray.init(address=cfg.address, **kw)
        else:
            ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), object_store_memory=OBJECT_STORE_BYTES, **kw)
            _private = True
    except (ConnectionError, RuntimeError, ValueError) as e:
        where = f"workers.address {cfg.address!r}" if cfg.address else "a private Ray instance on this machine"
        raise RayUnavailable(f"could not start or join {where}: {type(e).__name__}: {e}") from e
    return ray


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """A `host:port` (or `ray://host:port`) address that nothing listens at is an error now:
    `ray.init` would retry it forever."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not (host and port.isdigit()):
        return  # `auto` and the like: Ray resolves those itself
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:
        raise RayUnavailable(f"workers.address {address!r}: nothing answers at {host}:{port} ({e}); start the "
                             f"cluster's head first (`ray start --head`) and give its address") from e


def _call(fn_ref: str, job, cwd: str, path: list[str]):
    """A Ray task: run in the driver's working directory with its import path, import the job
    function named by `fn_ref` ("module:qualname") and return `fn(job)`."""
    import importlib
    import socket

    if not os.path.isdir(cwd):
        raise UserError(f"node {socket.gethostname()}: the driver's working directory {cwd} does not exist "
                        f"here; the stage's jobs read and write under it, so put the repository on storage "
                        f"every node mounts at the same path")
    os.chdir(cwd)
    missing = [p for p in path if p not in sys.path and os.path.isdir(p)]
    sys.path[:0] = missing
    module, _, qualname = fn_ref.partition(":")
    fn = importlib.import_module(module)  # after the path: fn's module may live there
    for part in qualname.split("."):
        fn = getattr(fn, part)
    return fn(job)


def _reference(fn: Callable) -> str:
    """"module:qualname" of a job function; the task imports it by name (module docstring)."""
    module, qualname = getattr(fn, "__module__", None), getattr(fn, "__qualname__", "")
    if not module or module == "__main__" or "<" in qualname:
        raise UserError(f"a Ray job function must be defined at the top level of an importable module, got "
                        f"{fn!r} (module {module!r}); lambdas, closures and __main__ functions cannot be "
                        f"imported by the workers")
    return f"{module}:{qualname}"


def run_on_ray(fn: Callable, jobs: list, cfg: WorkersConfig, stage: str, ordered: bool,
               describe: Callable[[object], str]) -> Iterator:
    """Yield `fn(job)` for every job, each a task on the Ray cluster of `cfg` (module docstring)."""
    if not jobs:
        return
    fn_ref = _reference(fn)  # before starting Ray: a function the workers cannot import is an error now
    ray = connect(cfg)
    res = cfg.resources_for(stage)
    opts = dict(num_cpus=res.cpus, num_gpus=res.gpus, max_retries=cfg.max_retries, retry_exceptions=False)
    if res.memory_gb:
        opts["memory"] = int(res.memory_gb * 2**30)
    task = ray.remote(_call).options(name=f"wizard-{stage or 'job'}", **opts)
    cwd, path = os.getcwd(), list(sys.path)
    refs = [task.remote(fn_ref, job, cwd, path) for job in jobs]  # FIFO dispatch
    job_of = dict(zip(refs, jobs, strict=True))
    old_term = term_as_exit()
    finished = False
    try:
        if ordered:
            for ref in refs:
                yield _get(ray, ref, job_of, refs, cfg, describe)
        else:
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield _get(ray, done[0], job_of, refs, cfg, describe)
        finished = True
    finally:
        restore_term(old_term)
        if not finished:  # an error, a kill or an abandoned generator: stop the tasks still queued or running
            _stop(ray, refs)


def _stop(ray, refs: list) -> None:
    """Stop the tasks of `refs` that have not finished (module docstring): shut a private instance
    down, or force-cancel them on a cluster, the last submitted first."""
    global _private
    if _private:
        _private = False
        ray.shutdown()  # the next `connect` starts a fresh instance
        return
    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
    done = set(ready)
    for ref in reversed(refs):
        if ref not in done:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # finished or gone since
                pass


def _get(ray, ref, job_of: dict, refs: list, cfg: WorkersConfig, describe: Callable):
    job = job_of[ref]
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as e:  # the job raised: its own exception, named
        cause = getattr(e, "cause", None)
        if isinstance(cause, BaseException):
            cause.add_note(f"(in the Ray task running {describe(job)})")
            raise cause from None
        raise
    except ray.exceptions.RayError as e:  # its worker or node died, retries spent
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
        lost = [describe(job)] + [describe(job_of[r]) for r in refs if r not in ready and r != ref]
        raise WorkerDied(
            f"the Ray worker running {describe(job)} died and {cfg.max_retries} retr"
            f"{'y' if cfg.max_retries == 1 else 'ies'} (workers.max_retries) did not finish it "
            f"({type(e).__name__}: {str(e).splitlines()[0][:300]}); {len(lost)} job(s) did not finish: "
            f"{', '.join(lost[:8])}{' ...' if len(lost) > 8 else ''}. Finished results are kept; "
            f"rerun to resume.") from e
