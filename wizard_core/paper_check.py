"""`wizard check-paper`: the paper profile's path, step by step, on the real pi0.5 architecture
with seeded random weights, on this machine, with no hub.

It builds lerobot's `PI05Policy` at the real sizes (PaliGemma 2B + the 300M Gemma action expert,
SigLIP so400m at 224 px, a 257,152-token vocabulary) in bfloat16, saves it as a local lerobot
checkpoint (config.json + model.safetensors + tokenizer/ + normalisation stats), loads it back the
way `backbone.kind: pretrained` does, and runs one of each pipeline step on a small LeRobot LIBERO
dataset it writes (the hub dataset's schema at 256 px, imported at 224 px by the demos stage's
LeRobot path): a phase-1 LoRA step (r16, all linear layers), a phase-2 snapshot step resumed from
it, the evidence embedding, tokenization (5,929 tokens), a training step of the paper-size
meta-network, one generation, plain PEFT loading of the generated adapter, one `select_action`
and one LIBERO env step at 224 px through the evaluation path. Each step's time and peak RSS go
to a JSON file (peak RSS, and its anonymous part: the mapped checkpoint's pages count in RSS
while it is read).

`layers` / `vision_layers` / `vocab_size` shrink the depth and the vocabulary at the real widths
(the test suite's size); the full check leaves them unset. The base is held once: LoRA is attached
to it in place and unloaded after each training step (`copy_base=False`).
"""

from __future__ import annotations

import gc
import json
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

STEP_NAMES = ("build", "save", "load", "expert_step", "snapshot_step", "embed", "tokenize", "metanet_step",
              "generate", "peft_load", "select_action", "env_step")
PI05_VOCAB = 257152
PI05_TOKENS = 5929  # the real pi0.5's LoRA plan at r16 over all linear layers (rulebook `pi05`)
TASK = "libero_goal/00"


