"""Meta-network sizes and loss weights (the `metanet` section of params.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field

TARGETS = ("chunk", "residual")
PREDICTS = ("ab", "b")
RESCALES = ("affine", "paper")
POOLS = ("interp", "mean")
DECODERS = ("conv", "linear")
SHRINKS = ("none", "inner")
ANCHORS = ("mean", "kernel")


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

    What the decoder predicts (`target`):
      chunk     the paper's §3.2: per-chunk normalised tokens, with per-token [mu, sigma] from
                the scale predictor; `rescale` says how they are put back:
                  affine  normed * sigma~ + mu~
                  paper   each predicted chunk re-standardised over its valid entries first,
                          so sigma~ sets its spread (dW~ <- S~ dW~ / ||dW~||, chunk by chunk)
      residual  the element-wise z-scored residual over the fold's mean training adapter,
                (t - mean) / std with statistics of the training rows; the output block starts
                at zero, so an untrained network generates the mean adapter. `predict: b` keeps
                every A at the training mean (the experts' shared A0 plus its mean drift) and
                predicts the B tokens only. `anchor: kernel` replaces the one mean by an
                evidence-weighted mean of the training tasks' adapters, of width `bandwidth`
                times the median nearest-neighbour distance of the training tasks' evidence
                (`wizard_core.metanet.anchor`; small: the nearest neighbour, large: the mean).
    `decoder`: `conv` (App. E's decomposed-conv blocks) or `linear`: a task code,
    MLP(aligned embedding) of `code_dim` values, mapped by one linear head to every token entry
    (as text-to-lora's and HN-Lo's output heads; with the residual target the head starts at
    zero). A conv decoder's tokens are per-token linear maps of feature maps shared by all
    tokens, so it cannot hold many tasks' unrelated updates; the linear head can hold as many
    as `code_dim`, at T * r * W * code_dim weights (fine for the embedded backbone, ~3e9 for
    the real pi0.5: the paper profile keeps `conv`).
    `pool`: how the evidence sequence becomes `height` rows: `interp` (the paper's linear
    interpolation, which samples a few positions) or `mean` (adaptive average pooling, which
    reads every position).
    `shrink`: `none` generates the decoded grid g as it is; `inner` pulls it toward the fold's
    mean training adapter m, m + lam * (g - m), with lam from `shrink_grid` chosen on the training
    tasks alone (`wizard_core.metanet.shrink`: an inner fold like the outer one, scored by the
    offline action error on at most `shrink_tasks` inner tasks' training episodes); where no lam
    beats the base policy there, it generates no-op adapters.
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
    target: str = "chunk"
    predict: str = "ab"
    rescale: str = "affine"
    pool: str = "interp"
    decoder: str = "conv"
    code_dim: int = 64
    shrink: str = "none"
    shrink_grid: list[float] = field(default_factory=lambda: [0.0, 0.5, 1.0, 1.5])
    shrink_tasks: int = 3
    anchor: str = "mean"
    bandwidth: float = 1.0

    def __post_init__(self):
        for name, value, allowed in (("target", self.target, TARGETS), ("predict", self.predict, PREDICTS),
                                     ("rescale", self.rescale, RESCALES), ("pool", self.pool, POOLS),
                                     ("decoder", self.decoder, DECODERS), ("shrink", self.shrink, SHRINKS),
                                     ("anchor", self.anchor, ANCHORS)):
            if value not in allowed:
                raise ValueError(f"metanet.{name} must be one of {allowed}, got {value!r}")
        if self.predict == "b" and self.target != "residual":
            raise ValueError("metanet.predict: b needs metanet.target: residual (A is then the training mean)")
        if self.anchor == "kernel" and self.target != "residual":
            raise ValueError("metanet.anchor: kernel needs metanet.target: residual (the network corrects the anchor)")
        if not self.bandwidth > 0:
            raise ValueError(f"metanet.bandwidth must be positive, got {self.bandwidth}")
        if len(self.channels) < 1 or any(c <= 0 for c in self.channels):
            raise ValueError(f"metanet.channels must be positive, got {self.channels}")
        if len(self.block_heights) != len(self.channels):
            raise ValueError(
                f"metanet.block_heights needs one entry per block ({len(self.channels)}: "
                f"channels[1:] + tokens), got {self.block_heights}"
            )
        if not self.shrink_grid or any(not 0.0 <= v <= 4.0 for v in self.shrink_grid):
            raise ValueError(f"metanet.shrink_grid must be a non-empty list of values in [0, 4], got {self.shrink_grid}")
        if self.shrink_tasks <= 0:
            raise ValueError(f"metanet.shrink_tasks must be positive, got {self.shrink_tasks}")
        if self.code_dim <= 0:
            raise ValueError(f"metanet.code_dim must be positive, got {self.code_dim}")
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
        from dataclasses import replace

        heights = list(self.block_heights)
        heights[-1] = height
        return replace(self, embed_dim=embed_dim, tokens=tokens, height=height, width=width,
                       block_heights=heights)


@dataclass
class LossConfig:
    """L = w_mse * masked, criterion-weighted MSE + lambda_scale * scale MSE + lambda_cos *
    (1 - cos(dW, dW~)); a term is off when its switch is false (the paper's loss ablation).

    `functional` > 0 adds that weight times the frozen policy's flow-matching loss with the
    generated adapter applied, on `functional_batch` demo frames of each of the first
    `functional_tasks` samples of a meta-batch (`wizard_core.metanet.functional`)."""

    mse: bool = True
    scale: bool = True
    cos: bool = True
    lambda_scale: float = 1.0
    lambda_cos: float = 1.0
    criterion_weight: bool = True  # weight the MSE by the element-wise std of training tokens
    functional: float = 0.0
    functional_batch: int = 8
    functional_tasks: int = 2

    def __post_init__(self):
        if self.functional < 0 or self.functional_batch <= 0 or self.functional_tasks <= 0:
            raise ValueError(f"loss.functional must be >= 0 and functional_batch / functional_tasks positive, got "
                             f"{self.functional}, {self.functional_batch}, {self.functional_tasks}")
        if not (self.mse or self.scale or self.cos or self.functional):
            raise ValueError("metanet loss: at least one of mse / scale / cos must be on")
        if self.lambda_scale < 0 or self.lambda_cos < 0:
            raise ValueError(f"loss weights must be >= 0, got {self.lambda_scale}, {self.lambda_cos}")
