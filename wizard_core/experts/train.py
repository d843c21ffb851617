"""Base VLA pretraining, per-task LoRA experts (phase 1) and variance snapshots (phase 2)
(paper App. E "Two-stage LoRA fine-tuning"), all on the shared training loop.

pretrain    the tiny pi0.5, all weights, multi-task on the pretraining suite's training
            episodes with pi0.5's flow-matching loss through its own processors -> backbone/
expert      frozen backbone + LoRA on one task's training episodes -> experts/<suite>/<NN>/
            (PEFT adapter, optimiser state in checkpoint/, curve)
snapshots   resume the expert's adapter *and* AdamW state, low lr, save the LoRA tensors every
            k steps -> snapshots/<suite>/<NN>/step-XXXXXX.safetensors + index.json
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from wizard_core.backbone.compile import compiled_forward
from wizard_core.data.buffer import EpisodeBuffer
from wizard_core.data.demos import DemoSet
from wizard_core.data.splits import episodes_of, pretrain_tasks, read_splits
from wizard_core.experts.offline import offline_action_error
from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.digest import adapter_digest
from wizard_core.train import TrainConfig, train
from wizard_core.train.loop import checkpoint_fingerprint


@dataclass
class PolicyTrainConfig:
    """A policy training run: the loop's settings plus data options.

    `compile`: run pi0.5's inner forward through torch.compile while training
    (`wizard_core.backbone.compile`; 1.5-1.8x the steps per second on the tiny CPU backbone after a
    one-off compile; eager where no C++ compiler is found).

    Step budget: `train.steps`, or, where `epochs` is set, that many passes over the run's
    training frames, ceil(epochs * frames / batch_size) steps, at least `min_steps` and at most
    `train.steps` (then the cap). A task with long episodes gets the steps its frames need, a
    short one no more than it uses; the warm-up and cosine schedule follow the resolved budget.
    """

    train: TrainConfig = field(default_factory=TrainConfig)
    image_shift: int = 4  # random-shift augmentation (pixels)
    max_episodes_per_task: int | None = None
    compile: bool = False
    epochs: float | None = None
    min_steps: int = 0

    def __post_init__(self):
        if self.epochs is not None and self.epochs <= 0:
            raise ValueError(f"epochs must be positive or null, got {self.epochs}")
        if not 0 <= self.min_steps <= self.train.steps:
            raise ValueError(f"min_steps must be in [0, train.steps={self.train.steps}], got {self.min_steps}")
        if self.epochs is not None and self.min_steps < self.train.warmup_steps:
            raise ValueError(f"min_steps ({self.min_steps}) must cover train.warmup_steps ({self.train.warmup_steps}) "
                             "when epochs is set")

    def resolved(self, frames: int) -> TrainConfig:
        """The loop's settings for a run over `frames` training frames (see the step budget)."""
        if self.epochs is None:
            return self.train
        steps = math.ceil(self.epochs * frames / self.train.batch_size)
        return replace(self.train, steps=min(self.train.steps, max(self.min_steps, steps)))


@dataclass
class SnapshotConfig:
    train: TrainConfig = field(default_factory=lambda: TrainConfig(steps=500, lr=1e-5, min_lr=1e-7, warmup_steps=0))
    every: int = 50  # save the LoRA tensors every k steps

    def __post_init__(self):
        if self.every <= 0 or self.every > self.train.steps:
            raise ValueError(f"snapshots.every must be in [1, steps={self.train.steps}], got {self.every}")


def training_sets(demos_roots: list[Path], task_ids: list[str] | None, split: str = "train",
                  limit: int | None = None) -> list[tuple[DemoSet, list[int]]]:
    """(DemoSet, episodes) of the given split for the tasks (all tasks of the roots if None)."""
    out = []
    for root in demos_roots:
        ds = DemoSet(root)
        splits = read_splits(root)
        eps = []
        for tid in sorted(splits["tasks"]):
            if task_ids is not None and tid not in task_ids:
                continue
            chosen = episodes_of(splits, tid, split)
            eps += chosen[:limit] if limit else chosen
        if eps:
            out.append((ds, eps))
    if not out:
        raise ValueError(f"no {split} episodes for tasks {task_ids} in {[str(r) for r in demos_roots]}")
    return out


def _policy_loss(pre):
    def loss_fn(model, batch):
        loss, info = model(pre(batch))
        return loss, {}
    return loss_fn


def _curve_csv(curve: list[dict]) -> str:
    return "step,loss,lr\n" + "".join(f"{r['step']},{r['loss']},{r['lr']}\n" for r in curve)


def run_pretrain(bcfg, demos_roots: list[Path], out_dir: Path, cfg: PolicyTrainConfig) -> dict:
    """The pretrain stage: the base VLA of `bcfg` (a BackboneConfig) into out_dir. A tiny
    backbone is trained on `demos_roots` (`pretrain`); a pretrained checkpoint is saved as it is
    (then the result is {"copied": <checkpoint>})."""
    from wizard_core.backbone import build_backbone

    bb = build_backbone(bcfg)
    if bcfg.kind == "pretrained":
        bb.save(out_dir)
        return {"copied": str(bcfg.checkpoint)}
    return pretrain(bb, demos_roots, out_dir, cfg)


