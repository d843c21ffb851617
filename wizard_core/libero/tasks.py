"""The LIBERO task catalogue: each suite's tasks (prompt, BDDL file, official init states),
task ids such as 'libero_goal/03', and the official init states, read safely. A synthetic suite's
tasks (`wizard_core.libero.synthetic`) have a BDDL file and no official init states. The suites
and folds themselves are defined in `wizard_core.io.folds`; nothing here needs the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

from wizard_core.io.folds import ALL_SUITES, SUITES, SYNTHETIC_SUITES
from wizard_core.libero.install import ensure_libero


@dataclass(frozen=True)
class TaskInfo:
    suite: str
    index: int
    name: str
    language: str
    bddl_file: Path
    init_states_file: Path | None  # None: a synthetic task (never evaluated)

    @property
    def task_id(self) -> str:
        return f"{self.suite}/{self.index:02d}"


def check_suite(suite: str) -> str:
    if suite not in ALL_SUITES:
        raise ValueError(f"unknown LIBERO suite {suite!r}; known: {list(ALL_SUITES)}")
    return suite


@cache
def suite_tasks(suite: str) -> tuple[TaskInfo, ...]:
    check_suite(suite)
    cfg_dir = ensure_libero()
    if suite in SYNTHETIC_SUITES:
        from wizard_core.libero.synthetic import synthetic_tasks

        return tuple(TaskInfo(suite=suite, index=i, name=p.stem[3:], language=t.language, bddl_file=p,
                              init_states_file=None)
                     for i, t, p in synthetic_tasks(suite, suite_tasks(SYNTHETIC_SUITES[suite]), cfg_dir / "synthetic"))
    import contextlib
    import io

    from libero.libero import benchmark, get_libero_path

    with contextlib.redirect_stdout(io.StringIO()):  # LIBERO prints "[info] using task orders"
        bench = benchmark.get_benchmark_dict()[suite]()
    out = []
    for i in range(bench.n_tasks):
        t = bench.get_task(i)
        out.append(
            TaskInfo(
                suite=suite,
                index=i,
                name=t.name,
                language=t.language,
                bddl_file=Path(get_libero_path("bddl_files")) / t.problem_folder / t.bddl_file,
                init_states_file=Path(get_libero_path("init_states")) / t.problem_folder / t.init_states_file,
            )
        )
    return tuple(out)


def parse_task_id(task_id: str) -> TaskInfo:
    """'libero_goal/03' -> TaskInfo; clear error for an unknown suite or index."""
    suite, sep, idx = task_id.partition("/")
    if not sep or not idx.isdigit():
        raise ValueError(f"bad task id {task_id!r}; expected '<suite>/<NN>', e.g. 'libero_goal/03'")
    tasks = suite_tasks(check_suite(suite))
    i = int(idx)
    if not 0 <= i < len(tasks):
        raise ValueError(f"unknown task id {task_id!r}: {suite} has tasks 00..{len(tasks) - 1:02d}")
    return tasks[i]


def all_prompts(suites: tuple[str, ...] = SUITES) -> list[str]:
    return sorted({t.language for s in suites for t in suite_tasks(s)})


def load_init_states(task: TaskInfo):
    """The official init states of a task (numpy array, one row per state). Evaluation only.

    LIBERO stores them as a pickled numpy array; it is read with `weights_only=True` and an
    allowlist of exactly numpy's array reconstruction, so no other code can run on load."""
    if task.init_states_file is None:
        raise ValueError(f"{task.task_id} is a synthetic task: it has no official init states and is never evaluated")
    import numpy as np
    import torch
    from numpy._core.multiarray import _reconstruct

    allowed = [(_reconstruct, "numpy.core.multiarray._reconstruct"), np.ndarray, np.dtype,
               np.dtypes.Float64DType, np.dtypes.Float32DType]
    with torch.serialization.safe_globals(allowed):
        return torch.load(task.init_states_file, weights_only=True)
