"""Content digests of tensors, for checkpoints and caches that must know what they were made from."""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

_CHUNK = 1 << 24


def tensor_digest(tensors: dict[str, torch.Tensor] | list[tuple[str, torch.Tensor]]) -> str:
    """A digest of named tensors: names, shapes, dtypes and each tensor's sum, sum of squares and
    index-weighted sum in float64 (one pass on the tensor's own device, so a real pi0.5 costs
    seconds, not a byte-by-byte hash of 6 GB). Any training-relevant change of a value moves it."""
    h = hashlib.sha256()
    items = tensors.items() if isinstance(tensors, dict) else tensors
    with torch.no_grad():
        for name, t in items:
            flat = t.detach().reshape(-1)
            m = torch.zeros(3, dtype=torch.float64, device=flat.device)
            for i in range(0, flat.numel(), _CHUNK):  # bounded memory on a 500M-element embedding
                x = flat[i:i + _CHUNK].double()
                w = torch.arange(i, i + x.numel(), device=x.device, dtype=torch.float64).remainder_(9_973).add_(1)
                m += torch.stack([x.sum(), (x * x).sum(), (x * w).sum()])
            s0, s1, s2 = m.cpu().tolist()
            h.update(f"{name}|{tuple(t.shape)}|{t.dtype}|{s0!r}|{s1!r}|{s2!r};".encode())
    return h.hexdigest()[:24]


def adapter_digest(folder: str | Path) -> str:
    """A digest of an adapter folder's weights: the bytes of its *.safetensors files, in name order."""
    h = hashlib.sha256()
    for f in sorted(Path(folder).glob("*.safetensors")):
        h.update(f.read_bytes())
    return h.hexdigest()[:16]
