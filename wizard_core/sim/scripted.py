"""A scripted LIBERO expert on privileged simulator state, driven by each task's BDDL goal.

It reads object poses and bounding boxes, site regions and articulation joints from MuJoCo and
emits OSC_POSE delta actions (7-D, the policy's action space). Primitives: top-down pick
(bowls by the rim on the side with most clearance), place on an object / into a region,
push a plate (from inside its rim), move an object out of a drawer's way, open / close a
drawer, turn a stove knob; compound goals run their
primitives in sequence. The expert is closed-loop on state; the demo it yields is the action
sequence, which replays deterministically from the same initial state.

`action_noise` > 0 records DART-style demonstrations (Laskey et al., 2017): each executed action
is the expert's plus seeded Gaussian noise on its six arm dimensions, while the label kept for
training is the expert's own action at the perturbed state. The demos then visit states beside
the nominal path and show the correction back, which a policy trained on them needs when its
own small errors compound in closed loop.

These demonstrations are scripted, not human: datasets made from them are labelled so.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from wizard_core.sim.env import LiberoSim

OPEN, CLOSE = -1.0, 1.0
POS_SCALE = 0.05  # OSC_POSE: action 1 -> 5 cm
ROT_SCALE = 0.5  # action 1 -> 0.5 rad


class ExpertFailure(RuntimeError):
    pass


class Dropped(ExpertFailure):
    """The held object slipped out of the hand in transit (the put is retried once)."""


class _Solved(Exception):  # control flow: the goal holds, the episode ends here
    pass


def _rotation(axis, angle: float) -> np.ndarray:
    """Rotation matrix about a world axis (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@dataclass
class Box:
    lo: np.ndarray
    hi: np.ndarray

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo


class Scene:
    """Privileged read access to a LiberoSim's MuJoCo state."""

    def __init__(self, sim: LiberoSim):
        import mujoco

        self.mj = mujoco
        self.sim = sim
        self.env = sim.env.env
        self.m = self.env.sim.model._model
        self.d = self.env.sim.data._data
        self._subtree: dict[int, list[int]] = {}

    def body_id(self, name: str) -> int:
        if name in self.env.obj_body_id:
            return self.env.obj_body_id[name]
        bid = self.mj.mj_name2id(self.m, self.mj.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise ExpertFailure(f"no body {name!r}")
        return bid

    def geoms_of(self, body: int, collision_only: bool = True) -> list[int]:
        if body not in self._subtree:
            ids = {body}
            changed = True
            while changed:
                changed = False
                for b in range(self.m.nbody):
                    if b not in ids and self.m.body_parentid[b] in ids:
                        ids.add(b)
                        changed = True
            self._subtree[body] = [g for g in range(self.m.ngeom) if self.m.geom_bodyid[g] in ids]
        gs = self._subtree[body]
        if collision_only:
            col = [g for g in gs if self.m.geom_contype[g] or self.m.geom_conaffinity[g]]
            return col or gs
        return gs

    def geom_box(self, geoms: list[int]) -> Box:
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for g in geoms:
            c, h = self.m.geom_aabb[g][:3], self.m.geom_aabb[g][3:]
            R = self.d.geom_xmat[g].reshape(3, 3)
            p = self.d.geom_xpos[g]
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
            w = corners @ R.T + p
            lo, hi = np.minimum(lo, w.min(0)), np.maximum(hi, w.max(0))
        return Box(lo, hi)

    def box(self, name: str) -> Box:
        return self.geom_box(self.geoms_of(self.body_id(name)))

    def pos(self, name: str) -> np.ndarray:
        return self.d.xpos[self.body_id(name)].copy()

    def site(self, name: str) -> Box:
        sid = self.mj.mj_name2id(self.m, self.mj.mjtObj.mjOBJ_SITE, name)
        if sid < 0:
            raise ExpertFailure(f"no site {name!r}")
        c = self.d.site_xpos[sid]
        R = self.d.site_xmat[sid].reshape(3, 3)
        h = np.abs(R) @ self.m.site_size[sid]
        return Box(c - h, c + h)

    def joint(self, name: str) -> tuple[float, np.ndarray, np.ndarray]:
        """qpos, world axis, anchor of a joint."""
        j = self.mj.mj_name2id(self.m, self.mj.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise ExpertFailure(f"no joint {name!r}")
        b = self.m.jnt_bodyid[j]
        axis = self.d.xmat[b].reshape(3, 3) @ self.m.jnt_axis[j]
        return float(self.d.qpos[self.m.jnt_qposadr[j]]), axis, self.d.xanchor[j].copy()

    def _hit_below(self, top: np.ndarray, exclude_body: int) -> float | None:
        """Height of the first geom straight below `top` that is not the robot (which moves out
        of the way) or `exclude_body`; None if there is none."""
        geomid = np.zeros(1, dtype=np.int32)
        top = np.asarray(top, dtype=np.float64).copy()
        down = np.array([0.0, 0.0, -1.0])
        while True:
            dist = self.mj.mj_ray(self.m, self.d, top, down, None, 1, exclude_body, geomid)
            if dist < 0:
                return None
            body = self.mj.mj_id2name(self.m, self.mj.mjtObj.mjOBJ_BODY, int(self.m.geom_bodyid[geomid[0]])) or ""
            if not body.startswith(("robot0", "gripper0", "mount0")):
                return float(top[2] - dist)
            top = top + down * (dist + 1e-3)  # through the robot

    def corridor_clear(self, p: np.ndarray, height: float, exclude_body: int) -> bool:
        """No geom (other than the robot and `exclude_body`) within `height` straight above p."""
        hit = self._hit_below(np.asarray(p, dtype=np.float64) + np.array([0, 0, height]), exclude_body)
        return hit is None or hit <= p[2]

    def flat_axis(self, name: str) -> float | None:
        """For a flat upright object (a book: one box geom, one horizontal side under half the
        other), the world angle of its thin horizontal axis; None for anything else."""
        geoms = [g for g in self.geoms_of(self.body_id(name)) if self.m.geom_type[g] == self.mj.mjtGeom.mjGEOM_BOX]
        if len(geoms) != 1:
            return None
        R = self.d.geom_xmat[geoms[0]].reshape(3, 3)
        half = self.m.geom_size[geoms[0]]
        flat = [i for i in range(3) if abs(R[2, i]) < 0.3]  # the two horizontal local axes
        if len(flat) != 2:
            return None
        thin, wide = sorted(flat, key=lambda i: half[i])
        if half[thin] > 0.5 * half[wide]:
            return None
        return float(np.arctan2(R[1, thin], R[0, thin]))

    def surface_below(self, p: np.ndarray, exclude_body: int) -> float:
        """Height of the first surface (not the robot or `exclude_body`) straight below p's xy,
        from 0.5 m above it."""
        hit = self._hit_below(np.array([p[0], p[1], p[2] + 0.5]), exclude_body)
        if hit is None:
            raise ExpertFailure(f"no surface below {np.round(p, 3).tolist()}")
        return hit

    def is_object(self, name: str) -> bool:
        return name in self.env.objects_dict or name in getattr(self.env, "fixtures_dict", {})

    def kind(self, name: str) -> str:
        obj = self.env.objects_dict.get(name) or self.env.fixtures_dict.get(name)
        return type(obj).__name__.lower() if obj is not None else ""


@dataclass
class Trace:
    actions: list[np.ndarray] = field(default_factory=list)  # the expert's actions (the labels)
    executed: list[np.ndarray] = field(default_factory=list)  # what was applied (labels + noise)
    success: bool = False
    reason: str = ""


class ScriptedExpert:
    """Plans and executes one episode of a task in `sim` (physics only)."""

    def __init__(self, sim: LiberoSim, max_steps: int = 600, stop_on_success: bool = False,
                 before_step: Callable[[dict], None] | None = None, action_noise: float = 0.0):
        """`stop_on_success`: end the episode at the first step where the goal holds, as LIBERO's
        evaluation and the demos' replay do (the demos plan this way: the steps after it would
        be planned and then never recorded); otherwise the plan runs to its end and success is
        judged after it (the stricter measure `wizard demos check` reports). `before_step` is
        called with the raw observation before each action is applied (the demos record there).
        `action_noise`: std of the Gaussian noise added to the executed arm actions (module
        docstring), seeded by `run`'s seed."""
        if action_noise < 0:
            raise ValueError(f"action_noise must be >= 0, got {action_noise}")
        self.sim = sim
        self.action_noise = action_noise
        self.rng = np.random.default_rng(0)
        self.stop_on_success = stop_on_success
        self.before_step = before_step
        self.scene = Scene(sim)
        self.max_steps = max_steps
        self.trace = Trace()
        self.obs: dict = {}
        self.ref_rot = None
        self.tilt = None  # world rotation applied to the top-down reference (horizontal approaches)
        self.grip = OPEN

    # -- low level -------------------------------------------------------------------------
    def eef(self) -> np.ndarray:
        return np.asarray(self.obs["robot0_eef_pos"], dtype=np.float64)

    def eef_rot(self) -> np.ndarray:
        import robosuite.utils.transform_utils as T

        return T.quat2mat(self.obs["robot0_eef_quat"])

    def finger_gap(self) -> float:
        q = self.obs["robot0_gripper_qpos"]
        return float(q[0] - q[1])

    def reference(self, yaw: float | None = None) -> np.ndarray:
        """The hand orientation to hold: the top-down start pose, tilted, then turned by `yaw`."""
        ref = self.ref_rot if self.tilt is None else self.tilt @ self.ref_rot
        if yaw is None:
            return ref
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ ref

    def act(self, dpos: np.ndarray, grip: float, yaw: float | None = None) -> bool:
        import robosuite.utils.transform_utils as T

        if len(self.trace.actions) >= self.max_steps:
            raise ExpertFailure("step budget exhausted")
        err = T.quat2axisangle(T.mat2quat(self.reference(yaw) @ self.eef_rot().T))
        a = np.zeros(7)
        a[:3] = np.clip(dpos / POS_SCALE, -1, 1)
        a[3:6] = np.clip(err / ROT_SCALE * 0.8, -1, 1)
        a[6] = grip
        self.grip = grip
        if self.before_step is not None:
            self.before_step(self.obs)
        applied = a
        if self.action_noise:
            applied = a.copy()
            applied[:6] = np.clip(a[:6] + self.rng.normal(0.0, self.action_noise, 6), -1, 1)
        res = self.sim.step(applied)
        self.obs = res.obs
        self.trace.actions.append(a)
        self.trace.executed.append(applied)
        if res.success and self.stop_on_success:
            raise _Solved
        return res.success

    def move(self, target, grip: float | None = None, tol: float = 0.006, max_steps: int = 120,
             speed: float = 1.0, yaw: float | None = None) -> bool:
        grip = self.grip if grip is None else grip
        target = np.asarray(target, dtype=np.float64)
        best, since = np.inf, 0
        for _ in range(max_steps):
            d = target - self.eef()
            dist = float(np.linalg.norm(d))
            if dist < tol:
                return True
            if dist < best - 0.001:
                best, since = dist, 0
            else:
                since += 1
                if since >= 12:  # stalled (blocked by contact): move on
                    return False
            step = d * 1.0
            n = np.linalg.norm(step)
            if n > POS_SCALE * speed:
                step = step / n * POS_SCALE * speed
            self.act(step, grip, yaw)
        return False

    def settle_rotation(self, grip: float, yaw: float | None = None, tol: float = 0.05, max_steps: int = 40) -> None:
        """Hold position until the hand's orientation is within `tol` rad of the reference."""
        import robosuite.utils.transform_utils as T

        for _ in range(max_steps):
            if np.linalg.norm(T.quat2axisangle(T.mat2quat(self.reference(yaw) @ self.eef_rot().T))) < tol:
                return
            self.act(np.zeros(3), grip, yaw)

    def hold(self, n: int, grip: float | None = None, yaw: float | None = None) -> None:
        for _ in range(n):
            self.act(np.zeros(3), self.grip if grip is None else grip, yaw)

    def set_gripper(self, grip: float, n: int = 12, yaw: float | None = None) -> None:
        self.hold(n, grip, yaw)

    # -- primitives ------------------------------------------------------------------------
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

    @staticmethod
    def _wrap(a: float) -> float:
        a = (a + np.pi / 2) % np.pi - np.pi / 2  # the gripper is symmetric under 180 degrees
        return float(a)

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

    # -- goals ------------------------------------------------------------------------------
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
