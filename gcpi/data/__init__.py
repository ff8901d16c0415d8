"""The transition dataset store (sharded, memory-mapped, append-only) and its Minari export."""

from gcpi.data.store import (
    LOCATION,
    Dataset,
    DatasetCorrupt,
    DatasetWriter,
    Recovery,
    dataset_location,
    schema,
)

__all__ = ["LOCATION", "Dataset", "DatasetCorrupt", "DatasetWriter", "Recovery", "dataset_location", "schema"]


def export_minari(*args, **kwargs):
    """Export a dataset to Minari (see :func:`gcpi.data.minari_export.export_minari`)."""
    from gcpi.data.minari_export import export_minari as _export

    return _export(*args, **kwargs)
