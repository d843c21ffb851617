"""The served policy: an openpi LIBERO observation -> an action chunk.

A request carries `observation/image` and `observation/wrist_image` (uint8 or float in [0, 1],
(H, W, 3) or (3, H, W), any size: resized with padding to the policy's input, already in the
policy's orientation as openpi's LIBERO client sends them), `observation/state` (8: eef position,
eef axis-angle, gripper qpos) and `prompt`. The reply is {"actions": (H, 7) float32}, the whole
predicted chunk, unnormalised; the client executes as many as it replans after.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

from wizard_core.backbone import IMAGE_KEYS, STATE_DIM, STATE_KEY
from wizard_core.errors import UserError

OPENPI_IMAGES = {"observation/image": IMAGE_KEYS[0], "observation/wrist_image": IMAGE_KEYS[1]}
OPENPI_STATE = "observation/state"


class ObservationError(UserError, ValueError):
    pass


def _image(key: str, x, size: tuple[int, int]) -> torch.Tensor:
    """-> (1, 3, h, w) float32 in [0, 1] at the policy's input size."""
    from lerobot.policies.common.vla_utils import resize_with_pad_torch

    if not isinstance(x, np.ndarray):
        raise ObservationError(f"{key}: expected an image array, got {type(x).__name__}")
    if x.ndim != 3 or 3 not in (x.shape[0], x.shape[-1]) or 0 in x.shape:
        raise ObservationError(f"{key}: expected an (H, W, 3) or (3, H, W) image, got shape {x.shape}")
    if x.dtype == np.uint8:
        t = torch.from_numpy(x.astype(np.float32) / 255.0)
    elif x.dtype.kind == "f":
        t = torch.from_numpy(x.astype(np.float32))
        if not torch.isfinite(t).all() or t.min() < 0 or t.max() > 1:
            raise ObservationError(f"{key}: a float image must lie in [0, 1] (got {float(t.min()):.3g}..{float(t.max()):.3g})")
    else:
        raise ObservationError(f"{key}: expected uint8 or float pixels, got dtype {x.dtype}")
    hwc = t if x.shape[-1] == 3 else t.permute(1, 2, 0)  # (H, W, 3)
    if tuple(hwc.shape[:2]) != tuple(size):
        hwc = resize_with_pad_torch(hwc[None], *size)[0]
    return hwc.permute(2, 0, 1)[None].contiguous()


def to_batch(obs, size: tuple[int, int]) -> tuple[dict, str]:
    """An openpi observation -> (the policy's observation batch, the prompt); a missing key or a
    value of the wrong type, shape or dtype raises ObservationError naming it."""
    if not isinstance(obs, dict):
        raise ObservationError(f"expected an observation dict, got {type(obs).__name__}")
    missing = [k for k in (*OPENPI_IMAGES, OPENPI_STATE, "prompt") if k not in obs]
    if missing:
        raise ObservationError(f"observation lacks key(s) {missing} (it has {sorted(map(str, obs))})")
    prompt = obs["prompt"]
    if isinstance(prompt, bytes):
        try:
            prompt = prompt.decode("utf-8")
        except UnicodeDecodeError as e:
            raise ObservationError(f"prompt is not UTF-8 text: {e}") from e
    if not isinstance(prompt, str) or not prompt.strip():
        raise ObservationError(f"prompt: expected non-empty text, got {prompt!r}")
    state = obs[OPENPI_STATE]
    if not isinstance(state, np.ndarray) or state.dtype.kind not in "fiu" or state.shape != (STATE_DIM,):
        raise ObservationError(f"{OPENPI_STATE}: expected {STATE_DIM} numbers, got "
                               f"{getattr(state, 'shape', type(state).__name__)} {getattr(state, 'dtype', '')}")
    batch = {ours: _image(k, obs[k], size) for k, ours in OPENPI_IMAGES.items()}
    batch[STATE_KEY] = torch.from_numpy(state.astype(np.float32))[None]
    batch["task"] = prompt
    return batch, prompt


