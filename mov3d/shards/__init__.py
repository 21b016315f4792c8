"""WebDataset shards: deterministic tar writing, the wids index, and decoding helpers for readers.

A shard is a plain POSIX (ustar) tar; per sample, in this member order::

    {sample_id}.json                 sample metadata + per-view camera metadata
    {sample_id}.{view}.png           RGB, for each view in the sample's view order
    {sample_id}.{view}.depth.png     16-bit depth (0 = empty), same order

Any tar reader, webdataset or wids reads it; see ``decode_depth`` for the one handler webdataset needs.
"""

from mov3d.shards.read import decode_depth, decode_rgb
from mov3d.shards.writer import TarShardWriter, write_wids_index

__all__ = ["TarShardWriter", "decode_depth", "decode_rgb", "write_wids_index"]
