"""The demo writer keeps every image aligned with its step: each decoded frame is the one
recorded at that step (no encoder drop shifts them), a writer whose encoder lost a frame
publishes nothing, and a dataset with a short video is refused by name."""

from __future__ import annotations

import numpy as np
import pytest

SIZE, N = 32, 40


def _episode(n: int = N):
    # frame i is a flat grey of level 6 * i: each frame is told from its neighbours after a lossy codec
    levels = (6 * np.arange(n)).astype(np.uint8)
    frames = {k: np.broadcast_to(levels[:, None, None, None], (n, SIZE, SIZE, 3)).copy() for k in ("image", "image2")}
    rng = np.random.default_rng(0)
    return frames, rng.normal(size=(n, 8)).astype(np.float32), rng.uniform(-1, 1, size=(n, 7)).astype(np.float32)


def _write(root, episodes: int = 2):
    from wizard_core.data.write import DemoWriter

    with DemoWriter(root, "libero_goal", fps=20, image_size=SIZE) as w:
        for _ in range(episodes):
            frames, states, actions = _episode()
            w.add_episode(frames, states, actions, "open the middle drawer of the cabinet", "libero_goal/00")


def test_every_decoded_frame_is_the_one_recorded_at_its_step(tmp_path):
    from wizard_core.data.demos import DemoSet

    _write(tmp_path / "d")
    ds = DemoSet(tmp_path / "d")
    assert [e.length for e in ds.episodes] == [N, N]
    for e in ds.episodes:
        got = ds.frames(e, list(range(e.length)), ["image", "image2"])
        for cam in ("image", "image2"):
            level = got[cam].mean(axis=(1, 2, 3)) * 255  # (N,)
            assert np.abs(level - 6 * np.arange(N)).max() < 3, (e.index, cam, level.round())


def test_a_writer_whose_encoder_dropped_a_frame_publishes_nothing(tmp_path, monkeypatch):
    from lerobot.datasets import video_utils

    from wizard_core.data.demos import DemoDataError

    _write(tmp_path / "d", episodes=1)
    before = sorted(p.relative_to(tmp_path) for p in (tmp_path / "d").rglob("*"))
    real, seen = video_utils.StreamingVideoEncoder.feed_frame, {}

    def lossy(self, video_key, image):  # what lerobot does with a frame when its queue is full
        seen[video_key] = seen.get(video_key, 0) + 1
        if not (video_key.endswith("image2") and seen[video_key] == N + 7):  # 7th frame of the 2nd episode
            real(self, video_key, image)

    monkeypatch.setattr(video_utils.StreamingVideoEncoder, "feed_frame", lossy)
    with pytest.raises(DemoDataError, match=r"episode 1 has 40 steps but its observation.images.image2 video holds 39"):
        _write(tmp_path / "d", episodes=2)
    assert sorted(p.relative_to(tmp_path) for p in (tmp_path / "d").rglob("*")) == before  # the old set is untouched
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".d.")]  # no temp folder left behind


def test_a_dataset_with_a_short_video_is_refused_by_name(tmp_path):
    import pyarrow.parquet as pq

    from wizard_core.data.demos import DemoDataError, DemoSet

    _write(tmp_path / "d")
    f = next((tmp_path / "d" / "meta" / "episodes").glob("*/*.parquet"))
    t = pq.read_table(f).to_pandas()
    t.loc[0, "videos/observation.images.image/to_timestamp"] -= 1 / 20  # one frame short, as a drop leaves it
    t.to_parquet(f)
    with pytest.raises(DemoDataError, match=r"episode 0 has 40 steps but its observation.images.image video holds 39"):
        _ = DemoSet(tmp_path / "d").episodes


def test_the_same_episodes_write_the_same_bytes_under_any_hash_seed(tmp_path):
    """DVC hashes a stage's output folder, so a rerun restores its downstream from the run cache
    only if it writes the same bytes. lerobot gathers the stats' feature names in a set, whose
    order follows the interpreter's hash seed: two writers with different seeds must still match."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys; from pathlib import Path; sys.path.insert(0, sys.argv[2]); "
            "from test_demo_writer import _write; _write(Path(sys.argv[1]), episodes=2)")
    for seed in ("1", "2"):  # these two seeds order the feature names differently
        subprocess.run([sys.executable, "-c", code, str(tmp_path / seed), str(Path(__file__).parent)], check=True,
                       env={**os.environ, "PYTHONHASHSEED": seed})

    def files(root):
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    a, b = files(tmp_path / "1"), files(tmp_path / "2")
    assert "meta/stats.json" in a and a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
