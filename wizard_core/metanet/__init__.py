"""The meta-network: decoder of decomposed conv blocks, scale predictor, composite loss."""

from wizard_core.metanet.config import LossConfig, MetaNetConfig
from wizard_core.metanet.model import DecomposedConvBlock, MetaNetwork

__all__ = ["DecomposedConvBlock", "LossConfig", "MetaNetConfig", "MetaNetwork"]
