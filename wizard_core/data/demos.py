"""Read a suite's demonstrations: a LeRobotDataset v3 plus our sidecar `wizard.json`
(episode -> task id, scripted or not, seeds) and the recorded `splits.json`."""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from wizard_core.errors import UserError

if TYPE_CHECKING:
    import torch

IMAGE_KEYS = {"image": "observation.images.image", "image2": "observation.images.image2"}
SIDECAR = "wizard.json"


class DemoDataError(UserError, ValueError):
    pass


def check_video_span(row, fps: float, where: str) -> None:
    """An episode's video span (to - from timestamp, per camera) must hold exactly its `length`
    frames: a short video (a frame the encoder dropped) shifts every later image against its
    action and lends the episode's last step the next episode's first frame."""
    n = int(row["length"])
    for key in IMAGE_KEYS.values():
        lo, hi = row.get(f"videos/{key}/from_timestamp"), row.get(f"videos/{key}/to_timestamp")
        if lo is None or hi is None:
            continue
        frames = (float(hi) - float(lo)) * fps
        if abs(frames - n) > 0.5:
            raise DemoDataError(f"{where}: episode {int(row['episode_index'])} has {n} steps but its {key} "
                                f"video holds {frames:.0f} frames (dropped while encoding?); regenerate the demos")


@dataclass
class Episode:
    index: int
    task_id: str
    prompt: str
    start: int  # first global frame index
    stop: int  # one past the last

    @property
    def length(self) -> int:
        return self.stop - self.start


class DemoSet:
    """One suite's demos under `root` (LeRobotDataset layout)."""

    def __init__(self, root: str | Path, repo_id: str | None = None):
        self.root = Path(root)
        if not (self.root / "meta" / "info.json").is_file():
            raise DemoDataError(f"{self.root} is not a LeRobotDataset (no meta/info.json)")
        self.repo_id = repo_id or f"local/{self.root.name}"

    @cached_property
    def dataset(self):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        # pyav, named: lerobot's default probes torchcodec first, which cannot load without
        # FFmpeg's shared libraries and logs a multi-screen traceback in every stage process
        return LeRobotDataset(self.repo_id, root=self.root, video_backend="pyav")

    @cached_property
    def sidecar(self) -> dict:
        p = self.root / SIDECAR
        return json.loads(p.read_text()) if p.is_file() else {}

    @cached_property
    def episodes(self) -> list[Episode]:
        meta = self.dataset.meta.episodes
        task_of = self.sidecar.get("episode_task", {})
        out = []
        for i in range(len(meta)):
            row = meta[i]
            check_video_span(row, self.dataset.meta.fps, str(self.root))
            idx = int(row["episode_index"])
            prompt = row["tasks"][0] if isinstance(row["tasks"], list) else str(row["tasks"])
            tid = task_of.get(str(idx))
            if tid is None:
                tid = self.task_id_for_prompt(prompt)
            out.append(Episode(idx, tid, prompt, int(row["dataset_from_index"]), int(row["dataset_to_index"])))
        return out

    def task_id_for_prompt(self, prompt: str) -> str:
        """Map a prompt to `<suite>/<NN>` with LIBERO's own task list (suite from the sidecar)."""
        suite = self.sidecar.get("suite")
        if suite is None:
            raise DemoDataError(f"{self.root}: no suite recorded in {SIDECAR}; cannot map prompt {prompt!r}")
        from wizard_core.libero.tasks import suite_tasks

        hits = [t.task_id for t in suite_tasks(suite) if t.language.strip().lower() == prompt.strip().lower()]
        if len(hits) != 1:
            raise DemoDataError(f"{self.root}: prompt {prompt!r} matches {len(hits)} task(s) of {suite}")
        return hits[0]

    def task_episodes(self) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {}
        for e in self.episodes:
            out.setdefault(e.task_id, []).append(e.index)
        return out

    def episode(self, index: int) -> Episode:
        for e in self.episodes:
            if e.index == index:
                return e
        raise DemoDataError(f"{self.root}: no episode {index}")

    def images(self, episode: Episode, offsets: list[int], cameras: list[str]) -> dict[str, torch.Tensor]:
        """Camera -> (K, 3, H, W) float32 in [0, 1] at the given in-episode frame offsets, decoded
        in one pass per camera video (lerobot's `decode_video_frames` at the frames' recorded
        timestamps: the pixels item access gives, without a seek per frame)."""
        import torch
        from lerobot.datasets.video_utils import decode_video_frames

        bad = [c for c in cameras if c not in IMAGE_KEYS]
        if bad:
            raise DemoDataError(f"unknown camera(s) {bad}; known: {sorted(IMAGE_KEYS)}")
        if any(not 0 <= o < episode.length for o in offsets):
            raise DemoDataError(f"{self.root}: episode {episode.index} has {episode.length} frames, offsets {offsets}")
        if not offsets:
            return {c: torch.zeros(0) for c in cameras}
        ds, meta = self.dataset, self.dataset.meta
        row = meta.episodes[episode.index]
        if int(row["episode_index"]) != episode.index:
            raise DemoDataError(f"{self.root}: episode metadata row {episode.index} is episode {row['episode_index']}")
        ts = ds.hf_dataset.select([episode.start + o for o in offsets])["timestamp"]
        ts = [float(t) for t in ts]
        out = {}
        for c in cameras:
            key = IMAGE_KEYS[c]
            start = float(row[f"videos/{key}/from_timestamp"])
            f = decode_video_frames(ds.root / meta.get_video_file_path(episode.index, key), [start + t for t in ts],
                                    ds.tolerance_s, "pyav")
            out[c] = f.reshape(len(offsets), *f.shape[-3:]).float()  # (K, 3, H, W)
        return out

    def frames(self, episode: Episode, offsets: list[int], cameras: list[str]) -> dict[str, np.ndarray]:
        """Camera -> (K, 3, H, W) float32 in [0, 1] at the given in-episode frame offsets."""
        return {c: v.numpy().astype(np.float32, copy=False) for c, v in self.images(episode, offsets, cameras).items()}

    def actions_states(self, episode: Episode) -> tuple[np.ndarray, np.ndarray]:
        hf = self.dataset.hf_dataset
        rows = hf.select(range(episode.start, episode.stop))
        return (np.asarray(rows["action"], dtype=np.float32), np.asarray(rows["observation.state"], dtype=np.float32))


def frame_offsets(length: int, k: int, choice: str = "uniform", seed: int = 0) -> list[int]:
    """K in-episode frame offsets: 'uniform' (first to last, evenly), 'first' (the first K), or
    'random' (sorted, seeded)."""
    if length <= 0:
        raise DemoDataError("empty episode")
    k = max(1, k)
    if choice == "uniform":
        return [round(i * (length - 1) / max(1, k - 1)) for i in range(k)] if k > 1 else [0]
    if choice == "first":
        return [min(i, length - 1) for i in range(k)]
    if choice == "random":
        rng = np.random.default_rng(seed)
        return sorted(rng.choice(length, size=min(k, length), replace=False).tolist())
    raise ValueError(f"unknown frame choice {choice!r}; one of uniform, first, random")
