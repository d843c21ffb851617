"""Write demonstrations as a LeRobotDataset v3 (+ our sidecar), atomically.

Features: `observation.images.image` (agentview) and `observation.images.image2` (wrist) as
video, `observation.state` (8-D), `action` (7-D), the task prompt. The sidecar `wizard.json`
records the suite, the episode -> task id map, each episode's reset seed, and whether the demos
are scripted (ours) or human (official LIBERO conversions).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from wizard_core.data.demos import SIDECAR, check_video_span
from wizard_core.io.atomic import atomic_dir


def demo_features(image_size: int) -> dict:
    img = {"dtype": "video", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
    return {
        "observation.images.image": dict(img),
        "observation.images.image2": dict(img),
        "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }


# frames queued per camera for the streaming encoder: lerobot *drops* a frame when its queue is
# full, and add_episode hands over a whole recorded episode at once, so the queue holds one
MAX_EPISODE_FRAMES = 4096


def quiet_encoders() -> None:
    """The SVT-AV1 encoder logs its banner and config (~20 lines) for every video: errors only."""
    os.environ.setdefault("SVT_LOG", "1")


def sort_stats(path: Path) -> None:
    """Rewrite lerobot's stats.json with sorted keys: lerobot gathers the feature names in a set,
    so their order (and the file's bytes) changes with the interpreter's hash seed."""
    if path.is_file():
        path.write_text(json.dumps(json.loads(path.read_text()), indent=4, sort_keys=True))


class DemoWriter:
    """Context manager: episodes go into a temporary folder that replaces `root` on success."""

    def __init__(self, root: str | Path, suite: str, fps: int, image_size: int, scripted: bool = True,
                 extra: dict | None = None):
        self.root, self.suite, self.fps, self.size = Path(root), suite, fps, image_size
        self.scripted, self.extra = scripted, extra or {}
        self.episode_task: dict[str, str] = {}
        self.episode_seed: dict[str, int | None] = {}

    def __enter__(self):
        quiet_encoders()
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self._ctx = atomic_dir(self.root)
        self.tmp = self._ctx.__enter__()
        self.ds = LeRobotDataset.create(f"wizard/{self.suite}", fps=self.fps, features=demo_features(self.size),
                                        root=self.tmp / "ds", use_videos=True, robot_type="panda",
                                        streaming_encoding=True,  # encode as frames arrive: no PNG round trip
                                        encoder_queue_maxsize=MAX_EPISODE_FRAMES,
                                        video_backend="pyav")  # as DemoSet reads: no torchcodec probe
        self.n = 0
        return self

    def add_episode(self, frames: dict[str, np.ndarray], states: np.ndarray, actions: np.ndarray,
                    prompt: str, task_id: str, seed: int | None = None) -> int:
        """frames: 'image' / 'image2' -> (N, H, W, 3) uint8 already in the policy convention."""
        n = len(actions)
        if n > MAX_EPISODE_FRAMES:
            raise ValueError(f"episode of {task_id}: {n} steps, more than the writer's {MAX_EPISODE_FRAMES}")
        if states.shape != (n, 8) or actions.shape != (n, 7):
            raise ValueError(f"episode of {task_id}: states {states.shape} / actions {actions.shape}, want ({n}, 8) / ({n}, 7)")
        for key in ("image", "image2"):
            if frames[key].shape != (n, self.size, self.size, 3):
                raise ValueError(f"episode of {task_id}: {key} frames {frames[key].shape}, "
                                 f"want ({n}, {self.size}, {self.size}, 3)")
        for i in range(n):
            self.ds.add_frame({
                "observation.images.image": frames["image"][i],
                "observation.images.image2": frames["image2"][i],
                "observation.state": states[i].astype(np.float32),
                "action": actions[i].astype(np.float32),
                "task": prompt,
            })
        self.ds.save_episode()
        idx = self.n
        self.episode_task[str(idx)] = task_id
        self.episode_seed[str(idx)] = seed
        self.n += 1
        return idx

    def _check_videos(self, ds_dir: Path) -> None:
        """Refuse to publish a dataset whose videos lost a frame (nothing replaces `root`)."""
        from lerobot.datasets.io_utils import load_episodes

        for row in load_episodes(ds_dir):
            check_video_span(row, self.fps, str(self.root))

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self._publish()
            except BaseException as e:  # a failed finalize or check publishes nothing
                self._drop_writer()
                self._ctx.__exit__(type(e), e, e.__traceback__)
                raise
        else:
            self._drop_writer()
        self._ctx.__exit__(exc_type, exc, tb)
        return False

    def _publish(self) -> None:
        self.ds.finalize()
        ds_dir = self.tmp / "ds"
        self._check_videos(ds_dir)
        sort_stats(ds_dir / "meta" / "stats.json")
        for p in ds_dir.iterdir():  # the dataset itself is the root
            p.rename(self.tmp / p.name)
        ds_dir.rmdir()
        side = {"suite": self.suite, "scripted": self.scripted, "source": "scripted" if self.scripted else "lerobot",
                "episode_task": self.episode_task, "episode_seed": self.episode_seed, **self.extra}
        (self.tmp / SIDECAR).write_text(json.dumps(side, indent=1))

    def _drop_writer(self) -> None:
        """Drop the writer first: its finalizer may still flush into the temp folder."""
        import gc

        self.ds = None
        gc.collect()
