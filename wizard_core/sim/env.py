"""A LIBERO task env that renders only when an observation is consumed.

`LiberoSim` wraps LIBERO's OffScreenRenderEnv with its camera observables deactivated, so
`step()` is physics only (~15 ms); `render()` draws the cameras on demand, bit-identical to
the env's own camera observations (same `sim.render` call and image convention). Frames come
out upside down; `to_policy_observation` applies lerobot's own LIBERO conversion
(`preprocess_observation` + `LiberoProcessorStep`: 180-degree rotation, 8-D state), the one
convention used for demos, evidence and rollouts alike.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from wizard_core.libero.install import ensure_libero
from wizard_core.libero.tasks import TaskInfo
from wizard_core.sim.config import SimConfig

NOOP_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)
CAMERA_KEYS = {"agentview": "image", "robot0_eye_in_hand": "image2"}  # -> observation.images.<key>


def configure_gl(gl: str) -> None:
    """Set the GL backend before MuJoCo is imported (a no-op if the user already chose one)."""
    os.environ.setdefault("MUJOCO_GL", gl)
    os.environ.setdefault("PYOPENGL_PLATFORM", gl if gl != "glfw" else "")


@dataclass
class StepResult:
    obs: dict  # raw robosuite observation (proprio + object state; no images)
    reward: float
    done: bool
    success: bool


class LiberoSim:
    """One LIBERO task: reset (fresh or to an official init state), physics step, render."""

    def __init__(self, task: TaskInfo, cfg: SimConfig | None = None):
        self.cfg = cfg or SimConfig()
        self.task = task
        configure_gl(self.cfg.gl)
        ensure_libero()
        from libero.libero.envs import OffScreenRenderEnv

        s = self.cfg.image_size
        self.env = OffScreenRenderEnv(
            bddl_file_name=str(task.bddl_file),
            camera_names=list(self.cfg.cameras),
            camera_heights=s,
            camera_widths=s,
            control_freq=self.cfg.control_freq,
            hard_reset=self.cfg.hard_reset,
            initialization_noise={"magnitude": self.cfg.init_noise, "type": "gaussian"},
        )
        inner = self.env.env
        self._camera_obs = [f"{c}_image" for c in self.cfg.cameras]
        for name in self._camera_obs:  # physics-only stepping; frames come from render()
            inner.modify_observable(observable_name=name, attribute="enabled", modifier=False)
        from robosuite.macros import IMAGE_CONVENTION
        from robosuite.utils.mjcf_utils import IMAGE_CONVENTION_MAPPING

        self._flip = IMAGE_CONVENTION_MAPPING[IMAGE_CONVENTION]
        self._render_ready = False
        self._render_src = self._render_model = self._own_con = None
        self.render_stats = None  # render_mesh.SimplifyStats when meshes were decimated
        self.steps = 0

    # -- rendering -------------------------------------------------------------------------
    def _prepare_renderer(self) -> None:
        """Rebuild the GL context once per model: MSAA as configured and, with
        `render_mesh_faces`, the meshes uploaded from a decimated copy of the model (render_mesh)."""
        import mujoco

        sim = self.env.sim
        ctx = sim._render_context_offscreen
        if ctx is None:
            return
        model = sim.model._model
        want = model.vis.quality.offsamples if self.cfg.msaa else 0
        cap = self.cfg.render_mesh_faces
        if cap and self._render_src is not model:
            from wizard_core.sim.render_mesh import simplified_render_model

            self._render_model, self.render_stats = simplified_render_model(model, cap)
            self._render_src = model
        if ctx.con.offSamples != want or (cap and ctx.con is not self._own_con):
            model.vis.quality.offsamples = want
            ctx.gl_ctx.make_current()
            ctx.con.free()
            if cap:
                self._render_model.vis.quality.offsamples = want
                ctx.con = mujoco.MjrContext(self._render_model, mujoco.mjtFontScale.mjFONTSCALE_150)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, ctx.con)
                self._own_con = ctx.con
            else:
                ctx._set_mujoco_context_and_buffers()
        on = 1 if self.cfg.reflections else 0
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = on
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = on
        self._render_ready = True

    def render(self) -> dict[str, np.ndarray]:
        """Camera name -> (H, W, 3) uint8 frame, in the env's raw (upside-down) convention."""
        ctx = self.env.sim._render_context_offscreen
        if not self._render_ready or (self.cfg.render_mesh_faces and ctx is not None and ctx.con is not self._own_con):
            self._prepare_renderer()  # also when robosuite remade the context (a larger frame size)
        s = self.cfg.image_size
        return {
            c: self.env.sim.render(camera_name=c, width=s, height=s)[:: self._flip]
            for c in self.cfg.cameras
        }

    # -- control -----------------------------------------------------------------------
    def reset(self, init_state: np.ndarray | None = None, seed: int | None = None) -> dict:
        """Fresh layout from the env's own randomisation (seeded), or an official init state;
        then `settle_steps` no-op steps. Returns the raw observation.

        An init state is set over a fresh reset whose layout it overwrites, but whose physics
        state (not all of it in the init state) carries into the next steps: without a seed it is
        seeded with 0, so the same init state always gives the same episode.

        A soft reset (`sim.hard_reset: false`) keeps the gripper models, and robosuite's grippers
        integrate their command (`current_action` moves by `speed` toward each step's sign), so
        the previous episode's last gripper command would start this one; it is zeroed, as a
        freshly built gripper's is. The episode then depends on nothing run before it in the sim."""
        if seed is None and init_state is not None:
            seed = 0
        if seed is not None:
            self.env.seed(int(seed))
            np.random.seed(int(seed))  # robosuite's placement samplers draw from np.random
        obs = self.env.reset()
        self._zero_gripper_commands()
        if init_state is not None:
            obs = self.env.set_init_state(np.asarray(init_state))
        self._render_ready = False
        for _ in range(self.cfg.settle_steps):
            obs, _, _, _ = self.env.step(NOOP_ACTION)
        self.steps = 0
        return obs

    def _zero_gripper_commands(self) -> None:
        for robot in self.env.env.robots:
            grippers = robot.gripper if isinstance(robot.gripper, dict) else {"": robot.gripper}
            for gripper in grippers.values():
                gripper.current_action = np.zeros(gripper.dof)

    def step(self, action) -> StepResult:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (7,):
            raise ValueError(f"LIBERO action must have 7 entries, got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"non-finite action {action.tolist()}")
        obs, reward, done, _ = self.env.step(action)
        self.steps += 1
        return StepResult(obs, float(reward), bool(done), bool(self.env.check_success()))

    def success(self) -> bool:
        return bool(self.env.check_success())

    def sim_state(self) -> np.ndarray:
        return np.asarray(self.env.get_sim_state())

    def close(self) -> None:
        env, self.env = getattr(self, "env", None), None
        if env is not None:
            env.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def to_policy_observation(raw_obs: dict, frames: dict[str, np.ndarray], task: str) -> dict:
    """Raw env observation + rendered frames -> the batch lerobot's LIBERO processor builds:
    `observation.images.image` / `image2` (1, 3, H, W) float in [0, 1] rotated 180 degrees,
    `observation.state` (1, 8): eef pos, eef axis-angle, gripper qpos; plus the task string."""
    from lerobot.envs.utils import preprocess_observation
    from lerobot.processor.env_processor import LiberoProcessorStep

    env_obs = {
        "pixels": {CAMERA_KEYS[c]: f[None] for c, f in frames.items()},
        "robot_state": {
            "eef": {"pos": raw_obs["robot0_eef_pos"][None], "quat": raw_obs["robot0_eef_quat"][None]},
            "gripper": {"qpos": raw_obs["robot0_gripper_qpos"][None]},
        },
    }
    obs = LiberoProcessorStep().observation(preprocess_observation(env_obs))
    obs["task"] = task
    return obs


def state_vector(raw_obs: dict) -> np.ndarray:
    """The 8-D state (float32) without images, as `to_policy_observation` computes it."""
    import torch
    from lerobot.processor.env_processor import LiberoProcessorStep

    quat = torch.as_tensor(raw_obs["robot0_eef_quat"], dtype=torch.float64)[None]
    aa = LiberoProcessorStep()._quat2axisangle(quat)[0].numpy()
    return np.concatenate([raw_obs["robot0_eef_pos"], aa, raw_obs["robot0_gripper_qpos"]]).astype(np.float32)
