"""Coverage of the scripted expert: success per task from official init states (physics only).

This is a measurement of the demo generator, so it uses the official init states the way an
evaluation would; demonstrations themselves are never recorded from them (see demos)."""

from __future__ import annotations

import time

import numpy as np

from wizard_core.libero.tasks import TaskInfo, load_init_states, suite_tasks
from wizard_core.sim.config import SimConfig


def check_task(task: TaskInfo, init_states: int, cfg: SimConfig | None = None) -> dict:
    from wizard_core.sim.env import LiberoSim
    from wizard_core.sim.scripted import ScriptedExpert

    states = load_init_states(task)
    n = min(init_states, len(states))
    ok, steps, reasons = 0, [], {}
    t0 = time.perf_counter()
    with LiberoSim(task, cfg or SimConfig(image_size=32)) as sim:
        for k in range(n):
            # seeded: the env's reset draws a layout (then overwritten by the init state) whose
            # solver warm-start still nudges the contacts; unseeded, a borderline task flips per run
            tr = ScriptedExpert(sim).run(init_state=states[k], seed=k)
            ok += tr.success
            steps.append(len(tr.actions))
            if not tr.success:
                reasons[tr.reason] = reasons.get(tr.reason, 0) + 1
    return {"task": task.task_id, "prompt": task.language, "success_rate": ok / n if n else 0.0,
            "episodes": n, "mean_steps": int(np.mean(steps)) if steps else 0, "failures": reasons,
            "seconds": round(time.perf_counter() - t0, 1)}


def check_suite(suite: str, tasks: list[int] | None = None, init_states: int = 10) -> list[dict]:
    all_tasks = suite_tasks(suite)
    chosen = [all_tasks[i] for i in tasks] if tasks else list(all_tasks)
    return [check_task(t, init_states) for t in chosen]
