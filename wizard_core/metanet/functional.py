"""The functional term of meta-training (`loss.functional`): the frozen policy's own
flow-matching loss on a training task's demo frames, with the generated adapter applied.

Weight regression asks the generated B A to look like the expert's; this asks it to act like
it. The update dW = (alpha / r) B A of every module is added to the frozen weight through
`torch.func.functional_call`, so gradients reach the meta-network and the policy is never
copied or changed. Action labels enter meta-training only here; generating an adapter for a
new task still reads its evidence alone.
"""

from __future__ import annotations

from pathlib import Path

import torch

from wizard_core.tokenize import TokenPlan, detokenize


class FunctionalTerm:
    def __init__(self, backbone, demos_root: str | Path, tasks: list[str], plan: TokenPlan, lora_alpha: float,
                 batch_size: int = 8, seed: int = 0, image_shift: int = 4):
        from wizard_core.data.buffer import EpisodeBuffer
        from wizard_core.experts import training_sets

        self.policy = backbone.policy
        for p in self.policy.parameters():
            p.requires_grad_(False)
        self.policy.train()  # the loss pi0.5 trains with (no dropout in the tiny backbone)
        self.pre, _ = backbone.make_processors()
        pc = self.policy.config
        root = Path(demos_root)
        self.bufs = {t: EpisodeBuffer.from_demos(training_sets([root / t.split("/")[0]], [t], "train"),
                                                 pc.image_resolution[0], pc.chunk_size) for t in tasks}
        self.plan, self.scaling = plan, lora_alpha / plan.rank
        self.batch_size, self.seed, self.image_shift = batch_size, seed, image_shift
        params = dict(self.policy.named_parameters())
        self.modules = [s.key.rsplit(".lora_", 1)[0] for s in plan.sides if s.ab == "A"]
        missing = [m for m in self.modules if f"{m}.weight" not in params]
        if missing:
            raise ValueError(f"functional term: the token plan's module(s) {missing[:3]} are not Linear weights "
                             "of this backbone (plan and backbone differ)")
        self.weights = {m: params[f"{m}.weight"] for m in self.modules}

    def digest(self) -> str:
        """What this term reads: the frozen policy's weights and each task's training episodes."""
        from wizard_core.io.digest import tensor_digest

        return tensor_digest(list(self.policy.state_dict().items())) + ":" + ",".join(
            f"{t}={b.digest()}" for t, b in sorted(self.bufs.items()))

    def __call__(self, grids: torch.Tensor, task_ids: list[str], step: int) -> torch.Tensor:
        """grids (B, T, r, W) raw generated tokens (differentiable) -> mean flow-matching loss."""
        losses = []
        for i, task in enumerate(task_ids):
            sd = detokenize(self.plan, grids[i], prefix="")
            over = {f"{m}.weight": self.weights[m] + self.scaling * (sd[f"{m}.lora_B.weight"] @ sd[f"{m}.lora_A.weight"])
                    for m in self.modules}
            batch = self.bufs[task].sample(step, self.batch_size, self.seed + 1_000 * i, 0, 1, self.image_shift)
            loss, _ = torch.func.functional_call(self.policy, over, (self.pre(batch),))
            losses.append(loss)
        return torch.stack(losses).mean()
