"""Grasping and placing: top-down grasp candidates (bowls by the rim on the side with most
clearance, books across their thickness), pick with a retry, place on an object or a region,
into a container, or into a narrow slot (a book into a caddy compartment)."""

from __future__ import annotations

import numpy as np

from wizard_core.sim.scripted.motion import CLOSE, OPEN, Motion
from wizard_core.sim.scripted.scene import Box, ExpertFailure, _rotation


class Dropped(ExpertFailure):
    """The held object slipped out of the hand in transit (the put is retried once)."""



class Grasping(Motion):
    def grasp_points(self, name: str) -> list[tuple[np.ndarray, float | None]]:
        """Top-down grasp candidates (point, gripper yaw), best first."""
        b = self.scene.box(name)
        kind = self.scene.kind(name)
        c = b.center.copy()
        if "bowl" in kind or "ramekin" in kind or "mug" in kind:  # hollow: pinch the rim
            # grasp the rim on the side with most clearance from other objects
            r = 0.5 * min(b.size[0], b.size[1])
            z = b.hi[2] - 0.012
            bid = self.scene.body_id(name)
            # held by the far rim, the hand ends up beyond the bowl at the place pose: at the edge
            # of the arm's reach (elbow straight) it stalls short of the target
            away = c[:2] - self.scene.pos("robot0_base")[:2]
            away /= max(np.linalg.norm(away), 1e-6)
            cands = []
            for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
                radial = np.array([np.cos(ang), np.sin(ang)])
                p = c[:2] + (r - 0.012) * radial
                gap = min([np.linalg.norm(p - self.scene.pos(o)[:2]) for o in self.scene.env.objects_dict
                           if o != name] + [1.0])
                # the hand comes straight down: the corridor above both fingers must be free
                # (an open drawer or a shelf above the bowl blocks it)
                across = np.array([-radial[1], radial[0]])
                foot = [p + a * radial + b * across for a in (-0.1, -0.05, 0.0, 0.05, 0.1) for b in (-0.065, 0.0, 0.065)]
                score = min(gap, 0.12)  # beyond 12 cm of clearance, sides are equally free ...
                score -= 0.02 * float(np.dot(radial, away))  # ... and the side facing the robot wins
                if not all(self.scene.corridor_clear(np.array([*q, z]), 0.3, bid) for q in foot):
                    score -= 10.0
                cands.append((score, p, ang))
            cands.sort(key=lambda c: -c[0])
            # fingers close along world y at yaw 0: yaw = angle - 90 deg pinches the rim radially
            return [(np.array([p[0], p[1], z]), self._wrap(ang - np.pi / 2)) for _, p, ang in cands]
        height = b.size[2]
        # deep enough that the palm stays clear of the top (tall cartons wedge in the hand)
        deep = any(k in kind for k in ("milk", "juice"))  # cartons: keep the palm off the top
        z = b.hi[2] - (0.05 if deep and height > 0.08 else min(0.03, 0.45 * height))
        yaw = None
        thin = self.scene.flat_axis(name)
        if thin is not None:  # a book: the fingers close across its thickness
            yaw = self._wrap(thin - np.pi / 2)
        elif b.size[1] > b.size[0] * 1.3:  # long along y: close fingers across x
            yaw = np.pi / 2
        return [(np.array([c[0], c[1], max(z, b.lo[2] + 0.01)]), yaw)]


    def pick(self, name: str, tries: int = 2) -> None:
        """Grasp `name` from above; a missed grasp is retried from the next candidate (fresh
        candidates: the miss may have moved the object)."""
        for attempt in range(tries):
            cands = self.grasp_points(name)
            p, yaw = cands[min(attempt, len(cands) - 1)]
            safe = max(self.eef()[2], p[2] + 0.12)
            self.move([self.eef()[0], self.eef()[1], safe], OPEN, tol=0.02, yaw=yaw)
            self.move([p[0], p[1], safe], OPEN, tol=0.01, yaw=yaw)
            self.move([p[0], p[1], p[2] + 0.04], OPEN, tol=0.008, yaw=yaw)
            self.move(p, OPEN, tol=0.006, speed=0.5, yaw=yaw)
            z0 = self.scene.pos(name)[2]
            self.set_gripper(CLOSE, 14, yaw=yaw)
            self.move([p[0], p[1], p[2] + 0.15], CLOSE, tol=0.01, speed=0.8, yaw=yaw)
            # held: the fingers stopped apart, or the object came up with them (a thin bowl rim
            # leaves the fingers almost closed)
            if self.finger_gap() >= 0.004 or self.scene.pos(name)[2] > z0 + 0.05:
                self._held, self._held_yaw = name, yaw
                return
            self.set_gripper(OPEN, 10, yaw=yaw)
        raise ExpertFailure(f"grasp of {name} missed")

    def place_on(self, target_box: Box, inside: bool = False, target_xy: np.ndarray | None = None) -> None:
        name = self._held
        held = self.scene.box(name)
        below = self.eef()[2] - held.lo[2]  # from the gripper down to the object's bottom
        top = target_box.lo[2] + 0.01 if inside else target_box.hi[2]
        z = top + below + (0.03 if inside else 0.015)
        # carry the object's bottom over the target's top (a tall carton swept into a basket's
        # rim shoves the basket away)
        safe = max(self.eef()[2], z + 0.06, target_box.hi[2] + below + 0.03)
        yaw = self._held_yaw
        # LIBERO's On() compares body origins (within 3 cm): align the held body's origin with the
        # target's, compensating where the object hangs off-centre (a bowl held by the rim)
        off = self.scene.pos(name)[:2] - self.eef()[:2]
        c = target_box.center.copy()
        if target_xy is not None:
            c[:2] = target_xy
        self.move([self.eef()[0], self.eef()[1], safe], CLOSE, tol=0.02, yaw=yaw)
        slot = self._into_slot(name, target_box, yaw) if inside else None
        if slot is not None:  # a book into a caddy compartment: aim its box, lower to the floor
            yaw, c, z = slot
            off = self.scene.pos(name)[:2] - self.eef()[:2]  # turned in the hand
        c[:2] -= off
        self.move([c[0], c[1], safe], CLOSE, tol=0.01, yaw=yaw)
        if self.scene.pos(name)[2] < self.eef()[2] - below - 0.1:  # slipped out on the way
            self._held = None
            raise Dropped(f"{name} dropped while carried")
        # the object may have swung in the hand on the way: re-aim its origin once it hangs still
        self.hold(4, CLOSE, yaw=yaw)
        drift = (self.scene.pos(name)[:2] - self.eef()[:2]) - off
        if slot is not None:  # a slot leaves millimetres: aim the object itself, closed-loop
            goal = c[:2] + off
            for _ in range(4):
                e = goal - self.scene.pos(name)[:2]
                if np.linalg.norm(e) < 0.003:
                    break
                self.move([*(self.eef()[:2] + e), safe], CLOSE, tol=0.002, speed=0.3, yaw=yaw)
                self.hold(3, CLOSE, yaw=yaw)
            c[:2] = self.eef()[:2]
        elif np.linalg.norm(drift) > 0.008:
            c[:2] -= drift
            self.move([c[0], c[1], safe], CLOSE, tol=0.006, speed=0.5, yaw=yaw)
        self.move([c[0], c[1], z], CLOSE, tol=0.01, speed=0.5 if slot is None else 0.3, yaw=yaw)
        self.set_gripper(OPEN, 20, yaw=yaw)  # let go fully before moving (tall objects cling)
        # back out along the hand's axis (tilted, straight up would drag a leaning book upright)
        up = np.array([0.0, 0.0, 1.0]) if self.tilt is None else -self.reference(yaw)[:, 2]
        self.move(self.eef() + 0.05 * up, OPEN, tol=0.01, speed=0.3, yaw=yaw)
        self.move([c[0], c[1], safe], OPEN, tol=0.02, yaw=yaw)
        self._held = None
        self.tilt = None

    def _into_slot(self, name: str, region: Box, yaw: float | None):
        """A flat object going into a narrow region (a book into a caddy compartment): turned in
        the hand, up in the air, until its thin axis lies along the region's narrow side. Where
        the region starts above the height at which the upright object's origin would rest on
        the floor below (the caddy's raised back compartment, measured: 3.4 mm short), the hand
        also tips it away from the robot (0.4 rad) so that it comes to rest leaning on the far wall,
        its origin raised above the region's floor.
        Returns (yaw, where the origin goes, gripper height at release), or None."""
        s = self.scene
        thin = s.flat_axis(name)
        w = region.size[:2]
        if thin is None or min(w) > 0.7 * max(w):
            return None
        narrow = 0 if w[0] < w[1] else 1
        yaw = (0.0 if yaw is None else yaw) + self._wrap((0.0 if narrow == 0 else np.pi / 2) - thin)
        held = s.box(name)
        rest = s.pos(name)[2] - held.lo[2]  # the origin's height above the object's bottom
        floor = s.surface_below(region.center, s.body_id(name))
        u = np.zeros(3)
        u[narrow] = np.sign(region.center[narrow] - s.pos("robot0_base")[narrow]) or 1.0
        lean = floor + rest < region.lo[2] - 0.01 + 0.002  # LIBERO's In() allows 1 cm below
        if lean:  # 0.4 rad: at 0.3 the origin rests 1 mm lower (0.903 against In()'s 0.902)
            # the tilt is applied before the yaw turn: its axis is given in the un-turned frame
            self.tilt = _rotation(_rotation([0, 0, 1], -yaw) @ np.cross([0, 0, 1], u), 0.4)
        self.settle_rotation(CLOSE, yaw, max_steps=60)
        held = s.box(name)  # in the new orientation
        o = s.pos(name)
        target = region.center.copy()  # where the origin goes: the box's centre over the region's ...
        target[:2] = o[:2] + region.center[:2] - held.center[:2]
        if lean:  # ... leaning, its low corner just inside the near wall
            target[narrow] = o[narrow] + (region.lo[narrow] + 0.004 - held.lo[narrow] if u[narrow] > 0
                                          else region.hi[narrow] - 0.004 - held.hi[narrow])
        z = floor + (self.eef()[2] - held.lo[2]) - 0.005  # pressed onto the floor: stalls there
        return yaw, target, z

    def free_spot(self, name: str, region: Box, margin: float = 0.035) -> np.ndarray | None:
        """Where in a region to put `name`: its centre, or, when other objects already stand in
        it (the second moka pot on the stove), the point of the region farthest from them."""
        others = [self.scene.pos(o)[:2] for o in self.scene.env.objects_dict if o != name]
        inside = [q for q in others if np.all(q >= region.lo[:2]) and np.all(q <= region.hi[:2])]
        if not inside:
            return None
        lo, hi = region.lo[:2] + margin, region.hi[:2] - margin
        hi = np.maximum(hi, lo)
        grid = [np.array([x, y]) for x in np.linspace(lo[0], hi[0], 7) for y in np.linspace(lo[1], hi[1], 7)]
        return max(grid, key=lambda g: min(np.linalg.norm(g - q) for q in inside))
