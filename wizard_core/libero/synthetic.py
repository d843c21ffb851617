"""Synthetic tasks: new goals in an evaluation suite's own scene, for meta-training only.

An evaluation suite has ten tasks, so a meta-network of the `tasks` fold learns each suite's
mapping from evidence to adapter on eight. A synthetic suite adds tasks in the same scene:
LIBERO-Goal's ten tasks share one scene (the same fixtures, objects and init regions; only the
language, the objects of interest and the goal differ), so a new task is that scene's BDDL with
another goal the scripted expert can reach, worded in the suite's own vocabulary.

Rules, tested (`tests/test_synthetic.py`):
- no synthetic goal contains an official goal of its parent suite (no official task, whole or as
  a sub-goal, is ever demonstrated in a synthetic task);
- every prompt is new to its parent suite, and uses only words of LIBERO's own prompts (the
  tokenizer is unchanged);
- a synthetic task has no official init states: it is recorded from fresh layouts and never
  evaluated (`wizard_core.io.folds.is_scored`).

The BDDL files are written, from the installed LIBERO's template, under the project's LIBERO
config folder (`synthetic/<suite>/`), rewritten whenever their text differs.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from wizard_core.io.atomic import atomic_write_text


@dataclass(frozen=True)
class SyntheticTask:
    language: str
    goal: tuple[str, ...]  # BDDL goal predicates, e.g. "(On cream_cheese_1 plate_1)"
    objects: tuple[str, ...]  # the objects of interest


# libero_goal_syn: LIBERO-Goal's scene (template: the parent's task `TEMPLATE`)
CATALOGUE: dict[str, tuple[int, tuple[SyntheticTask, ...]]] = {
    "libero_goal_syn": (8, (
        SyntheticTask("put the cream cheese on the plate", ("(On cream_cheese_1 plate_1)",),
                      ("cream_cheese_1", "plate_1")),
        SyntheticTask("put the cream cheese on the stove", ("(On cream_cheese_1 flat_stove_1_cook_region)",),
                      ("cream_cheese_1", "flat_stove_1")),
        SyntheticTask("put the cream cheese on top of the cabinet", ("(On cream_cheese_1 wooden_cabinet_1_top_side)",),
                      ("cream_cheese_1", "wooden_cabinet_1")),
        SyntheticTask("open the top drawer and put the cream cheese inside",
                      ("(In cream_cheese_1 wooden_cabinet_1_top_region)",), ("cream_cheese_1", "wooden_cabinet_1")),
        SyntheticTask("open the top drawer of the cabinet", ("(Open wooden_cabinet_1_top_region)",),
                      ("wooden_cabinet_1",)),
        SyntheticTask("put the bowl in front of the stove", ("(On akita_black_bowl_1 main_table_stove_front_region)",),
                      ("akita_black_bowl_1",)),
        SyntheticTask("put the wine bottle on the stove", ("(On wine_bottle_1 flat_stove_1_cook_region)",),
                      ("wine_bottle_1", "flat_stove_1")),
        SyntheticTask("put the wine bottle on the plate", ("(On wine_bottle_1 plate_1)",),
                      ("wine_bottle_1", "plate_1")),
        SyntheticTask("open the middle drawer and put the bowl inside",
                      ("(In akita_black_bowl_1 wooden_cabinet_1_middle_region)",),
                      ("akita_black_bowl_1", "wooden_cabinet_1")),
        SyntheticTask("put the cream cheese in front of the stove",
                      ("(On cream_cheese_1 main_table_stove_front_region)",), ("cream_cheese_1",)),
        SyntheticTask("put the wine bottle in front of the stove",
                      ("(On wine_bottle_1 main_table_stove_front_region)",), ("wine_bottle_1",)),
        SyntheticTask("open the middle drawer and put the cream cheese inside",
                      ("(In cream_cheese_1 wooden_cabinet_1_middle_region)",), ("cream_cheese_1", "wooden_cabinet_1")),
    )),
}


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
    `official`: the parent suite's TaskInfos (the template is one of them)."""
    template_index, tasks = CATALOGUE[suite]
    template = official[template_index].bddl_file.read_text()
    out = []
    for i, t in enumerate(tasks):
        path = folder / suite / f"{i:02d}_{t.language.replace(' ', '_')}.bddl"
        text = bddl_text(template, t)
        if not path.is_file() or path.read_text() != text:
            atomic_write_text(path, text)
        out.append((i, t, path))
    return out
