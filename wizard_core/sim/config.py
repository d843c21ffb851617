"""Simulator settings (the `sim` section of params.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field

CAMERAS = ("agentview", "robot0_eye_in_hand")
GL_BACKENDS = ("egl", "osmesa", "glfw")


@dataclass
class SimConfig:
    """How LIBERO envs are built and rendered.

    MSAA off halves the cost of a llvmpipe frame; reflections/skybox off saves ~30% more but
    changes pixels slightly (DESIGN §4), so it is a separate switch. `render_mesh_faces` caps the
    triangles of each mesh in the render context only (physics and rays keep the full meshes):
    a llvmpipe frame is vertex-bound, and at 64 px a 2,000-triangle Panda link looks the same.
    """

    image_size: int = 64  # rendered frame size, square (set by demos.image_size / evaluate.image_size)
    cameras: list[str] = field(default_factory=lambda: list(CAMERAS))
    gl: str = "egl"
    msaa: bool = False
    reflections: bool = True
    render_mesh_faces: int = 0  # max triangles per mesh in the render context; 0: meshes as loaded
    control_freq: int = 20
    settle_steps: int = 10  # no-op steps after reset (openpi's LIBERO example)
    hard_reset: bool = False  # rebuild the MuJoCo model on every reset (~5 s a reset on 2 cores)
    init_noise: float = 0.0  # std (rad) of Gaussian noise on the robot's initial joints at reset

    def __post_init__(self):
        if self.image_size <= 0:
            raise ValueError(f"sim.image_size must be positive, got {self.image_size}")
        bad = [c for c in self.cameras if c not in CAMERAS]
        if bad or not self.cameras:
            raise ValueError(f"sim.cameras must be a non-empty subset of {CAMERAS}, got {self.cameras}")
        if self.gl not in GL_BACKENDS:
            raise ValueError(f"sim.gl must be one of {GL_BACKENDS}, got {self.gl!r}")
        if self.init_noise < 0:
            raise ValueError(f"sim.init_noise must be >= 0, got {self.init_noise}")
        if self.render_mesh_faces < 0:
            raise ValueError(f"sim.render_mesh_faces must be >= 0 (0: off), got {self.render_mesh_faces}")
        if self.settle_steps < 0:
            raise ValueError(f"sim.settle_steps must be >= 0, got {self.settle_steps}")