@dataclass
class PaperCheckConfig:
    """Sizes of the check. `None` depths are pi0.5's (18 Gemma layers, 27 SigLIP layers); with
    either set, the model is the real widths at that depth (built through the tiny patch)."""

    layers: int | None = None
    vision_layers: int | None = None
    vocab_size: int | None = PI05_VOCAB  # None: the local tokenizer's own (a test-size embedding)
    image_size: int = 224
    source_image_size: int = 256  # the LeRobot LIBERO datasets' frames
    rank: int = 16
    channels: list[int] = field(default_factory=lambda: [168, 128, 128, 1024])
    seed: int = 0
    episodes: int = 4  # in the written dataset: 2 train, 1 held out, 1 evidence
    frames: int = 8  # per episode

    def __post_init__(self):
        for name in ("layers", "vision_layers"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise ValueError(f"{name} must be positive or unset, got {v}")
        if self.image_size % 14:
            raise ValueError(f"image_size must be a multiple of SigLIP's patch 14, got {self.image_size}")
        if self.episodes < 3:
            raise ValueError(f"episodes must be at least 3 (train, held out, evidence), got {self.episodes}")

    @property
    def real(self) -> bool:
        return self.layers is None and self.vision_layers is None


class _PeakRSS:
    """Peak resident memory of this process while a step runs (sampled every 20 ms): all of it
    (VmRSS, which counts the pages of a memory-mapped checkpoint being read) and the anonymous
    part (RssAnon: what the process itself holds; mapped file pages are reclaimable cache)."""

    def __init__(self):
        self.peak = self.peak_anon = 0
        self._stop = threading.Event()

    @staticmethod
    def rss() -> tuple[int, int]:
        """-> (VmRSS, RssAnon) in bytes."""
        got = {}
        with open("/proc/self/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in ("VmRSS", "RssAnon"):
                    got[key] = int(value.split()[0]) * 1024
        return got.get("VmRSS", 0), got.get("RssAnon", got.get("VmRSS", 0))

    def _sample(self) -> None:
        total, anon = self.rss()
        self.peak, self.peak_anon = max(self.peak, total), max(self.peak_anon, anon)

    def _run(self):
        while not self._stop.wait(0.02):
            self._sample()

    def __enter__(self):
        self._sample()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self._sample()


def backbone_config(cfg: PaperCheckConfig):
    """The paper profile's backbone section at the check's depth."""
    from wizard_core.backbone import BackboneConfig
    from wizard_core.backbone.config import real_widths

    depths = {k: v for k, v in (("depth", cfg.layers), ("vision_depth", cfg.vision_layers)) if v is not None}
    tiny = real_widths(**depths)  # pi0.5's own depths where unset
    return BackboneConfig(kind="tiny", image_size=cfg.image_size, chunk_size=50, n_action_steps=50,
                          tokenizer_max_length=200, dtype="bfloat16", seed=cfg.seed, tiny=tiny)


def build_random(cfg: PaperCheckConfig):
    """The policy with seeded random weights, built as lerobot builds it (initialised in float32,
    then cast to bfloat16 but for the vision tower, the norms and the action projections, which
    stay float32), and a local tokenizer at `cfg.vocab_size`. The weights are initialised on the
    process's device (`WIZARD_DEVICE`): on a GPU in seconds, where a CPU's two cores take minutes."""
    from lerobot.policies.pi05.modeling_pi05 import PI05Policy

    from wizard_core.backbone import Backbone, policy_config, tiny_pi05_patch
    from wizard_core.backbone.tokenizer import build_tokenizer
    from wizard_core.io.device import default_device
    from wizard_core.libero.tasks import all_prompts

    bcfg = backbone_config(cfg)
    tokenizer = build_tokenizer(all_prompts(), vocab_size=cfg.vocab_size)
    vocab = len(tokenizer)
    torch.manual_seed(cfg.seed)
    dev = default_device()
    with torch.device(dev):
        if cfg.real and cfg.vocab_size == PI05_VOCAB:
            policy = PI05Policy(policy_config(bcfg, device=dev))  # lerobot's own gemma_2b / gemma_300m configs
            meta = {"kind": "pretrained", "random_weights": True, "seed": cfg.seed}
        else:
            with tiny_pi05_patch(bcfg.tiny, vocab):
                policy = PI05Policy(policy_config(bcfg, device=dev))
            meta = {"kind": "tiny", "vocab_size": vocab, "random_weights": True, "seed": cfg.seed}
    policy.eval()
    return Backbone(policy, tokenizer, bcfg, meta=meta)


def rulebook(cfg: PaperCheckConfig):
    """The `pi05` rulebook; at a test-size vocabulary its two lm_head components' chunk counts
    (503 for 257,152 rows) are derived from the shapes instead."""
    from wizard_core.tokenize import Rulebook

    rb = Rulebook.load("pi05")
    if cfg.vocab_size == PI05_VOCAB:
        return rb
    data = rb.to_dict()
    for c in data["components"]:
        if c["group"].endswith("lm_head"):
            c["down_chunks"] = None
    return Rulebook(data, source=f"pi05 with derived lm_head chunks (vocabulary {cfg.vocab_size})")


def write_dataset(root: Path, cfg: PaperCheckConfig) -> Path:
    """A LeRobot-format dataset in the LIBERO datasets' schema (two cameras, 8-D state, 7-D
    action, the task's prompt) with seeded random frames."""
    from wizard_core.data.write import DemoWriter
    from wizard_core.libero.tasks import parse_task_id

    task = parse_task_id(TASK)
    rng = np.random.default_rng(cfg.seed)
    s, n = cfg.source_image_size, cfg.frames
    with DemoWriter(root, "libero", fps=10, image_size=s, scripted=False) as w:
        for _ in range(cfg.episodes):
            frames = {k: rng.integers(0, 255, size=(n, s, s, 3)).astype(np.uint8) for k in ("image", "image2")}
            w.add_episode(frames, rng.normal(size=(n, 8)).astype(np.float32),
                          rng.uniform(-1, 1, size=(n, 7)).astype(np.float32), task.language, task.task_id)
    (root / "wizard.json").unlink(missing_ok=True)  # a foreign dataset has no sidecar of ours
    return root


def run_check(cfg: PaperCheckConfig, out_json: Path, work: Path | None = None,
              log: Callable[[str], None] = print, steps: Callable | None = None) -> dict:
    """Run every step, print one line per step, write `out_json`; -> the report. `steps`:
    `(cfg, work, state, report) -> [(name, fn)]`, each fn returning its log detail (default:
    `paper_steps`). On a GPU each step also records its peak allocated GPU memory."""
    from wizard_core.io.atomic import atomic_write_text

    own = work is None
    work = Path(tempfile.mkdtemp(prefix="wizard-paper-check-")) if own else Path(work)
    work.mkdir(parents=True, exist_ok=True)
    gpu = torch.cuda.is_available()
    report = {"config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
              "device": torch.cuda.get_device_name() if gpu else "cpu", "torch": torch.__version__,
              "parameters": None, "tokens": None, "peak_rss_gb": 0.0, "peak_anon_gb": 0.0, "steps": [],
              "complete": False}
    state: dict = {}

    def step(name: str, fn: Callable[[], str]) -> None:
        if gpu:
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        with _PeakRSS() as mem:
            detail = fn()
            if gpu:
                torch.cuda.synchronize()
        rec = {"name": name, "seconds": round(time.perf_counter() - t0, 2), "peak_rss_gb": round(mem.peak / 2**30, 2),
               "peak_anon_gb": round(mem.peak_anon / 2**30, 2)}
        if gpu:
            rec["peak_gpu_gb"] = round(torch.cuda.max_memory_allocated() / 2**30, 2)
        report["steps"].append(rec)
        report["peak_rss_gb"] = max(report["peak_rss_gb"], rec["peak_rss_gb"])
        report["peak_anon_gb"] = max(report["peak_anon_gb"], rec["peak_anon_gb"])
        on_gpu = ""
        if gpu:
            report["peak_gpu_gb"] = max(report.get("peak_gpu_gb", 0.0), rec["peak_gpu_gb"])
            on_gpu = f", GPU {rec['peak_gpu_gb']:.2f} GB"
        log(f"{name:14s} {rec['seconds']:8.1f} s  peak {rec['peak_rss_gb']:6.2f} GB "
            f"({rec['peak_anon_gb']:.2f} anonymous{on_gpu})  {detail}")
        atomic_write_text(out_json, json.dumps(report, indent=1))  # a long check's steps so far survive a kill

    try:
        for name, fn in (steps or paper_steps)(cfg, work, state, report):
            step(name, fn)
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)
    report["complete"] = True
    atomic_write_text(out_json, json.dumps(report, indent=1))
    return report


def paper_steps(cfg: PaperCheckConfig, work: Path, state: dict, report: dict) -> list[tuple[str, Callable[[], str]]]:
    """The check's steps in `STEP_NAMES` order; they share `state` and fill `report`."""
    from wizard_core.backbone import load_backbone
    from wizard_core.data.buffer import EpisodeBuffer
    from wizard_core.data.demos import DemoSet
    from wizard_core.embed.encoder import EmbedConfig, PrefixEncoder
    from wizard_core.embed.stage import embed_episodes
    from wizard_core.experts.train import (
        PolicyTrainConfig,
        SnapshotConfig,
        train_expert,
        train_snapshots,
        training_sets,
    )
    from wizard_core.lora import LoraSettings, load_adapter
    from wizard_core.metanet import MetaNetConfig, MetaNetwork
    from wizard_core.metanet.config import LossConfig
    from wizard_core.metanet.generate import AdapterTemplate, generate_state
    from wizard_core.metanet.loss import ScaleStats
    from wizard_core.metanet.targets import ChunkTarget
    from wizard_core.sim.demos import DemosConfig, import_lerobot
    from wizard_core.tokenize import tokenize
    from wizard_core.tokenize.plans import plan_for_model
    from wizard_core.train import TrainConfig

    lora = LoraSettings(rank=cfg.rank, alpha=float(cfg.rank), targets="all-linear", init="gaussian")
    demos = work / "demos" / "libero_goal"

    def build():
        write_dataset(work / "lerobot", cfg)
        import_lerobot("libero_goal", DemosConfig(source="lerobot", root=str(work / "lerobot"), tasks=[0],
                                                  episodes_per_task=cfg.episodes, heldout=1, evidence=1,
                                                  image_size=cfg.image_size), demos)
        bb = build_random(cfg)
        sets = training_sets([demos], [TASK], "train")
        bb.stats = EpisodeBuffer.from_demos(sets, cfg.image_size, bb.policy.config.chunk_size).stats()
        state["bb"] = bb
        report["parameters"] = bb.num_parameters
        dtypes = sorted({str(p.dtype).removeprefix("torch.") for p in bb.policy.parameters()})
        return f"{bb.num_parameters / 1e9:.3f}B parameters ({', '.join(dtypes)}), vocabulary {len(bb.tokenizer):,}"

    def save():
        path = state["bb"].save(work / "backbone")
        size = (path / "model.safetensors").stat().st_size
        state.pop("bb")
        gc.collect()  # the module tree holds reference cycles: free the built copy before loading
        return f"{path.name}/model.safetensors {size / 2**30:.2f} GB"

    def load():
        state["bb"] = bb = load_backbone(work / "backbone")
        return f"{bb.num_parameters / 1e9:.3f}B parameters, stats for {sorted(bb.stats or {})}"

    # auto: bf16 autocast on a GPU, none on a CPU (Accelerate keeps one precision per process)
    one = {"steps": 1, "batch_size": 1, "warmup_steps": 0, "log_every": 1, "seed": cfg.seed, "precision": "auto"}

    def expert_step():
        pc = PolicyTrainConfig(train=TrainConfig(**one, checkpoint_every=1), image_shift=0)
        info = train_expert(state["bb"], lora, TASK, demos, work / "expert", pc, progress=False, offline=False,
                            copy_base=False)
        return f"loss {info['final_loss']:.4f}, {info['samples_per_s']:.3f} samples/s"

    def snapshot_step():
        sc = SnapshotConfig(train=TrainConfig(**{**one, "lr": 1e-5}, checkpoint_every=0), every=1)
        idx = train_snapshots(state["bb"], TASK, demos, work / "expert", work / "snapshots", sc, image_shift=0,
                              progress=False, copy_base=False)
        state["snapshot"] = work / "snapshots" / idx["snapshots"][-1]["file"]
        return f"{len(idx['snapshots'])} snapshot, {idx['snapshots'][-1]['file']}"

    def embed():
        ds = DemoSet(demos)
        ev = [e for e in ds.episodes if e.index in _split_episodes(demos, "evidence")]
        hidden, mask, lang, _ = embed_episodes(PrefixEncoder(state["bb"]), ds, ev, EmbedConfig(frames=3))
        state["z"] = hidden[0]  # (L_lang + 3 * 256, 2048)
        return f"z {tuple(hidden[0].shape)}: {lang} language + {hidden.shape[1] - lang} vision positions"

    def tokenize_step():
        from safetensors.torch import load_file

        plan = plan_for_model(state["bb"].policy, cfg.rank, rulebook(cfg))
        ts = tokenize(plan, load_file(str(state["snapshot"])), source=str(state["snapshot"]))
        state["plan"], state["tokens"] = plan, ts
        report["tokens"] = plan.total_tokens
        return f"{plan.total_tokens:,} tokens of {plan.rank} x {plan.width}, {len(plan.sides)} LoRA tensors"

    def metanet_step():  # on the policy's device
        dev = next(state["bb"].policy.parameters()).device
        plan, ts, z = state["plan"], state["tokens"], state["z"].float().to(dev)
        ncfg = MetaNetConfig(channels=list(cfg.channels)).resolved(embed_dim=z.shape[-1], tokens=plan.total_tokens,
                                                                  height=plan.rank, width=plan.width)
        torch.manual_seed(cfg.seed)
        net = MetaNetwork(ncfg).to(dev)
        scales, mask = ts.scales.to(dev), ts.mask.contiguous().to(dev)
        target = ChunkTarget(ScaleStats(scales.clone(), torch.ones_like(scales)), mask)
        opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
        net.train()
        pt, ps = net(z[None])
        loss, _ = target.loss(LossConfig(), pt, ps, ts.tokens.to(dev)[None], scales[None])
        loss.backward()
        opt.step()
        state["net"], state["target"], state["z"] = net, target, z
        return f"{net.num_parameters() / 1e6:.1f}M parameters, loss {float(loss.detach()):.4f}"

    def generate():
        sd = generate_state(state["net"], state["target"], state["plan"], state["z"])
        path = AdapterTemplate(state["bb"].policy, lora).write(sd, work / "generated",
                                                               {"task": TASK, "generator": "wizard"})
        state["adapter"] = path
        return f"{sum(v.numel() for v in sd.values()) / 1e6:.1f}M LoRA parameters -> {path.name}/"

    def peft_load():
        state["pm"] = pm = load_adapter(state["bb"].policy, state["adapter"])  # strict keys
        return f"{type(pm).__name__}, {sum(1 for n, _ in pm.named_modules() if n.endswith('lora_A'))} LoRA layers"

    def select_action():
        from wizard_core.evaluate.protocol import EvalConfig
        from wizard_core.evaluate.stage import episode_sim
        from wizard_core.libero.tasks import load_init_states
        from wizard_core.sim.env import to_policy_observation
        from wizard_core.sim.rollout import ChunkPolicy

        task, sim = episode_sim(TASK, EvalConfig(image_size=cfg.image_size), {})
        raw = sim.reset(init_state=load_init_states(task)[0], seed=cfg.seed)
        pol = ChunkPolicy(state["bb"], state["pm"], replan_every=5)
        pol.reset()
        action = pol.act(to_policy_observation(raw, sim.render(), task.language))
        state["sim"], state["task"], state["action"] = sim, task, action
        return f"action {np.round(action, 3).tolist()}"

    def env_step():
        from wizard_core.evaluate.stage import _close_scenes
        from wizard_core.sim.env import to_policy_observation

        sim, task = state["sim"], state["task"]
        res = sim.step(state["action"])
        obs = to_policy_observation(res.obs, sim.render(), task.language)
        shapes = {k: tuple(v.shape) for k, v in obs.items() if hasattr(v, "shape")}
        _close_scenes()  # the evaluation path's cached scene: closed and dropped, not left dead in the cache
        return f"next observation {shapes}"

    return list(zip(STEP_NAMES, (build, save, load, expert_step, snapshot_step, embed, tokenize_step,
                                 metanet_step, generate, peft_load, select_action, env_step), strict=True))


def _split_episodes(root: Path, split: str) -> list[int]:
    from wizard_core.data.splits import episodes_of, read_splits

    return episodes_of(read_splits(root), TASK, split)
