"""The transition dataset store (sharded, memory-mapped, append-only) and its Minari export."""

from gcpi.data.store import Dataset, DatasetWriter, Recovery, schema

__all__ = ["Dataset", "DatasetWriter", "Recovery", "schema"]
