"""Rollout media: an mp4 of the observed frames and an MCAP log (camera frames, state, action,
success per observed step) that Foxglove opens (JSON-schema channels, foxglove.CompressedImage)."""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import numpy as np


def write_mp4(path: Path, frames: list[np.ndarray], fps: int = 4) -> Path:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    h, w = frames[0].shape[:2]
    with av.open(str(tmp), "w") as c:
        s = c.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        s.width, s.height, s.pix_fmt = w - w % 2, h - h % 2, "yuv420p"
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f[: s.height, : s.width]), format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    tmp.replace(path)
    return path


IMAGE_SCHEMA = {"type": "object", "title": "foxglove.CompressedImage", "properties": {
    "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
    "frame_id": {"type": "string"}, "format": {"type": "string"},
    "data": {"type": "string", "contentEncoding": "base64"}}}
STEP_SCHEMA = {"type": "object", "title": "wizard.Step", "properties": {
    "step": {"type": "integer"}, "state": {"type": "array", "items": {"type": "number"}},
    "action": {"type": "array", "items": {"type": "number"}}, "success": {"type": "boolean"}}}


def write_mcap(path: Path, frames: list[tuple], task: str, success: bool, control_hz: float = 20.0) -> Path:
    from mcap.writer import Writer
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="wizard")
        img_schema = w.register_schema("foxglove.CompressedImage", "jsonschema", json.dumps(IMAGE_SCHEMA).encode())
        step_schema = w.register_schema("wizard.Step", "jsonschema", json.dumps(STEP_SCHEMA).encode())
        cam = w.register_channel("/camera/agentview", "json", img_schema)
        stp = w.register_channel("/policy/step", "json", step_schema)
        for step, img, state, action, ok in frames:
            t = int(step / control_hz * 1e9)
            buf = io.BytesIO()
            Image.fromarray(img).save(buf, format="JPEG", quality=90)
            ts = {"sec": t // 10**9, "nsec": t % 10**9}
            w.add_message(cam, log_time=t, publish_time=t, data=json.dumps(
                {"timestamp": ts, "frame_id": "agentview", "format": "jpeg",
                 "data": base64.b64encode(buf.getvalue()).decode()}).encode())
            w.add_message(stp, log_time=t, publish_time=t, data=json.dumps(
                {"step": step, "state": state, "action": action, "success": bool(ok)}).encode())
        w.add_metadata("episode", {"task": task, "success": str(success)})
        w.finish()
    tmp.replace(path)
    return path
