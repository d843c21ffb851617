"""Policy training data: selected demo episodes decoded once into memory, sampled as
(observation, action chunk) batches deterministically from a step index.

Images are resized once to the policy's resolution and kept as uint8; state/action stats for
pi0.5's quantile normaliser are computed from the selected (training) episodes only, so
held-out episodes never influence the policy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from wizard_core.data.demos import IMAGE_KEYS, DemoSet


@dataclass
class EpisodeData:
    task_id: str
    prompt: str
    images: dict[str, torch.Tensor]  # camera -> (N, 3, s, s) uint8
    state: torch.Tensor  # (N, 8)
    action: torch.Tensor  # (N, 7)


def _resize_u8(x: torch.Tensor, s: int) -> torch.Tensor:
    """(N, 3, H, W) float [0, 1] -> (N, 3, s, s) uint8."""
    if x.shape[-1] != s or x.shape[-2] != s:
        x = torch.nn.functional.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
    return (x.clamp(0, 1) * 255).round().to(torch.uint8)


class EpisodeBuffer:
    def __init__(self, episodes: list[EpisodeData], chunk: int):
        if not episodes:
            raise ValueError("no episodes to train on")
        self.episodes, self.chunk = episodes, chunk
        self.lengths = np.array([len(e.action) for e in episodes])
        self.offsets = np.concatenate([[0], np.cumsum(self.lengths)])

    @classmethod
    def from_demos(cls, sets: list[tuple[DemoSet, list[int]]], image_size: int, chunk: int) -> EpisodeBuffer:
        """(demo set, episode indices) pairs -> buffer; decodes every frame of those episodes."""
        eps = []
        for ds, indices in sets:
            for idx in indices:
                e = ds.episode(idx)
                imgs = ds.images(e, list(range(e.length)), list(IMAGE_KEYS))  # camera -> (L, 3, H, W)
                actions, states = ds.actions_states(e)
                eps.append(EpisodeData(e.task_id, e.prompt, {c: _resize_u8(v, image_size) for c, v in imgs.items()},
                                       torch.from_numpy(states), torch.from_numpy(actions)))
        return cls(eps, chunk)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def digest(self) -> str:
        """A digest of the episodes' prompts, frames, states and actions (checkpoints record it)."""
        from wizard_core.io.digest import tensor_digest

        named = []
        for i, e in enumerate(self.episodes):
            named += [(f"{i}:{e.task_id}:{e.prompt}:state", e.state), (f"{i}:action", e.action)]
            named += [(f"{i}:{c}", im) for c, im in sorted(e.images.items())]
        return tensor_digest(named)

    def stats(self) -> dict[str, dict[str, torch.Tensor]]:
        """Normalisation stats of state and action over these episodes (q01/q99 for pi0.5)."""
        out = {}
        for key, get in (("observation.state", lambda e: e.state), ("action", lambda e: e.action)):
            x = torch.cat([get(e) for e in self.episodes]).double()
            out[key] = {
                "mean": x.mean(0).float(), "std": x.std(0).clamp_min(1e-6).float(),
                "min": x.min(0).values.float(), "max": x.max(0).values.float(),
                "q01": torch.quantile(x, 0.01, dim=0).float(), "q99": torch.quantile(x, 0.99, dim=0).float(),
            }
        return out

    def sample(self, step: int, batch_size: int, seed: int, rank: int = 0, world: int = 1,
               shift: int = 0) -> dict:
        """Batch `step` (deterministic), this rank's share of it. `shift`: random-shift image
        augmentation of up to `shift` pixels."""
        g = torch.Generator().manual_seed(seed * 7_919 + step)
        flat = torch.randint(0, len(self), (batch_size,), generator=g)
        shifts = torch.randint(-shift, shift + 1, (batch_size, 2), generator=g) if shift else None
        flat = flat[rank::world]
        idx = np.arange(batch_size)[rank::world]
        ims = {c: [] for c in IMAGE_KEYS}
        states, chunks, prompts = [], [], []
        for n, f in zip(idx, flat.tolist(), strict=True):
            ep = int(np.searchsorted(self.offsets, f, side="right") - 1)
            t = f - int(self.offsets[ep])
            e = self.episodes[ep]
            for c in IMAGE_KEYS:
                img = e.images[c][t].float() / 255.0
                if shifts is not None:
                    img = torch.roll(img, shifts=(int(shifts[n, 0]), int(shifts[n, 1])), dims=(1, 2))
                ims[c].append(img)
            states.append(e.state[t])
            end = min(t + self.chunk, len(e.action))
            a = e.action[t:end]
            if len(a) < self.chunk:  # past the end: hold the last action
                a = torch.cat([a, a[-1:].expand(self.chunk - len(a), -1)])
            chunks.append(a)
            prompts.append(e.prompt)
        batch = {key: torch.stack(ims[c]) for c, key in IMAGE_KEYS.items()}
        batch.update({"observation.state": torch.stack(states), "action": torch.stack(chunks), "task": prompts})
        return batch
