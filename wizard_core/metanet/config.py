"""Meta-network sizes and loss weights (the `metanet` section of params.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class MetaNetConfig:
    """Decoder and scale predictor of paper App. E.

    Feature alignment: Linear(embed_dim -> width), interpolate the sequence to `height` rows,
    tile to `channels[0]` channels. Then one decomposed-conv block per entry of
    `channels[1:] + [tokens]`, each ending at the matching `block_heights` entry (the last must
    be `height`). pi0.5 (paper): embed 2048, 16 x 512 grids, channels 168 -> 128 -> 128 -> 1024
    -> 5929, heights 16 -> 32 -> 32 -> 16 -> 16, kernel 7, scale bottleneck 1024.
    `embed_dim`, `tokens`, `height` and `width` of 0 are filled from the data (embeddings and
    token plan) when the model is built.
    """

    embed_dim: int = 0
    tokens: int = 0
    height: int = 0
    width: int = 0
    channels: list[int] = field(default_factory=lambda: [168, 128, 128, 1024])
    block_heights: list[int] = field(default_factory=lambda: [32, 32, 16, 16])
    kernel: int = 7
    dropout: float = 0.15
    scale_hidden: int = 1024

    def __post_init__(self):
        if len(self.channels) < 1 or any(c <= 0 for c in self.channels):
            raise ValueError(f"metanet.channels must be positive, got {self.channels}")
        if len(self.block_heights) != len(self.channels):
            raise ValueError(
                f"metanet.block_heights needs one entry per block ({len(self.channels)}: "
                f"channels[1:] + tokens), got {self.block_heights}"
            )
        if self.kernel <= 0 or self.kernel % 2 == 0:
            raise ValueError(f"metanet.kernel must be a positive odd number, got {self.kernel}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"metanet.dropout must be in [0, 1), got {self.dropout}")
        if self.height and self.block_heights[-1] != self.height:
            raise ValueError(
                f"metanet.block_heights[-1] ({self.block_heights[-1]}) must equal the token "
                f"height r ({self.height})"
            )

    def resolved(self, embed_dim: int, tokens: int, height: int, width: int) -> MetaNetConfig:
        from dataclasses import replace  # noqa: PLC0415

        heights = list(self.block_heights)
        heights[-1] = height
        return replace(self, embed_dim=embed_dim, tokens=tokens, height=height, width=width,
                       block_heights=heights)


@dataclass
class LossConfig:
    """L = w_mse * masked, criterion-weighted MSE + lambda_scale * scale MSE + lambda_cos *
    (1 - cos(dW, dW~)); a term is off when its switch is false (the paper's loss ablation)."""

    mse: bool = True
    scale: bool = True
    cos: bool = True
    lambda_scale: float = 1.0
    lambda_cos: float = 1.0
    criterion_weight: bool = True  # weight the MSE by the element-wise std of training tokens

    def __post_init__(self):
        if not (self.mse or self.scale or self.cos):
            raise ValueError("metanet loss: at least one of mse / scale / cos must be on")
        if self.lambda_scale < 0 or self.lambda_cos < 0:
            raise ValueError(f"loss weights must be >= 0, got {self.lambda_scale}, {self.lambda_cos}")
