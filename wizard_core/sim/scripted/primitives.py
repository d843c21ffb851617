"""Manipulation beyond pick and place: open and close a drawer (and move an object out of the
drawer's swing first), turn a stove knob, push a plate into a region from inside its rim."""

from __future__ import annotations

import numpy as np

from wizard_core.sim.scripted.grasp import Grasping
from wizard_core.sim.scripted.motion import CLOSE, OPEN, POS_SCALE
from wizard_core.sim.scripted.scene import Box, ExpertFailure, _rotation


class Primitives(Grasping):
    def target_box(self, target: str) -> tuple[Box, bool]:
        s = self.scene
        if target in self.scene.env.object_sites_dict:
            return s.site(target), True
        box = s.box(target)
        kind = s.kind(target)
        inside = any(k in kind for k in ("basket", "bowl", "tray"))
        if inside:  # aim into the container: its inner area, bottom
            return box, True
        return box, False

    def _open_drawer_for(self, target: str, obj: str | None = None) -> None:
        """A goal `In(obj, <cabinet>_<level>_region)` needs that drawer open (goals rarely say so).
        If `obj` stands where the opened drawer will be (it would then be under the drawer, or
        be shoved by it), `obj` is first moved to a free spot on the table."""
        if not any(f"_{lv}_region" in target for lv in ("top", "middle", "bottom")):
            return
        try:
            jname = self.drawer_joint(target)
            qpos, _, _ = self.scene.joint(jname)
        except ExpertFailure:
            return  # not a drawer (a shelf or caddy compartment)
        if qpos > -0.14:  # closed (LIBERO's Open() is qpos < -0.14 for these cabinets)
            if obj is not None:
                swing = self.drawer_swing(target)
                b = self.scene.box(obj)
                if swing(b.lo[:2], b.hi[:2]):
                    self.relocate(obj, swing)
            self.drawer(target, True)

    def drawer_swing(self, region: str, reach: float = 0.3, margin: float = 0.05):
        """Predicate on an xy footprint (lo, hi): does it meet the floor area that the drawer
        of `region` sweeps when opened (the cabinet's width, `reach` out of its face)?"""
        jname = self.drawer_joint(region)
        out, _, face = self.drawer_geometry(jname)
        side = np.array([-out[1], out[0]])
        cab = self.scene.box(jname.rsplit("_", 2)[0])  # <cabinet>_<level>_level -> <cabinet>
        lat = sorted([float(np.dot(cab.lo[:2], side)), float(np.dot(cab.hi[:2], side))])

        def meets(lo: np.ndarray, hi: np.ndarray) -> bool:
            corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
            a, s_ = corners @ out[:2], corners @ side
            return bool(a.max() > face - margin and a.min() < face + reach
                        and s_.max() > lat[0] - margin and s_.min() < lat[1] + margin)
        return meets

    def table_spot(self, name: str, blocked, x_range=(-0.2, 0.05), y_range=(-0.3, 0.3)) -> np.ndarray:
        """A free place on the table for `name` (its origin xy) within the hand's low reach and off
        the arm's path (x >= -0.2: nearer the robot the forearm sweeps it on the next move),
        clear of every other object and fixture and of `blocked`, nearest to where it stands."""
        sc = self.scene
        b = sc.box(name)
        here = sc.pos(name)[:2]
        off = b.center[:2] - here  # box centre relative to the origin
        half = b.size[:2] / 2 + 0.03
        others = [sc.box(o) for o in sc.env.objects_dict if o != name]
        others += [sc.box(f) for f in getattr(sc.env, "fixtures_dict", {})]
        best, best_d = None, np.inf
        for x in np.linspace(*x_range, 15):
            for y in np.linspace(*y_range, 25):
                c = np.array([x, y]) + off
                lo, hi = c - half, c + half
                if blocked(lo, hi) or any(np.all(lo < o.hi[:2]) and np.all(hi > o.lo[:2]) for o in others):
                    continue
                d = float(np.linalg.norm(np.array([x, y]) - here))
                if d < best_d:
                    best, best_d = np.array([x, y]), d
        if best is None:
            raise ExpertFailure(f"no free spot on the table for {name}")
        return best

    def relocate(self, name: str, blocked) -> None:
        """Move `name` to a free table spot outside `blocked`."""
        spot = self.table_spot(name, blocked)
        z = self.scene.box(name).lo[2]  # it rests on the table
        self.pick(name)
        self.place_on(Box(np.array([spot[0], spot[1], z - 0.01]), np.array([spot[0], spot[1], z])), False, spot)

    def drawer_joint(self, region: str) -> str:
        for level in ("top", "middle", "bottom"):
            if level in region:
                base = region.split(f"_{level}")[0]
                return f"{base}_{level}_level"
        raise ExpertFailure(f"cannot map {region!r} to a drawer joint")

    def drawer_geometry(self, jname: str):
        """(out direction, handle bar box, front face coordinate along out) of a drawer."""
        sc = self.scene
        _, axis, _ = sc.joint(jname)
        body = sc.m.jnt_bodyid[sc.mj.mj_name2id(sc.m, sc.mj.mjtObj.mjOBJ_JOINT, jname)]
        out = -axis / np.linalg.norm(axis)  # qpos decreases when opening: the drawer moves along -axis
        side = np.array([-out[1], out[0], 0.0])  # horizontal, across the drawer front
        boxes = [sc.geom_box([g]) for g in sc.geoms_of(body, collision_only=False)]
        along = [max(np.dot(b.lo, out), np.dot(b.hi, out)) for b in boxes]
        bar = boxes[int(np.argmax(along))]
        wide = [a for b, a in zip(boxes, along, strict=True) if abs(np.dot(b.size, side)) > 0.1]
        face = max(wide) if wide else min(np.dot(bar.lo, out), np.dot(bar.hi, out)) - 0.015
        return out, bar, face

    def drawer(self, region: str, open_: bool) -> None:
        jname = self.drawer_joint(region)
        out, bar, face = self.drawer_geometry(jname)
        c = bar.center
        z = c[2]
        yaw = float(np.arctan2(out[1], out[0])) - np.pi / 2  # fingers close along `out`
        yaw = self._wrap(yaw)
        if open_:
            # horizontal approach, fingers pointing into the cabinet and closing vertically on the
            # bar: a top-down grasp of a lower handle is blocked by the drawer above it
            k = np.cross([0.0, 0.0, 1.0], out)
            self.move([self.eef()[0], self.eef()[1], max(self.eef()[2], z + 0.1)], OPEN, tol=0.02)
            pre = c + out * 0.14
            self.move([pre[0], pre[1], max(self.eef()[2], z + 0.1)], OPEN, tol=0.02)
            self.tilt = _rotation(k, np.pi / 2)
            self.move([pre[0], pre[1], z], OPEN, tol=0.01)
            self.settle_rotation(OPEN)
            grip_at = c + out * 0.005
            self.move([grip_at[0], grip_at[1], z], OPEN, tol=0.006, speed=0.4)
            self.set_gripper(CLOSE, 15)
            pull = grip_at + out * 0.2
            self.move([pull[0], pull[1], z], CLOSE, tol=0.01, speed=0.3, max_steps=150)
            self.set_gripper(OPEN, 10)
            back = self.eef() + out * 0.08
            self.move([back[0], back[1], back[2]], OPEN, tol=0.02)
            self.tilt = None
            self.move([back[0], back[1], back[2] + 0.1], OPEN, tol=0.02)
            self.settle_rotation(OPEN)
        else:
            qpos, _, _ = self.scene.joint(jname)
            disp = -qpos  # how far it is open
            yaw = self._wrap(yaw + np.pi / 2)  # the hand's thin side leads (its wide side hits the cabinet)
            start = c + out * 0.06
            self.move([self.eef()[0], self.eef()[1], max(self.eef()[2], z + 0.12)], CLOSE, tol=0.02, yaw=yaw)
            self.move([start[0], start[1], z + 0.12], CLOSE, tol=0.01, yaw=yaw)
            self.move([start[0], start[1], z], CLOSE, tol=0.01, yaw=yaw)
            push = c - out * (disp + 0.05)  # LIBERO's Close() wants qpos > 0: push past flush
            self.move([push[0], push[1], z], CLOSE, tol=0.01, speed=0.5, max_steps=150, yaw=yaw)
            for _ in range(10):
                if self.scene.joint(jname)[0] > 0.001:
                    break
                self.act(-out * 0.03, CLOSE, yaw)
            self.move(self.eef() + out * 0.06 + np.array([0, 0, 0.08]), CLOSE, tol=0.02, yaw=yaw)

    def turn_on(self, stove: str, on_at: float = 0.5) -> None:
        """Turn the knob (a hinge about world z, on at qpos >= 0.5): pinch its bar right over the
        hinge, then turn the wrist (the knob turns with the fingers, about its own axis)."""
        jname = f"{stove}_button"
        _, axis, anchor = self.scene.joint(jname)
        bid = self.scene.body_id(jname)
        boxes = [self.scene.geom_box([g]) for g in self.scene.geoms_of(bid, collision_only=False)]
        base_top = min(b.hi[2] for b in boxes)
        bar_boxes = [b for b in boxes if b.hi[2] > base_top + 0.015] or boxes
        bar = Box(np.min([b.lo for b in bar_boxes], 0), np.max([b.hi for b in bar_boxes], 0))
        yaw0 = 0.0 if bar.size[0] >= bar.size[1] else np.pi / 2  # fingers close across the bar
        sgn = 1.0 if axis[2] >= 0 else -1.0  # +qpos = counter-clockwise about +z
        z = bar.hi[2] - 0.012
        up = max(self.eef()[2], bar.hi[2] + 0.08)
        self.move([self.eef()[0], self.eef()[1], up], OPEN, tol=0.02, yaw=yaw0)
        self.move([anchor[0], anchor[1], up], OPEN, tol=0.008, yaw=yaw0)
        self.move([anchor[0], anchor[1], z], OPEN, tol=0.006, speed=0.5, yaw=yaw0)
        self.set_gripper(CLOSE, 14, yaw=yaw0)
        yaw = yaw0
        for _ in range(20):
            if self.scene.joint(jname)[0] >= on_at + 0.15:
                break
            yaw += sgn * 0.1
            self.hold(3, CLOSE, yaw=yaw)
        self.set_gripper(OPEN, 10, yaw=yaw)
        self.move(self.eef() + np.array([0, 0, 0.08]), OPEN, tol=0.02, yaw=yaw)

    def push_to(self, name: str, region: str) -> None:
        """Push a plate into a region from inside its rim: the closed hand goes down into the
        plate near its centre and moves toward the goal, driving the far inner rim; closed-loop
        on the plate's origin. (A push from behind the plate needs the hand beyond it, out of
        reach, and its arm sweeps over whatever stands between robot and plate.)"""
        goal = self.scene.site(region).center[:2]
        obj = self.scene.box(name)
        z = obj.lo[2] + 0.01
        radius = 0.5 * min(obj.size[0], obj.size[1])
        yaw = None
        for _ in range(3):  # the fingers may ride over the rim: go back in and push on
            c = self.scene.pos(name)[:2]
            if np.linalg.norm(goal - c) < 0.012:
                break
            u = (goal - c) / np.linalg.norm(goal - c)
            entry = c - u * 0.02  # a short run-up before the fingers meet the rim
            # fingers close across the push: the hand's wide side lies along the push, so its
            # narrow side passes beside the plate's neighbours (a cabinet beside it blocked yaw 0)
            yaw = self._wrap(float(np.arctan2(u[1], u[0])))
            up = max(self.eef()[2], obj.hi[2] + 0.1)
            self.move([self.eef()[0], self.eef()[1], up], CLOSE, tol=0.02, yaw=yaw)
            self.move([entry[0], entry[1], up], CLOSE, tol=0.01, yaw=yaw)
            self.move([entry[0], entry[1], z], CLOSE, tol=0.008, speed=0.5, yaw=yaw)
            for _ in range(200):
                p = self.scene.pos(name)[:2]
                e = goal - p
                if np.linalg.norm(e) < 0.012 or np.linalg.norm(self.eef()[:2] - p) > radius:
                    break
                step = e / np.linalg.norm(e) * POS_SCALE * 0.3
                self.act(np.array([step[0], step[1], z - self.eef()[2]]), CLOSE, yaw)
        self.move(self.eef() + np.array([0, 0, 0.1]), CLOSE, tol=0.02, yaw=yaw)

