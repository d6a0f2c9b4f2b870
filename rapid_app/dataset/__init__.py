"""The episode-first dataset of spec section 8: schema, QC, crash-safe writer, reader."""

from .loader import DepthAugment, RAPIDv2Dataset, Step
from .qc import difficulty, episode_qc, validate_metadata
from .reader import Dataset, load_episode, open_dataset
from .schema import ABSORBING_REWARD, QC_FLAGS, TERMINAL_TYPES, Schema, bucket_of, episode_uuid
from .writer import DatasetError, DatasetWriter, Episode

__all__ = ["ABSORBING_REWARD", "QC_FLAGS", "TERMINAL_TYPES", "Dataset", "DatasetError", "DatasetWriter", "DepthAugment",
           "Episode", "RAPIDv2Dataset", "Schema", "Step", "bucket_of", "difficulty", "episode_qc", "episode_uuid", "load_episode", "open_dataset",
           "validate_metadata"]
