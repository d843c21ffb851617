"""The one training loop, on HF Accelerate: single process on CPU by default, data-parallel
unchanged under `accelerate launch` / `torchrun` (gloo on CPU, NCCL on GPU), bf16 autocast on
GPU, resumable from its last checkpoint.

The caller supplies `batch_fn(step, rank, world) -> batch` (deterministic in `step`, so a
resumed run sees the same data) and `loss_fn(model, batch) -> (loss, parts)`. Checkpoints hold
the trainable weights, optimiser and scheduler state and RNG states, as safetensors + JSON
(no pickle), written atomically every `checkpoint_every` steps. A non-finite loss stops
training with an error naming the run and step; nothing already saved is overwritten.

A checkpoint records the run's fingerprint: the loop's settings, a digest of the model's
weights at the start (frozen ones included) and whatever the caller adds (a digest of the
training data). Only a checkpoint with the same fingerprint is resumed; any other is removed
with a message, so a rerun after a changed setting, base or dataset trains from scratch.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from wizard_core.errors import UserError
from wizard_core.io.atomic import atomic_dir, atomic_write_text
from wizard_core.io.digest import tensor_digest
from wizard_core.io.progress import progress_bar
from wizard_core.train.config import TrainConfig

CKPT = "checkpoint"


class TrainingError(UserError, RuntimeError):
    pass


@dataclass
class TrainResult:
    steps: int
    final_loss: float
    seconds: float
    samples_per_s: float
    resumed_from: int
    curve: list[dict] = field(default_factory=list)


def lr_lambda(cfg: TrainConfig) -> Callable[[int], float]:
    def f(step: int) -> float:
        if cfg.warmup_steps and step < cfg.warmup_steps:
            return (step + 1) / cfg.warmup_steps
        span = max(1, cfg.steps - cfg.warmup_steps)
        progress = min(1.0, (step - cfg.warmup_steps) / span)
        floor = cfg.min_lr / cfg.lr
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress))
    return f


def make_optimizer(params, cfg: TrainConfig, cuda: bool):
    kind = cfg.optimizer
    if kind == "auto":
        kind = "adamw"
        if cuda:
            try:
                import bitsandbytes  # noqa: F401

                kind = "adamw8bit"
            except ImportError:
                pass
    if kind == "adamw8bit":
        try:
            import bitsandbytes as bnb
        except ImportError as e:
            raise TrainingError("train.optimizer adamw8bit needs bitsandbytes (pip install -e '.[cuda]') "
                                "and a CUDA GPU; use optimizer: adamw on this machine") from e

        return bnb.optim.AdamW8bit(params, lr=cfg.lr, betas=(cfg.beta1, cfg.beta2),
                                   weight_decay=cfg.weight_decay), kind
    # fused: one kernel for all tensors, the same update (a tiny LoRA step on CPU: 231 -> 209 ms)
    params = list(params)
    fused = all(p.device.type in ("cpu", "cuda") and p.dtype.is_floating_point for p in params)
    return torch.optim.AdamW(params, lr=cfg.lr, betas=(cfg.beta1, cfg.beta2),
                             weight_decay=cfg.weight_decay, fused=fused), kind


# -- safetensors checkpoints of optimiser state --------------------------------------------
def _flatten_state(sd: dict, prefix: str, tensors: dict, meta: dict) -> None:
    for k, v in sd.items():
        key = f"{prefix}{k}"
        if torch.is_tensor(v):
            tensors[key] = v.detach().cpu().contiguous()
        elif isinstance(v, dict):
            _flatten_state(v, key + "/", tensors, meta)
        else:
            meta[key] = v


def _unflatten_state(tensors: dict, meta: dict) -> dict:
    out: dict = {}
    for flat, v in list(tensors.items()) + list(meta.items()):
        parts = flat.split("/")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = v
    return out


def save_optimizer_state(opt, path: Path) -> None:
    """Optimiser state dict -> `optimizer.safetensors` + `optimizer.json` in `path`."""
    from wizard_core.io.tensors import save_file

    sd = opt.state_dict()
    tensors, meta = {}, {}
    _flatten_state({"state": sd["state"]}, "", tensors, meta)
    save_file(tensors, str(path / "optimizer.safetensors"))
    atomic_write_text(path / "optimizer.json", json.dumps({"param_groups": sd["param_groups"], "meta": meta}))


def load_optimizer_state(opt, path: Path) -> None:
    from safetensors.torch import load_file

    tensors = load_file(str(path / "optimizer.safetensors"))
    info = json.loads((path / "optimizer.json").read_text())
    nested = _unflatten_state(tensors, info["meta"])
    state = {int(k): v for k, v in nested.get("state", {}).items()}
    groups = info["param_groups"]
    opt.load_state_dict({"state": state, "param_groups": groups})


def run_fingerprint(model: torch.nn.Module, cfg: TrainConfig, extra: dict | None) -> str:
    """What a checkpoint of this run must match to be resumed (see the module docstring)."""
    from dataclasses import asdict

    state = list(model.state_dict().items())
    body = {"train": asdict(cfg), "trainable": sorted(n for n, p in model.named_parameters() if p.requires_grad),
            "weights": tensor_digest(state), "extra": extra or {}}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:24]


def _trainable(model) -> dict[str, torch.nn.Parameter]:
    return {n: p for n, p in model.named_parameters() if p.requires_grad}


def save_checkpoint(path: Path, model, opt, sched, step: int, curve: list[dict], fingerprint: str = "") -> None:
    from wizard_core.io.tensors import save_file

    with atomic_dir(path) as tmp:
        save_file({n: p.detach().cpu().contiguous() for n, p in _trainable(model).items()},
                  str(tmp / "trainable.safetensors"))
        save_optimizer_state(opt, tmp)
        rng = {"torch": torch.get_rng_state()}
        if torch.cuda.is_available():
            rng["cuda"] = torch.cuda.get_rng_state()
        save_file(rng, str(tmp / "rng.safetensors"))
        atomic_write_text(tmp / "state.json", json.dumps({"step": step, "scheduler": sched.state_dict(),
                                                          "curve": curve, "fingerprint": fingerprint}))


def checkpoint_fingerprint(path: Path) -> str | None:
    """The fingerprint a checkpoint folder records (None: no readable checkpoint there)."""
    try:
        return str(json.loads((Path(path) / "state.json").read_text()).get("fingerprint", ""))
    except (OSError, ValueError):
        return None


def load_checkpoint(path: Path, model, opt, sched) -> tuple[int, list[dict]]:
    from safetensors.torch import load_file

    weights = load_file(str(path / "trainable.safetensors"))
    params = _trainable(model)
    missing = set(params) - set(weights)
    if missing:
        raise TrainingError(f"checkpoint {path} lacks {len(missing)} trainable tensor(s), e.g. {sorted(missing)[:3]}")
    with torch.no_grad():
        for n, p in params.items():
            p.copy_(weights[n].to(p.device, p.dtype))
    load_optimizer_state(opt, path)
    state = json.loads((path / "state.json").read_text())
    sched.load_state_dict(state["scheduler"])
    rng = load_file(str(path / "rng.safetensors"))
    torch.set_rng_state(rng["torch"])
    if "cuda" in rng and torch.cuda.is_available():
        torch.cuda.set_rng_state(rng["cuda"])
    return int(state["step"]), list(state["curve"])


def train(
    model: torch.nn.Module,
    batch_fn: Callable[[int, int, int], Any],
    loss_fn: Callable[[torch.nn.Module, Any], tuple[torch.Tensor, dict]],
    cfg: TrainConfig,
    out_dir: str | Path,
    name: str = "train",
    init_optimizer_from: str | Path | None = None,
    on_step: Callable[[int, torch.nn.Module, dict], None] | None = None,
    progress: bool = True,
    fingerprint: dict | None = None,
) -> TrainResult:
    """Train `model`'s trainable parameters for `cfg.steps` optimiser steps.

    `out_dir/checkpoint/` holds the latest checkpoint; an existing one is resumed. Without one,
    `init_optimizer_from` (a checkpoint dir) seeds the optimiser state (phase 2 resumes phase 1's
    AdamW moments this way). `on_step(step, model, record)` runs after each optimiser step on
    the main process (snapshots use it). `fingerprint`: what else the run depends on (a digest
    of its data), recorded with the checkpoint; a checkpoint that does not match is not resumed.
    """
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs, set_seed

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    cuda = torch.cuda.is_available()
    precision = cfg.precision if cfg.precision != "auto" else ("bf16" if cuda else "no")
    # LoRA on the last VLM layer and the lm_heads gets no gradient (DESIGN §4): DDP must allow it.
    acc = Accelerator(mixed_precision=precision, cpu=not cuda, gradient_accumulation_steps=1,
                      kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)])
    set_seed(cfg.seed)
    params = [p for p in model.parameters() if p.requires_grad]
    if not params:
        raise TrainingError(f"{name}: the model has no trainable parameters")
    opt, opt_kind = make_optimizer(params, cfg, cuda)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg))
    start, curve = 0, []
    ckpt = out_dir / CKPT
    fp = run_fingerprint(model, cfg, fingerprint)
    found = checkpoint_fingerprint(ckpt)
    if found is not None and found != fp:
        shutil.rmtree(ckpt)
        print(f"{name}: {ckpt} was made with other settings, weights or data "
              f"(fingerprint {found or 'none'} != {fp}); removed, training from scratch")
        found = None
    if found is not None:
        start, curve = load_checkpoint(ckpt, model, opt, sched)
    elif init_optimizer_from is not None:
        load_optimizer_state(opt, Path(init_optimizer_from))
        for g in opt.param_groups:  # the new schedule's lr, not the old one
            g["lr"] = cfg.lr * lr_lambda(cfg)(0)
            g["initial_lr"] = cfg.lr
    model, opt = acc.prepare(model, opt)
    world, rank = acc.num_processes, acc.process_index
    if cfg.batch_size % world:
        raise TrainingError(f"{name}: batch_size {cfg.batch_size} is not divisible by {world} processes")

    t0 = time.perf_counter()
    samples = 0
    log_path = out_dir / "train_log.jsonl"
    if acc.is_main_process:  # the log restarts from what the checkpoint knows (no duplicates)
        atomic_write_text(log_path, "".join(json.dumps(r) + "\n" for r in curve))
    loss_value = float("nan")
    with progress_bar(name, cfg.steps, start, enabled=progress and acc.is_main_process and start < cfg.steps) as bar:
        for step in range(start, cfg.steps):
            model.train()
            parts_acc: dict[str, float] = {}
            loss_sum = 0.0
            for micro in range(cfg.grad_accum):
                batch = batch_fn(step * cfg.grad_accum + micro, rank, world)
                with acc.autocast():
                    loss, parts = loss_fn(model, batch)
                if not torch.isfinite(loss.detach()):
                    raise TrainingError(f"{name}: non-finite loss {float(loss)} at step {step}")
                acc.backward(loss / cfg.grad_accum)
                loss_sum += float(loss.detach()) / cfg.grad_accum
                for k, v in parts.items():
                    parts_acc[k] = parts_acc.get(k, 0.0) + float(v) / cfg.grad_accum
            if cfg.grad_clip:
                acc.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            sched.step()
            opt.zero_grad(set_to_none=True)
            samples += cfg.batch_size * cfg.grad_accum
            loss_t = torch.tensor([loss_sum], device=acc.device)
            loss_value = float(acc.reduce(loss_t, reduction="mean"))
            rec = {"step": step + 1, "loss": loss_value, "lr": sched.get_last_lr()[0], **parts_acc}
            if acc.is_main_process:
                if (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps:
                    curve.append(rec)
                    with open(log_path, "a") as f:
                        f.write(json.dumps(rec) + "\n")
                if on_step is not None:
                    on_step(step + 1, acc.unwrap_model(model), rec)
                bar.update(step + 1, info=f"loss {loss_value:.4f}")
            if cfg.checkpoint_every and (step + 1) % cfg.checkpoint_every == 0 and step + 1 < cfg.steps:
                acc.wait_for_everyone()
                if acc.is_main_process:
                    save_checkpoint(ckpt, acc.unwrap_model(model), opt, sched, step + 1, curve, fp)
                acc.wait_for_everyone()
            if os.environ.get("WIZARD_TEST_DIE_AT_STEP") == str(step + 1):  # test hook: simulate a kill
                os._exit(17)
    acc.wait_for_everyone()
    if acc.is_main_process:
        save_checkpoint(ckpt, acc.unwrap_model(model), opt, sched, cfg.steps, curve, fp)
    if start >= cfg.steps and curve:  # a finished run with the same fingerprint: its own last loss
        loss_value = float(curve[-1]["loss"])
    dt = time.perf_counter() - t0
    return TrainResult(cfg.steps, loss_value, dt, samples / dt if dt > 0 else 0.0, start, curve)