def pretrain(backbone, demos_roots: list[Path], out_dir: Path, cfg: PolicyTrainConfig, progress: bool = True) -> dict:
    """Train every weight of `backbone` on the training episodes of `demos_roots`' pretraining
    tasks (their meta-training tasks stay new to the base); save it."""
    pc = backbone.policy.config
    tasks = [t for r in demos_roots for t in pretrain_tasks(read_splits(r))]
    buf = EpisodeBuffer.from_demos(training_sets(demos_roots, tasks, "train", cfg.max_episodes_per_task),
                                   pc.image_resolution[0], pc.chunk_size)
    backbone.stats = buf.stats()
    pre, _ = backbone.make_processors(backbone.stats)
    for p in backbone.policy.parameters():
        p.requires_grad_(True)
    work = out_dir.parent / f".{out_dir.name}.train"
    tc = cfg.resolved(len(buf))
    with compiled_forward(backbone.policy, cfg.compile):
        res = train(backbone.policy, lambda s, r, w: buf.sample(s, tc.batch_size, tc.seed, r, w, cfg.image_shift),
                    _policy_loss(pre), tc, work, name="pretrain", progress=progress,
                    fingerprint={"data": buf.digest(), "image_shift": cfg.image_shift})
    backbone.policy.eval()
    backbone.meta["pretrain"] = {"episodes": len(buf.episodes), "frames": len(buf), "steps": res.steps,
                                 "final_loss": res.final_loss, "seconds": res.seconds,
                                 "samples_per_s": res.samples_per_s}
    backbone.save(out_dir)
    atomic_write_text(out_dir / "curve.csv", _curve_csv(res.curve))
    shutil.rmtree(work, ignore_errors=True)  # the resume state outlives no finished run
    return backbone.meta["pretrain"]


@contextlib.contextmanager
def _lora_model(policy, attach, copy_base: bool):
    """The policy with LoRA layers from `attach(base)`: on a copy of the frozen policy, or, with
    `copy_base=False` (a base too large to hold twice), on the policy itself, unloaded back to
    the plain base modules on exit."""
    pm = attach(copy.deepcopy(policy) if copy_base else policy)
    try:
        yield pm
    finally:
        if not copy_base:
            pm.unload()


def _attach_from(lora, init: Path | None):
    """How the LoRA layers start: fresh (`attach_lora`: the seeded shared A0, B = 0), or, with
    `init`, a copy of the adapter folder there (trainable), whose settings must be `lora`'s."""
    from wizard_core.lora import LoraConfigError, attach_lora, load_adapter

    if init is None:
        return lambda p: attach_lora(p, lora)
    cfg_file = Path(init) / "adapter_config.json"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"LoRA init {init} has no adapter_config.json")
    have = json.loads(cfg_file.read_text())
    if (have.get("r"), float(have.get("lora_alpha", 0))) != (lora.rank, float(lora.alpha)):
        raise LoraConfigError(f"LoRA init {cfg_file}: rank {have.get('r')} / alpha {have.get('lora_alpha')}, but the "
                              f"lora section asks for rank {lora.rank} / alpha {lora.alpha}")
    return lambda p: load_adapter(p, init, is_trainable=True)


def train_lora(backbone, lora, sets: list[tuple[DemoSet, list[int]]], cfg: PolicyTrainConfig, out_dir: Path,
               name: str, progress: bool = True, copy_base: bool = True, init: Path | None = None):
    """LoRA on a copy of the frozen backbone (see `_lora_model`) over the given episodes; saves
    `out_dir/adapter` and `out_dir/curve.csv`. Shared by the experts and the MT-VLA baseline.
    `init`: an adapter folder to start from (see `_attach_from`). -> (buffer, TrainResult)."""
    from wizard_core.lora import save_adapter

    pc = backbone.policy.config
    buf = EpisodeBuffer.from_demos(sets, pc.image_resolution[0], pc.chunk_size)
    pre, _ = backbone.make_processors()
    torch.manual_seed(cfg.train.seed)
    tc = cfg.resolved(len(buf))
    fingerprint = {"data": buf.digest(), "image_shift": cfg.image_shift}
    if init is not None:
        fingerprint["init"] = adapter_digest(Path(init))
    with _lora_model(backbone.policy, _attach_from(lora, init), copy_base) as pm:
        with compiled_forward(pm, cfg.compile):
            res = train(pm, lambda s, r, w: buf.sample(s, tc.batch_size, tc.seed, r, w, cfg.image_shift),
                        _policy_loss(pre), tc, out_dir, name=name, progress=progress, fingerprint=fingerprint)
        save_adapter(pm, out_dir / "adapter")
    atomic_write_text(out_dir / "curve.csv", _curve_csv(res.curve))
    return buf, res


