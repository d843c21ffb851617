"""The folds: what each holds out, the recorded `tasks` fold, and the guards downstream."""

from __future__ import annotations

import random

import pytest

from wizard_core.io import folds


def test_tasks_fold_is_the_recorded_seeded_draw():
    assert folds.TASKS_FOLD == {"libero_spatial": (0, 8), "libero_object": (5, 8), "libero_goal": (1, 9),
                                "libero_10": (2, 3)}
    for s, chosen in folds.TASKS_FOLD.items():  # recomputable from the seed alone
        assert chosen == tuple(sorted(random.Random(f"tasks-fold:{folds.TASKS_FOLD_SEED}:{s}").sample(range(10), 2)))


def test_what_each_fold_holds_out():
    assert folds.is_heldout("goal", "libero_goal/03") and not folds.is_heldout("goal", "libero_10/03")
    assert folds.is_heldout("tasks", "libero_goal/09") and not folds.is_heldout("tasks", "libero_goal/03")
    assert not folds.is_heldout("tasks", "libero_90/00")  # the pretraining suite is never an evaluation task
    held = folds.heldout_task_ids("tasks")
    assert len(held) == 8 and {t.split("/")[0] for t in held} == set(folds.EVAL_SUITES)
    assert folds.heldout_task_ids("10") == [f"libero_10/{i:02d}" for i in range(10)]
    with pytest.raises(folds.FoldError, match="unknown fold 'kitchen'"):
        folds.is_heldout("kitchen", "libero_goal/00")


def test_tasks_fold_report_columns():
    from wizard_core.evaluate.report import table_columns

    assert [c for c, _ in table_columns("goal")] == [f"T{i}" for i in range(1, 11)]
    cols = table_columns("tasks")
    assert [t for _, t in cols] == folds.heldout_task_ids("tasks") and cols[0][0] == "spatial/00"
