"""The scripted expert: a task's BDDL goal becomes a sequence of primitives (drawers opened
first, closed last), executed closed-loop on state; `run` plays one episode and returns its trace."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from wizard_core.sim.scripted.grasp import Dropped
from wizard_core.sim.scripted.motion import OPEN, Trace, _Solved
from wizard_core.sim.scripted.primitives import Primitives
from wizard_core.sim.scripted.scene import ExpertFailure


class ScriptedExpert(Primitives):
    """Plans and executes one episode of a task in `sim` (physics only)."""

    def plan(self, goal: list[list[str]]) -> Iterator[tuple]:
        steps = []
        for pred in goal:
            kind = pred[0].lower()
            if kind in ("on", "in"):
                steps.append(("put", pred[1], pred[2], kind))
            elif kind == "open":
                steps.append(("open", pred[1]))
            elif kind == "close":
                steps.append(("close", pred[1]))
            elif kind == "turnon":
                steps.append(("turnon", pred[1]))
            else:
                raise ExpertFailure(f"unsupported goal predicate {pred}")
        # a drawer is opened before something goes into it, and closed after
        opens = [s for s in steps if s[0] == "open"]
        closes = [s for s in steps if s[0] == "close"]
        rest = [s for s in steps if s[0] not in ("open", "close")]
        return iter(opens + rest + closes)

    def execute(self, step: tuple) -> None:
        op = step[0]
        if op == "put":
            obj, target = step[1], step[2]
            kind = self.scene.kind(obj)
            if target in self.scene.env.object_sites_dict and "plate" in kind:
                self.push_to(obj, target)
                return
            self._open_drawer_for(target, obj)
            for attempt in range(2):
                box, inside = self.target_box(target)
                self.pick(obj)
                if target not in self.scene.env.object_sites_dict:
                    xy = self.scene.pos(target)[:2]
                else:  # a second object On() a region goes beside the first; In() a container: the middle
                    xy = self.free_spot(obj, box) if step[3] == "on" else None
                try:
                    self.place_on(box, inside, xy)
                    break
                except Dropped:
                    if attempt:
                        raise
                    self.set_gripper(OPEN, 10)
        elif op == "open":
            self.drawer(step[1], True)
        elif op == "close":
            self.drawer(step[1], False)
        elif op == "turnon":
            self.turn_on(step[1])

    def run(self, init_state=None, seed: int | None = None, noise_seed: int | None = None) -> Trace:
        """One episode from `init_state` or the env's reset seeded by `seed`; the action noise
        is seeded by `noise_seed` (default: `seed`), so one layout can yield many noisy demos."""
        import robosuite.utils.transform_utils as T

        self.trace = Trace()
        ns = noise_seed if noise_seed is not None else seed
        self.rng = np.random.default_rng([0x5EED, ns if ns is not None else 0])
        self.obs = self.sim.reset(init_state=init_state, seed=seed)
        self.ref_rot = T.quat2mat(self.obs["robot0_eef_quat"])
        self.tilt = None
        self._held = None
        self.grip = OPEN
        goal = self.scene.env.parsed_problem["goal_state"]
        try:
            for step in self.plan(goal):
                self.execute(step)
            for _ in range(20):  # let things settle; success is checked by the env
                if self.sim.success():
                    break
                self.hold(1)
            self.trace.success = self.sim.success()
            self.trace.reason = "success" if self.trace.success else "goal not reached"
        except _Solved:
            self.trace.success, self.trace.reason = True, "success"
        except ExpertFailure as e:
            self.trace.success = self.sim.success()
            self.trace.reason = "success" if self.trace.success else str(e)
        return self.trace
