"""The cloud store: one ``.npz`` per cloud, Parquet manifests, atomic writes, and the ingest state.

This is the contract between ingest and render (docs/data-formats.md):

- ``WORK/clouds/<source>/<fan>/<sample_id>.npz``  xyz float32 (N,3), rgb uint8 (N,3), optional labels
- ``WORK/manifests/clouds.parquet``                 one row per cloud (schema in ``manifest.py``)
- ``WORK/manifests/failures.parquet``               one row per failed input and stage
"""

from mov3d.store.atomic import atomic_write_bytes, replace_if_changed
from mov3d.store.clouds import Cloud, cloud_relpath, read_cloud, write_cloud
from mov3d.store.layout import WorkDir

__all__ = [
    "Cloud",
    "WorkDir",
    "atomic_write_bytes",
    "cloud_relpath",
    "read_cloud",
    "replace_if_changed",
    "write_cloud",
]