class ServedPolicy:
    """The base policy, the base with a PEFT adapter merged (`adapter`), or the base with a
    meta-network (`metanet` + `evidence` video) that generates the adapter of each new prompt,
    kept per (prompt, evidence) in `cache_dir` and merged (the last `keep` merged policies stay
    in memory). `sample`: each chunk's flow-matching start (`evaluate.sample`)."""

    def __init__(self, backbone_dir: str | Path, adapter: str | Path | None = None, metanet: str | Path | None = None,
                 evidence: str | Path | None = None, wrist_evidence: str | Path | None = None,
                 cache_dir: str | Path | None = None, keep: int = 2, sample: str = "random"):
        from wizard_core.backbone import load_backbone
        from wizard_core.backbone.build import backbone_id
        from wizard_core.lora import load_merged
        from wizard_core.sim.rollout import SAMPLES

        if sample not in SAMPLES:
            raise ValueError(f"serve: --sample must be one of {list(SAMPLES)}, got {sample!r}")
        self.sample = sample

        if adapter is not None and metanet is not None:
            raise ValueError("serve: give --adapter or --metanet, not both")
        if (metanet is None) != (evidence is None):
            raise ValueError("serve: --metanet needs --evidence (a demo video of the task), and --evidence a --metanet")
        self.backbone_dir = Path(backbone_dir)
        self.bb = load_backbone(self.backbone_dir)
        self.pre, self.post = self.bb.make_processors()
        self.size = tuple(self.bb.policy.config.image_resolution)
        self.metanet, self.evidence, self.wrist = metanet, evidence, wrist_evidence
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self.keep = max(1, keep)
        self._merged: OrderedDict[str, torch.nn.Module] = OrderedDict()
        self.mode = "metanet" if metanet else "adapter" if adapter else "base"
        self.fixed = None  # the one policy served, unless a meta-network makes one per prompt
        if adapter is not None:
            self.fixed = load_merged(self.bb.policy, adapter)
        elif metanet is None:
            self.fixed = self.bb.policy
        if self.fixed is not None:
            self.fixed.eval()
        self.metadata = {"policy": "wizard", "mode": self.mode, "backbone": str(self.backbone_dir),
                         "backbone_id": backbone_id(self.backbone_dir), "adapter": str(adapter) if adapter else None,
                         "metanet": str(metanet) if metanet else None, "image_size": list(self.size),
                         "action_dim": 7, "action_horizon": int(self.bb.policy.config.chunk_size),
                         "observation_keys": [*OPENPI_IMAGES, OPENPI_STATE, "prompt"]}

    def _evidence_key(self, prompt: str) -> str:
        h = hashlib.sha256(prompt.encode())
        for f in (self.evidence, self.wrist):
            if f is not None:
                h.update(Path(f).read_bytes())
        return h.hexdigest()[:16]

    def policy_for(self, prompt: str) -> torch.nn.Module:
        if self.fixed is not None:
            return self.fixed
        import tempfile

        from wizard_core.lora import load_merged
        from wizard_core.metanet.adapt import adapt

        key = self._evidence_key(prompt)
        if key in self._merged:
            self._merged.move_to_end(key)
            return self._merged[key]
        root = self.cache_dir or Path(tempfile.gettempdir()) / "wizard-serve"
        out = root / key
        if not (out / "adapter_model.safetensors").is_file():
            adapt(self.metanet, prompt, out, video=self.evidence, wrist_video=self.wrist, backbone_dir=self.backbone_dir,
                  force=True)
        policy = load_merged(self.bb.policy, out)
        policy.eval()
        self._merged[key] = policy
        while len(self._merged) > self.keep:
            self._merged.popitem(last=False)
        return policy

    @torch.no_grad()
    def infer(self, obs) -> dict:
        """`obs` may carry `seed` (an int): the flow-matching noise generator is seeded with it
        first, as the evaluate stage seeds an episode (`wizard libero-client` sends it); with
        `sample` "zero" no noise is drawn and the same observation gives the same chunk."""
        from wizard_core.sim.rollout import predict_chunk

        batch, prompt = to_batch(obs, self.size)
        if "seed" in obs:
            if not isinstance(obs["seed"], int | np.integer) or isinstance(obs["seed"], bool):
                raise ObservationError(f"seed: expected an integer, got {obs['seed']!r}")
            torch.manual_seed(int(obs["seed"]))
        policy = self.policy_for(prompt)
        chunk = predict_chunk(policy, self.pre(batch), self.sample)  # (1, H, 7), normalised
        actions = np.stack([self.post(chunk[:, i])[0].numpy() for i in range(chunk.shape[1])])
        return {"actions": actions.astype(np.float32)}