def train_expert(backbone, lora, task_id: str, demos_root: Path, out_dir: Path, cfg: PolicyTrainConfig,
                 progress: bool = True, offline: bool = True, copy_base: bool = True, init: Path | None = None) -> dict:
    """Phase 1: LoRA on the frozen backbone, this task's training episodes only. `offline`:
    score the expert against the base on the held-out episodes (else `heldout_action_error` is
    null); `copy_base`, `init` (an adapter to start from, e.g. its scene's): see `train_lora`."""
    from wizard_core.lora import load_merged

    sets = training_sets([demos_root], [task_id], "train", cfg.max_episodes_per_task)
    buf, res = train_lora(backbone, lora, sets, cfg, out_dir, f"expert[{task_id}]", progress, copy_base, init)
    err = None
    if offline:  # offline action error (DESIGN §3) on the task's held-out episodes: the expert vs the frozen base
        pre, post = backbone.make_processors()
        err = {"base": offline_action_error(backbone.policy, pre, post, demos_root, task_id)["action_error"],
               "expert": offline_action_error(load_merged(backbone.policy, out_dir / "adapter"),
                                              pre, post, demos_root, task_id)["action_error"]}
    info = {"task_id": task_id, "episodes": len(buf.episodes), "frames": len(buf), "steps": res.steps,
            "final_loss": res.final_loss, "seconds": res.seconds, "samples_per_s": res.samples_per_s,
            "heldout_action_error": err,
            "lora": asdict(lora), "train": asdict(cfg.resolved(len(buf))), "epochs": cfg.epochs,
            "init": None if init is None else {"adapter": str(init), "hash": adapter_digest(Path(init))},
            "adapter_hash": adapter_digest(out_dir / "adapter")}
    atomic_write_text(out_dir / "expert.json", json.dumps(info, indent=1))
    return info


def train_snapshots(backbone, task_id: str, demos_root: Path, expert_dir: Path, out_dir: Path,
                    cfg: SnapshotConfig, image_shift: int = 4, progress: bool = True, copy_base: bool = True) -> dict:
    """Phase 2: resume the expert's LoRA and AdamW state, save the LoRA every `every` steps.
    `copy_base`: see `train_lora`."""
    from wizard_core.io.tensors import save_file
    from wizard_core.lora import load_adapter, lora_state_dict

    pc = backbone.policy.config
    expert = json.loads((expert_dir / "expert.json").read_text())
    buf = EpisodeBuffer.from_demos(training_sets([demos_root], [task_id], "train"), pc.image_resolution[0], pc.chunk_size)
    pre, _ = backbone.make_processors()
    out_dir.mkdir(parents=True, exist_ok=True)
    saved = []

    def on_step(step: int, model, rec: dict) -> None:
        if step % cfg.every:
            return
        name = f"step-{step:06d}.safetensors"
        sd = {k: v.detach().cpu().contiguous() for k, v in lora_state_dict(model).items()}
        tmp = out_dir / f".{name}.tmp"
        save_file(sd, str(tmp), metadata={"task": task_id, "step": str(step), "lr": str(rec["lr"]),
                                          "loss": str(rec["loss"]), "parent_expert": expert["adapter_hash"]})
        tmp.replace(out_dir / name)
        saved.append({"step": step, "file": name, "lr": rec["lr"], "loss": rec["loss"]})

    work = out_dir / ".train"
    attach = lambda p: load_adapter(p, expert_dir / "adapter", is_trainable=True)  # noqa: E731
    with _lora_model(backbone.policy, attach, copy_base) as pm:
        res = train(pm, lambda s, r, w: buf.sample(s, cfg.train.batch_size, cfg.train.seed + 1, r, w, image_shift),
                    _policy_loss(pre), cfg.train, work, name=f"snapshots[{task_id}]",
                    init_optimizer_from=expert_dir / "checkpoint", on_step=on_step, progress=progress,
                    fingerprint={"data": buf.digest(), "image_shift": image_shift, "every": cfg.every,
                                 "parent": checkpoint_fingerprint(expert_dir / "checkpoint")})
    # a resumed run re-lists what its checkpointed part saved; any other file is a stale run's
    by_step = {s["step"]: s for s in saved}
    for f in out_dir.glob("step-*.safetensors"):
        if int(f.stem.split("-")[1]) > res.resumed_from and int(f.stem.split("-")[1]) not in by_step:
            f.unlink()
    files = sorted(out_dir.glob("step-*.safetensors"))
    entries = [by_step.get(int(f.stem.split("-")[1]), {"step": int(f.stem.split("-")[1]), "file": f.name}) for f in files]
    index = {"task_id": task_id, "parent_expert": expert["adapter_hash"], "snapshots": entries,
             "train": asdict(cfg.train), "every": cfg.every, "seconds": res.seconds}
    atomic_write_text(out_dir / "index.json", json.dumps(index, indent=1))
    return index
