"""`wizard doctor`: check the stack offline, one line per check, non-zero exit naming failures."""

from __future__ import annotations

import importlib.metadata as md
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

PINNED = {"lerobot": "0.6.1", "hf-libero": "0.1.4", "peft": None, "transformers": None,
          "torch": None, "mujoco": None, "robosuite": "1.4.0", "dvc": None, "accelerate": None}


@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    seconds: float


def _run(name: str, fn: Callable[[], str]) -> Check:
    t0 = time.perf_counter()
    try:
        detail = fn()
        return Check(name, True, detail, time.perf_counter() - t0)
    except Exception as e:  # the doctor reports, it does not crash
        return Check(name, False, f"{type(e).__name__}: {e}", time.perf_counter() - t0)


def check_versions() -> str:
    if sys.version_info[:2] != (3, 12):
        raise RuntimeError(f"Python 3.12 required, running {sys.version.split()[0]}")
    parts = []
    for pkg, want in PINNED.items():
        try:
            have = md.version(pkg)
        except md.PackageNotFoundError as e:
            raise RuntimeError(f"package {pkg} is not installed (run `make setup`)") from e
        if want and have != want:
            raise RuntimeError(f"{pkg} {have} installed, {want} required")
        parts.append(f"{pkg} {have}")
    return f"python {sys.version.split()[0]}, " + ", ".join(parts)


def check_libero_config() -> str:
    from wizard_core.libero.install import assets_path, ensure_libero

    cfg = ensure_libero()
    return f"config {cfg / 'config.yaml'}, assets {assets_path()}"


def check_suite(suite: str, cfg) -> Callable[[], str]:
    def fn() -> str:
        import numpy as np

        from wizard_core.libero.tasks import load_init_states, suite_tasks
        from wizard_core.sim.env import LiberoSim

        tasks = suite_tasks(suite)
        task = tasks[0]
        states = load_init_states(task)
        with LiberoSim(task, cfg) as sim:
            sim.reset(init_state=states[0])
            frames = sim.render()
        stds = {c: float(np.asarray(f, dtype=np.float32).std()) for c, f in frames.items()}
        blank = [c for c, s in stds.items() if s < 1.0]
        if blank:
            raise RuntimeError(f"blank frame from camera(s) {blank} (std {stds})")
        return (f"{len(tasks)} tasks, {task.task_id} builds, {len(states)} init states, "
                f"frame std " + ", ".join(f"{c}={s:.1f}" for c, s in stds.items()))
    return fn


def check_backbone(params) -> str:
    import torch

    from wizard_core.backbone import IMAGE_KEYS, build_backbone
    from wizard_core.params import backbone_config

    cfg = backbone_config(params)
    if cfg.kind != "tiny":
        from wizard_core.backbone import BackboneConfig

        cfg = BackboneConfig()
    bb = build_backbone(cfg)
    pre, post = bb.make_processors()
    obs = {k: torch.rand(3, cfg.image_size, cfg.image_size) for k in IMAGE_KEYS}
    obs["observation.state"] = torch.zeros(8)
    obs["task"] = "put the bowl on the stove"
    action = post(bb.policy.select_action(pre(obs)))
    if tuple(action.shape) != (1, 7) or not torch.isfinite(action).all():
        raise RuntimeError(f"select_action returned {tuple(action.shape)} / non-finite")
    return f"tiny pi0.5 with {bb.num_parameters:,} parameters, select_action -> (1, 7)"


def run_doctor(params="params.yaml", suites=None) -> list[Check]:
    from wizard_core.io.folds import SUITES
    from wizard_core.params import sim_config

    checks = [_run("versions", check_versions), _run("libero-config", check_libero_config)]
    try:
        cfg = sim_config(params)
    except Exception:
        from wizard_core.sim.config import SimConfig

        cfg = SimConfig()
    for s in suites or SUITES:
        checks.append(_run(f"env:{s}", check_suite(s, cfg)))
    checks.append(_run("backbone", lambda: check_backbone(params)))
    return checks
