"""The synthetic suites' catalogue: new goals in an evaluation suite's own scenes, for
meta-training only (their BDDL files: `wizard_core/libero/synthetic.py`).

An evaluation suite has ten tasks, so a meta-network of the `tasks` fold learns each suite's
mapping from evidence to adapter on eight. A synthetic suite adds tasks in the same scenes: a
new task is one official task's BDDL problem (its template: fixtures, objects, init regions)
with another goal that the scripted expert reaches, worded in the suite's own vocabulary.
- libero_goal_syn: LIBERO-Goal's ten tasks share one scene (only the language, the objects of
  interest and the goal differ), so its tasks use that scene with other goals.
- libero_spatial_syn: LIBERO-Spatial's ten tasks share one goal (the black bowl on the plate)
  over ten layouts, so its tasks keep a layout and its bowl and change the destination (the
  cookie box, the ramekin, the stove).

A synthetic task shares its scene with the official tasks `scene_tasks` names (all of
LIBERO-Goal; in LIBERO-Spatial only its template), and counts as held out wherever all of those
are (`wizard_core.io.folds.is_heldout`): a layout that only held-out tasks have never trains.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SyntheticTask:
    language: str
    goal: tuple[str, ...]  # BDDL goal predicates, e.g. "(On cream_cheese_1 plate_1)"
    objects: tuple[str, ...]  # the objects of interest
    template: int  # the parent suite's task whose BDDL problem it reuses


@dataclass(frozen=True)
class SyntheticSuite:
    parent: str  # the evaluation suite whose scenes it uses
    shared_scene: bool  # True: all the parent's tasks share one scene; False: each task its own layout
    tasks: tuple[SyntheticTask, ...]


def _goal(language: str, goal: tuple[str, ...], objects: tuple[str, ...]) -> SyntheticTask:
    return SyntheticTask(language, goal, objects, template=8)  # any task: LIBERO-Goal has one scene


# LIBERO-Spatial's layouts by task, as its prompts say where the black bowl stands
_SPATIAL_LAYOUTS = ("between the plate and the ramekin", "next to the ramekin", "from table center",
                    "on the cookie box", "in the top drawer of the wooden cabinet", "on the ramekin",
                    "next to the cookie box", "on the stove", "next to the plate", "on the wooden cabinet")
_SPATIAL_PLACES = {"the cookie box": ("cookies_1", "cookies_1"),  # words: (goal target, object of interest)
                   "the ramekin": ("glazed_rim_porcelain_ramekin_1", "glazed_rim_porcelain_ramekin_1"),
                   "the stove": ("flat_stove_1_cook_region", "flat_stove_1")}
# (layout, destination) pairs whose destination is free at the start (neither bowl on it) and that the
# scripted expert reaches reliably: not from layout 4 (the bowl in the top drawer) nor 7 (on the stove),
# nor from layout 9 (on the wooden cabinet) to the ramekin
_SPATIAL_TASKS = ((0, "the cookie box"), (0, "the ramekin"), (0, "the stove"), (1, "the cookie box"),
                  (1, "the ramekin"), (1, "the stove"), (2, "the cookie box"), (2, "the ramekin"),
                  (2, "the stove"), (3, "the ramekin"), (3, "the stove"), (5, "the stove"), (6, "the cookie box"),
                  (6, "the ramekin"), (8, "the cookie box"), (8, "the ramekin"), (8, "the stove"),
                  (9, "the cookie box"))


def _spatial(layout: int, place: str) -> SyntheticTask:
    target, obj = _SPATIAL_PLACES[place]
    return SyntheticTask(f"pick up the black bowl {_SPATIAL_LAYOUTS[layout]} and place it on {place}",
                         (f"(On akita_black_bowl_1 {target})",), ("akita_black_bowl_1", obj), template=layout)


CATALOGUE: dict[str, SyntheticSuite] = {
    "libero_goal_syn": SyntheticSuite("libero_goal", True, (
        _goal("put the cream cheese on the plate", ("(On cream_cheese_1 plate_1)",),
              ("cream_cheese_1", "plate_1")),
        _goal("put the cream cheese on the stove", ("(On cream_cheese_1 flat_stove_1_cook_region)",),
              ("cream_cheese_1", "flat_stove_1")),
        _goal("put the cream cheese on top of the cabinet", ("(On cream_cheese_1 wooden_cabinet_1_top_side)",),
              ("cream_cheese_1", "wooden_cabinet_1")),
        _goal("open the top drawer and put the cream cheese inside",
              ("(In cream_cheese_1 wooden_cabinet_1_top_region)",), ("cream_cheese_1", "wooden_cabinet_1")),
        _goal("open the top drawer of the cabinet", ("(Open wooden_cabinet_1_top_region)",),
              ("wooden_cabinet_1",)),
        _goal("put the bowl in front of the stove", ("(On akita_black_bowl_1 main_table_stove_front_region)",),
              ("akita_black_bowl_1",)),
        _goal("put the wine bottle on the stove", ("(On wine_bottle_1 flat_stove_1_cook_region)",),
              ("wine_bottle_1", "flat_stove_1")),
        _goal("put the wine bottle on the plate", ("(On wine_bottle_1 plate_1)",),
              ("wine_bottle_1", "plate_1")),
        _goal("open the middle drawer and put the bowl inside",
              ("(In akita_black_bowl_1 wooden_cabinet_1_middle_region)",),
              ("akita_black_bowl_1", "wooden_cabinet_1")),
        _goal("put the cream cheese in front of the stove",
              ("(On cream_cheese_1 main_table_stove_front_region)",), ("cream_cheese_1",)),
        _goal("put the wine bottle in front of the stove",
              ("(On wine_bottle_1 main_table_stove_front_region)",), ("wine_bottle_1",)),
        _goal("open the middle drawer and put the cream cheese inside",
              ("(In cream_cheese_1 wooden_cabinet_1_middle_region)",), ("cream_cheese_1", "wooden_cabinet_1")),
        _goal("open the top drawer and put the wine bottle inside",
              ("(In wine_bottle_1 wooden_cabinet_1_top_region)",), ("wine_bottle_1", "wooden_cabinet_1")),
        _goal("put the cream cheese on the plate and put the wine bottle on the stove",
              ("(On cream_cheese_1 plate_1)", "(On wine_bottle_1 flat_stove_1_cook_region)"),
              ("cream_cheese_1", "plate_1", "wine_bottle_1", "flat_stove_1")),
        _goal("put the wine bottle on the plate and put the cream cheese on the stove",
              ("(On wine_bottle_1 plate_1)", "(On cream_cheese_1 flat_stove_1_cook_region)"),
              ("wine_bottle_1", "plate_1", "cream_cheese_1", "flat_stove_1")),
        _goal("put the wine bottle in front of the stove and put the cream cheese on the plate",
              ("(On wine_bottle_1 main_table_stove_front_region)", "(On cream_cheese_1 plate_1)"),
              ("wine_bottle_1", "cream_cheese_1", "plate_1")),
        _goal("put the cream cheese on top of the cabinet and put the wine bottle on the plate",
              ("(On cream_cheese_1 wooden_cabinet_1_top_side)", "(On wine_bottle_1 plate_1)"),
              ("cream_cheese_1", "wooden_cabinet_1", "wine_bottle_1", "plate_1")),
        _goal("open the top drawer and put the cream cheese on the stove",
              ("(Open wooden_cabinet_1_top_region)", "(On cream_cheese_1 flat_stove_1_cook_region)"),
              ("wooden_cabinet_1", "cream_cheese_1", "flat_stove_1")),
        _goal("put the cream cheese on the stove and put the bowl in front of the stove",
              ("(On cream_cheese_1 flat_stove_1_cook_region)", "(On akita_black_bowl_1 main_table_stove_front_region)"),
              ("cream_cheese_1", "flat_stove_1", "akita_black_bowl_1")),
        _goal("put the wine bottle on the stove and put the cream cheese in front of the stove",
              ("(On wine_bottle_1 flat_stove_1_cook_region)", "(On cream_cheese_1 main_table_stove_front_region)"),
              ("wine_bottle_1", "flat_stove_1", "cream_cheese_1")),
    )),
    "libero_spatial_syn": SyntheticSuite("libero_spatial", False, tuple(_spatial(i, p) for i, p in _SPATIAL_TASKS)),
}


def scene_tasks(task_id: str) -> tuple[str, ...]:
    """The official tasks whose scene the synthetic task `task_id` ("<suite>/<NN>") shares."""
    suite, nn_ = task_id.split("/")
    s = CATALOGUE[suite]
    shared = range(10) if s.shared_scene else (s.tasks[int(nn_)].template,)
    return tuple(f"{s.parent}/{i:02d}" for i in shared)
