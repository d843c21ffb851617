"""Safetensors files with reproducible bytes.

safetensors serialises a file's `__metadata__` from a hash map, so the same tensors and metadata
come out with their metadata keys in a different order from one process to the next, and the
file's hash (what DVC caches by) changes with them. `save_file` writes the metadata keys sorted,
so equal contents give equal bytes.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path


def save_file(tensors: dict, filename: str | Path, metadata: dict[str, str] | None = None) -> None:
    """`safetensors.torch.save_file`, with the header's metadata in sorted key order."""
    from safetensors.torch import save

    raw = save(tensors, metadata=metadata)
    n = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8 : 8 + n])
    if "__metadata__" in header:
        header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
        text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode()
        if len(text) > n:  # the same keys and values reordered: never longer than the original
            raise ValueError(f"{filename}: safetensors header grew when its metadata was sorted")
        raw = raw[:8] + text.ljust(n) + raw[8 + n :]  # padded with spaces, as safetensors pads
    Path(filename).write_bytes(raw)
