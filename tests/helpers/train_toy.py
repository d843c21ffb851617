"""Train a toy regression model with the shared loop; used by tests/test_train_loop.py.

    python tests/helpers/train_toy.py OUT_DIR [--steps N] [--batch B]   (or under torchrun)

Writes OUT_DIR/final-rank<R>.safetensors with the weights each process ends with.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wizard_core.train import TrainConfig, train


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--nan-at", type=int, default=-1)
    ap.add_argument("--lr", type=float, default=1e-2)
    ap.add_argument("--data-seed", type=int, default=1000, help="changes the data (the caller's fingerprint)")
    args = ap.parse_args()
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.Tanh(), torch.nn.Dropout(0.1), torch.nn.Linear(16, 1))
    w_true = torch.arange(6, dtype=torch.float32)[:, None] / 6

    def batch_fn(step, rank, world):
        g = torch.Generator().manual_seed(args.data_seed + step)
        x = torch.randn(args.batch, 6, generator=g)
        y = x @ w_true + 0.01 * torch.randn(args.batch, 1, generator=g)
        return x[rank::world], y[rank::world]

    def loss_fn(m, batch):
        x, y = batch
        loss = torch.nn.functional.mse_loss(m(x), y)
        if batch is not None and args.nan_at >= 0 and getattr(loss_fn, "calls", 0) >= args.nan_at:
            loss = loss * float("nan")
        loss_fn.calls = getattr(loss_fn, "calls", 0) + 1
        return loss, {"mse": float(loss.detach())}

    cfg = TrainConfig(steps=args.steps, batch_size=args.batch, lr=args.lr, warmup_steps=3, checkpoint_every=5,
                      log_every=1, seed=0)
    res = train(model, batch_fn, loss_fn, cfg, args.out, name="toy", progress=False,
                fingerprint={"data_seed": args.data_seed})
    from safetensors.torch import save_file

    rank = int(os.environ.get("RANK", "0"))
    m = getattr(model, "module", model)
    save_file({k: v.detach().contiguous() for k, v in m.state_dict().items()},
              str(Path(args.out) / f"final-rank{rank}.safetensors"))
    print(f"done steps={res.steps} resumed_from={res.resumed_from} loss={res.final_loss:.5f}")


if __name__ == "__main__":
    main()
