"""The tokenized meta-dataset: build (snapshots + evidence -> shards) and stream it."""

from wizard_core.metadataset.build import MetaDatasetConfig, build_metadataset, list_snapshots
from wizard_core.metadataset.loader import (
    EvidenceConfig,
    MetaDataError,
    MetaDataset,
    StreamingMetaDataset,
    collate,
)

__all__ = ["EvidenceConfig", "MetaDataError", "MetaDataset", "MetaDatasetConfig", "StreamingMetaDataset",
           "build_metadataset", "collate", "list_snapshots"]
