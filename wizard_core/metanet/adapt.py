"""`wizard adapt`: a new task's evidence (prompt + an mp4, or an episode of a LeRobot dataset)
-> a loadable PEFT adapter, with the frozen backbone as encoder and a trained meta-network."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from wizard_core.errors import UserError


class EvidenceError(UserError, ValueError):
    pass


def read_video(path: str | Path, k: int, choice: str = "uniform", seed: int = 0) -> np.ndarray:
    """K frames of an mp4 (any PyAV-readable video) -> (K, 3, H, W) float32 in [0, 1]. Two
    passes (count, then keep only the K chosen frames), so memory does not grow with the length."""
    from wizard_core.data.demos import frame_offsets

    path = Path(path)
    if not path.is_file():
        raise EvidenceError(f"video not found: {path}")
    try:
        import av

        with av.open(str(path)) as c:
            n = sum(1 for _ in c.decode(video=0))
        if not n:
            raise EvidenceError(f"video {path} has no frames")
        idx = frame_offsets(n, k, choice, seed)
        wanted, kept = set(idx), {}
        with av.open(str(path)) as c:
            for i, f in enumerate(c.decode(video=0)):
                if i in wanted:
                    kept[i] = f.to_ndarray(format="rgb24")
    except EvidenceError:
        raise
    except Exception as e:  # PyAV raises many kinds
        raise EvidenceError(f"cannot read video {path}: {e}") from e
    return np.stack([kept[i] for i in idx]).transpose(0, 3, 1, 2).astype(np.float32) / 255.0


def adapt(checkpoint: str | Path, prompt: str, out: str | Path, video: str | Path | None = None,
          wrist_video: str | Path | None = None, dataset: str | Path | None = None, episode: int | None = None,
          backbone_dir: str | Path | None = None, params: str | Path = "params.yaml", force: bool = False) -> dict:
    """One forward pass of the meta-network -> a PEFT adapter at `out`. An existing `out` that
    is not an adapter folder is refused (its files would be replaced) unless `force`."""
    import json
    import time

    from wizard_core.backbone import load_backbone
    from wizard_core.backbone.build import backbone_id
    from wizard_core.backbone.tokenizer import check_prompt, unseen_words
    from wizard_core.embed.encoder import EmbedConfig, PrefixEncoder
    from wizard_core.io.config import from_dict, load_section
    from wizard_core.metanet.bundle import load_bundle
    from wizard_core.metanet.generate import AdapterTemplate, generate_state
    from wizard_core.metanet.train import load_metanet
    from wizard_core.params import lora_settings

    out = Path(out)
    if out.exists() and not force and (not out.is_dir() or (any(out.iterdir()) and not (out / "adapter_config.json").is_file())):
        raise FileExistsError(f"--out {out} exists and is not an adapter folder: its contents would be replaced "
                              "(pick another folder, or pass --force)")
    bundle = load_bundle(checkpoint)  # plan, mask, layout, LoRA settings: no meta-dataset needed
    net, target, info = load_metanet(checkpoint, bundle.mask)
    bb_dir = Path(backbone_dir or info.get("backbone", "artifacts/backbone"))
    want = bundle.meta.get("backbone_id")
    if want is not None and bb_dir.is_dir() and backbone_id(bb_dir) != want:
        raise EvidenceError(f"backbone {bb_dir} is not the one meta-network {checkpoint} was trained with "
                            f"(identity {backbone_id(bb_dir)} != {want}): pass --backbone with that backbone")
    bb = load_backbone(bb_dir)
    check_prompt(bb.tokenizer, prompt)
    ecfg = from_dict(EmbedConfig, info["embed"], where="embed") if "embed" in info else load_section(EmbedConfig, "embed", params)
    if (video is None) == (dataset is None):
        raise EvidenceError("give exactly one of --video or --dataset (with --episode)")
    if dataset is not None:
        from wizard_core.data.demos import DemoSet, frame_offsets

        ds = DemoSet(dataset)
        ep = ds.episode(int(episode if episode is not None else 0))
        cams = ds.frames(ep, frame_offsets(ep.length, ecfg.frames, ecfg.frame_choice, ecfg.seed), ecfg.cameras)
    else:
        cams = {"image": read_video(video, ecfg.frames, ecfg.frame_choice, ecfg.seed)}
        if "image2" in ecfg.cameras:
            if wrist_video is None:
                raise EvidenceError("this meta-network's evidence uses the wrist camera too: pass --wrist-video")
            cams["image2"] = read_video(wrist_video, ecfg.frames, ecfg.frame_choice, ecfg.seed)
    images = [torch.from_numpy(cams[c][k])[None] for k in range(ecfg.frames) for c in ecfg.cameras]
    h, _, _ = PrefixEncoder(bb).encode([prompt], images)  # (1, L, D)
    lay = bundle.meta["embedding_layout"]
    if h.shape[1] != lay["vision"][1]:
        raise EvidenceError(f"evidence embedding has length {h.shape[1]}, the meta-network was trained on "
                            f"{lay['vision'][1]} (frames/cameras/image size must match the embed stage)")
    z = bundle.slice_embedding(h[0], info["evidence"]["slice"])
    if info["evidence"].get("averaging") == "dataset":  # as in training: the fold's training tasks
        z = bundle.slice_embedding(bundle.pooled_evidence, info["evidence"]["slice"])
    t0 = time.perf_counter()
    state = generate_state(net, target, bundle.plan, z)
    dt = time.perf_counter() - t0
    from wizard_core.metanet.generate import adapter_settings

    settings = adapter_settings(bundle, lora_settings(params) if Path(params).is_file() else None)
    res = {"out": str(out), "seconds": dt, "parameters": sum(v.numel() for v in state.values()),
           "unseen_words": unseen_words(bb.tokenizer, prompt)}
    AdapterTemplate(bb.policy, settings).write(state, out, {"prompt": prompt, "generator": "wizard adapt"},
                                               files={"wizard_adapt.json": json.dumps({**res, "prompt": prompt}, indent=1)})
    return res
