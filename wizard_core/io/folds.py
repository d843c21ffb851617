"""Folds: which tasks a meta-network never sees in training, and is evaluated on.

A suite fold (`spatial`, `object`, `goal`, `10`) holds out one whole evaluation suite and trains
on the other three (the paper's cross-suite table). The `tasks` fold is the paper's unseen-task
setting inside the suites: it holds out `TASKS_PER_SUITE` tasks of every evaluation suite, drawn
once with a fixed seed (`TASKS_FOLD`, recorded in every meta-dataset and meta-network), and
trains on the rest of all four suites.

Every fold also meta-trains on the meta-training-only tasks (`META_SUITES`), which get experts,
snapshots and evidence and are never scored: libero_90 tasks outside the base's pretraining set
(`demos.meta_tasks`), and the synthetic suites' tasks (`SYNTHETIC_SUITES`: new goals in an
evaluation suite's scenes, `io/synthetic_catalogue.py`). A synthetic task counts as held out,
so never trains, where every official task whose scene it shares is held out: in the fold
that holds out its parent suite, and in the `tasks` fold where its layout is a held-out task's.
"""

from __future__ import annotations

import random
from collections.abc import Collection

from wizard_core.errors import UserError
from wizard_core.io.synthetic_catalogue import CATALOGUE, scene_tasks

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")  # LIBERO's own
EVAL_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
SYNTHETIC_SUITES = {s: c.parent for s, c in CATALOGUE.items()}  # synthetic suite -> the suite whose scenes it uses
ALL_SUITES = (*SUITES, *SYNTHETIC_SUITES)  # every suite with demos
META_SUITES = ("libero_90", *SYNTHETIC_SUITES)  # their meta-training tasks train meta-networks only
EXPERT_SUITES = (*EVAL_SUITES, *META_SUITES)  # suites whose tasks get experts, snapshots and evidence
FOLD_TO_SUITE = {"spatial": "libero_spatial", "object": "libero_object", "goal": "libero_goal", "10": "libero_10"}
TASKS_FOLD_SEED = 0
TASKS_PER_SUITE = 2
TASKS_FOLD = {s: tuple(sorted(random.Random(f"tasks-fold:{TASKS_FOLD_SEED}:{s}").sample(range(10), TASKS_PER_SUITE)))
              for s in EVAL_SUITES}  # libero_spatial (0, 8), libero_object (5, 8), libero_goal (1, 9), libero_10 (2, 3)
FOLDS = (*FOLD_TO_SUITE, "tasks")


class FoldError(UserError, ValueError):
    pass


def check_fold(fold: str) -> str:
    if fold not in FOLDS:
        raise FoldError(f"unknown fold {fold!r}; one of {list(FOLDS)}")
    return fold


def is_heldout(fold: str, task_id: str) -> bool:
    """Whether `task_id` ("<suite>/<NN>") is held out of the fold's meta-training."""
    check_fold(fold)
    suite, nn_ = task_id.split("/")
    if suite in SYNTHETIC_SUITES:
        return all(is_heldout(fold, t) for t in scene_tasks(task_id))
    if fold == "tasks":
        return int(nn_) in TASKS_FOLD.get(suite, ())
    return suite == FOLD_TO_SUITE[fold]


def trains_beside(fold: str, task_id: str, left_out: Collection[str]) -> bool:
    """Whether a training task of the fold still trains when the training tasks `left_out` are held
    out too (a cross-validation part, an inner fold): not if it is one of them, nor if it is a
    synthetic task whose scene only they and the fold's held-out tasks have."""
    if task_id in left_out:
        return False
    if task_id.split("/")[0] not in SYNTHETIC_SUITES:
        return True
    return not all(t in left_out or is_heldout(fold, t) for t in scene_tasks(task_id))


def parent_suite(suite: str) -> str:
    """The LIBERO suite whose scene a suite's tasks use: itself, or a synthetic suite's parent."""
    return SYNTHETIC_SUITES.get(suite, suite)


def is_scored(fold: str, task_id: str) -> bool:
    """Whether the fold scores `task_id`: a held-out task of an evaluation suite (a synthetic task
    of a held-out suite never trains, and is never scored either)."""
    return task_id.split("/")[0] in EVAL_SUITES and is_heldout(fold, task_id)


def heldout_suites(fold: str) -> tuple[str, ...]:
    """The suites that hold the fold's held-out tasks."""
    check_fold(fold)
    return EVAL_SUITES if fold == "tasks" else (FOLD_TO_SUITE[fold],)


def heldout_task_ids(fold: str) -> list[str]:
    """Every task id the fold holds out (whether or not it has demos)."""
    return [f"{s}/{i:02d}" for s in heldout_suites(fold) for i in range(10) if is_heldout(fold, f"{s}/{i:02d}")]


def describe(fold: str) -> str:
    if fold == "tasks":
        return f"held-out tasks ({TASKS_PER_SUITE} of each evaluation suite)"
    return f"held-out {FOLD_TO_SUITE[check_fold(fold)]}"
