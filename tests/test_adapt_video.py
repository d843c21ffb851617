"""`wizard adapt --video`: the K evidence frames are the ones frame_offsets picks, read without
holding the whole video; an unreadable file is named."""

from __future__ import annotations

import numpy as np
import pytest


def _write(path, n, size=32):
    import av

    with av.open(str(path), "w") as c:
        s = c.add_stream("mpeg4", rate=10)
        s.width = s.height = size
        s.pix_fmt = "yuv420p"
        for i in range(n):
            img = np.full((size, size, 3), 10 + 20 * i, np.uint8)
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)


def test_read_video_picks_the_chosen_frames(tmp_path):
    from wizard_core.data.demos import frame_offsets
    from wizard_core.metanet.adapt import EvidenceError, read_video

    _write(tmp_path / "v.mp4", 12)
    got = read_video(tmp_path / "v.mp4", 3)
    assert got.shape == (3, 3, 32, 32) and got.dtype == np.float32
    want = [(10 + 20 * i) / 255 for i in frame_offsets(12, 3, "uniform", 0)]
    assert np.allclose(got.mean(axis=(1, 2, 3)), want, atol=6 / 255)
    (tmp_path / "bad.mp4").write_bytes(b"nope")
    with pytest.raises(EvidenceError, match="bad.mp4"):
        read_video(tmp_path / "bad.mp4", 3)
    with pytest.raises(EvidenceError, match="not found"):
        read_video(tmp_path / "none.mp4", 3)
