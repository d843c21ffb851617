"""Synthetic tasks' BDDL files: each task of the catalogue (`wizard_core/io/synthetic_catalogue.py`)
is its template's BDDL problem with the task's language, objects of interest and goal.

Rules, tested (`tests/test_synthetic.py`):
- no synthetic goal contains an official goal of its parent suite (no official task, whole or as
  a sub-goal, is ever demonstrated in a synthetic task), and none holds at the start: its
  objects are not already in place and its destination is free;
- every prompt is new to its parent suite, and uses only words of LIBERO's own prompts (the
  tokenizer is unchanged);
- the scene is byte-equal to exactly the official tasks that `scene_tasks` names;
- a synthetic task has no official init states: it is recorded from fresh layouts and never
  evaluated (`wizard_core.io.folds.is_scored`).

The BDDL files are written, from the installed LIBERO's templates, under the project's LIBERO
config folder (`synthetic/<suite>/`), rewritten whenever their text differs.
"""

from __future__ import annotations

import re
from pathlib import Path

from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.synthetic_catalogue import CATALOGUE, SyntheticTask

__all__ = ["CATALOGUE", "SyntheticTask", "bddl_text", "goal_predicates", "synthetic_tasks"]


def goal_predicates(bddl_text: str) -> frozenset[str]:
    """The goal's predicates of a BDDL problem, normalised ("(on a b)")."""
    m = re.search(r"\(:goal\s*\(And(.*?)\)\s*\)\s*\)\s*$", bddl_text, flags=re.S | re.I)
    if not m:
        raise ValueError("BDDL text has no (:goal (And ...)) block")
    return frozenset(" ".join(p.lower().split()) for p in re.findall(r"\([^()]*\)", m.group(1)))


def bddl_text(template: str, task: SyntheticTask) -> str:
    """The template problem with `task`'s language, objects of interest and goal."""
    out, n = re.subn(r"\(:language [^)]*\)", f"(:language {task.language})", template, count=1)
    out, k = re.subn(r"\(:obj_of_interest.*?\)", "(:obj_of_interest\n    " + "\n    ".join(task.objects) + "\n  )",
                     out, count=1, flags=re.S)
    out, g = re.subn(r"\(:goal.*$", "(:goal\n    (And " + " ".join(task.goal) + ")\n  )\n\n)\n", out, count=1, flags=re.S)
    if (n, k, g) != (1, 1, 1):
        raise ValueError("BDDL template lacks a (:language), (:obj_of_interest) or (:goal) block")
    return out


def synthetic_tasks(suite: str, official: tuple, folder: Path) -> list[tuple[int, SyntheticTask, Path]]:
    """(index, task, BDDL path) of a synthetic suite, its BDDL files written under `folder`;
    `official`: the parent suite's TaskInfos (the templates are among them)."""
    out = []
    for i, t in enumerate(CATALOGUE[suite].tasks):
        path = folder / suite / f"{i:02d}_{t.language.replace(' ', '_')}.bddl"
        text = bddl_text(official[t.template].bddl_file.read_text(), t)
        if not path.is_file() or path.read_text() != text:
            atomic_write_text(path, text)
        out.append((i, t, path))
    return out
