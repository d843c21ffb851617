"""The WIZARD meta-network (paper §3.2, App. E): task embedding -> LoRA tokens + scales.

    z (B, S, D) --Linear--> (B, S, W) --interp--> (B, H, W) --tile--> (B, C0, H, W)
        --DecomposedConvBlock x N--> (B, T, H, W)  normalised tokens
    (B, H*W) --MLP--> (B, T, 2)  standardised per-token scales [mu, sigma]

A block runs a width-first path Conv_h(Conv_w(X)) and a height-first path Conv_w(Conv_h(X))
(1 x k and k x 1 kernels, the first conv of each path keeping the input channels, the second
mapping to the output channels), averages them, adds a learned bias, then SiLU and dropout
(the last block stays linear: it emits the tokens). A block that changes height resamples
its input first. `decoder: linear` replaces the blocks with a task code and one linear head:
    (B, H*W) --MLP--> (B, code_dim) --Linear--> (B, T, H, W)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from wizard_core.metanet.config import MetaNetConfig


class DecomposedConvBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, h_out: int, k: int, dropout: float, last: bool):
        super().__init__()
        p = k // 2
        self.h_out = h_out
        self.w1 = nn.Conv2d(c_in, c_in, (1, k), padding=(0, p), bias=False)  # width-first
        self.h1 = nn.Conv2d(c_in, c_out, (k, 1), padding=(p, 0), bias=False)
        self.h2 = nn.Conv2d(c_in, c_in, (k, 1), padding=(p, 0), bias=False)  # height-first
        self.w2 = nn.Conv2d(c_in, c_out, (1, k), padding=(0, p), bias=False)
        self.bias = nn.Parameter(torch.zeros(c_out))
        self.last = last
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C_in, H_in, W)
        if x.shape[2] != self.h_out:
            x = F.interpolate(x, size=(self.h_out, x.shape[3]), mode="bilinear", align_corners=False)
        y = self.h1(self.w1(x))  # (B, C_out, H_out, W)
        y = y.add_(self.w2(self.h2(x))).mul_(0.5)  # average of the two paths, in place
        y = y + self.bias[None, :, None, None]
        if self.last:
            return y
        return self.drop(F.silu(y))


class MetaNetwork(nn.Module):
    def __init__(self, cfg: MetaNetConfig):
        super().__init__()
        if not (cfg.embed_dim and cfg.tokens and cfg.height and cfg.width):
            raise ValueError(f"MetaNetConfig is not resolved (embed_dim/tokens/height/width): {cfg}")
        self.cfg = cfg
        self.align = nn.Linear(cfg.embed_dim, cfg.width)
        if cfg.decoder == "linear":
            self.code = nn.Sequential(nn.Linear(cfg.height * cfg.width, cfg.scale_hidden), nn.SiLU(),
                                      nn.Dropout(cfg.dropout), nn.Linear(cfg.scale_hidden, cfg.code_dim))
            self.head = nn.Linear(cfg.code_dim, cfg.tokens * cfg.height * cfg.width)
            if cfg.target == "residual":  # start at the mean adapter
                nn.init.zeros_(self.head.weight)
                nn.init.zeros_(self.head.bias)
        else:
            outs = list(cfg.channels[1:]) + [cfg.tokens]
            ins = list(cfg.channels)
            self.blocks = nn.ModuleList(
                DecomposedConvBlock(ci, co, h, cfg.kernel, cfg.dropout, last=(i == len(outs) - 1))
                for i, (ci, co, h) in enumerate(zip(ins, outs, cfg.block_heights, strict=True))
            )
            if cfg.target == "residual":  # start at the mean adapter: the output block emits zeros
                last = self.blocks[-1]
                for w in (last.h1.weight, last.w2.weight, last.bias):
                    nn.init.zeros_(w)
        self.scale = nn.Sequential(
            nn.Linear(cfg.height * cfg.width, cfg.scale_hidden),
            nn.SiLU(),
            nn.Dropout(cfg.dropout),
            nn.Linear(cfg.scale_hidden, cfg.tokens * 2),
        )

    def aligned(self, z: torch.Tensor) -> torch.Tensor:
        """(B, S, D) -> (B, H, W): project, then resample the sequence to H rows."""
        x = self.align(z).transpose(1, 2)  # (B, W, S)
        if self.cfg.pool == "mean":
            x = F.adaptive_avg_pool1d(x, self.cfg.height)
        else:
            x = F.interpolate(x, size=self.cfg.height, mode="linear", align_corners=False)
        return x.transpose(1, 2)  # (B, H, W)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z (B, S, D) -> tokens (B, T, H, W) normalised, scales (B, T, 2) standardised."""
        a = self.aligned(z)  # (B, H, W)
        if self.cfg.decoder == "linear":
            x = self.head(self.code(a.flatten(1))).view(z.shape[0], self.cfg.tokens, self.cfg.height, self.cfg.width)
        else:
            x = a[:, None].expand(-1, self.cfg.channels[0], -1, -1)  # (B, C0, H, W)
            for blk in self.blocks:
                x = blk(x)
        s = self.scale(a.flatten(1)).view(z.shape[0], self.cfg.tokens, 2)  # (B, T, 2)
        return x, s

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
