"""Privileged read access to a LiberoSim's MuJoCo state, for the scripted expert: body and geom
boxes, sites, joints, rays straight down (what stands below, whether a corridor is clear)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wizard_core.sim.env import LiberoSim


class ExpertFailure(RuntimeError):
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

