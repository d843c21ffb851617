"""The scripted expert's hand: OSC_POSE delta actions toward a position and an orientation (the
top-down start pose, tilted, turned by a yaw), holds and the gripper. Every action goes through
`Motion.act`, which records the label, adds the DART noise to what is executed and ends the
episode when the goal holds (with `stop_on_success`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from wizard_core.sim.env import LiberoSim
from wizard_core.sim.scripted.scene import ExpertFailure, Scene

OPEN, CLOSE = -1.0, 1.0
POS_SCALE = 0.05  # OSC_POSE: action 1 -> 5 cm
ROT_SCALE = 0.5  # action 1 -> 0.5 rad


class _Solved(Exception):  # control flow: the goal holds, the episode ends here
    pass


@dataclass
class Trace:
    actions: list[np.ndarray] = field(default_factory=list)  # the expert's actions (the labels)
    executed: list[np.ndarray] = field(default_factory=list)  # what was applied (labels + noise)
    success: bool = False
    reason: str = ""


class Motion:
    """The low-level control of one episode in `sim` (physics only)."""

    def __init__(self, sim: LiberoSim, max_steps: int = 600, stop_on_success: bool = False,
                 before_step: Callable[[dict], None] | None = None, action_noise: float = 0.0):
        """`stop_on_success`: end the episode at the first step where the goal holds, as LIBERO's
        evaluation and the demos' replay do (the demos plan this way: the steps after it would
        be planned and then never recorded); otherwise the plan runs to its end and success is
        judged after it (the stricter measure `wizard demos check` reports). `before_step` is
        called with the raw observation before each action is applied (the demos record there).
        `action_noise`: std of the Gaussian noise added to the executed arm actions (the package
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


    @staticmethod
    def _wrap(a: float) -> float:
        a = (a + np.pi / 2) % np.pi - np.pi / 2  # the gripper is symmetric under 180 degrees
        return float(a)
