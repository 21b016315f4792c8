"""WebDataset shards: deterministic tar writing, the wids index, and decoding helpers for readers.

A shard is a plain POSIX (ustar) tar; per sample its members are named as ``mov3d.shards.members`` says::

    {sample_id}.json                 sample metadata + per-view camera metadata
    {sample_id}.{view}.png           RGB      } view by view, in the sample's view order
    {sample_id}.{view}.depth.png     16-bit depth (0 = empty)

Any tar reader, webdataset or wids reads it; see ``decode_depth`` for the one handler webdataset needs.
"""

from mov3d.shards.members import META, depth_member, is_depth, member_name, rgb_member, sample_members
from mov3d.shards.read import decode_depth, decode_rgb
from mov3d.shards.writer import TarShardWriter, write_wids_index

__all__ = ["META", "TarShardWriter", "decode_depth", "decode_rgb", "depth_member", "is_depth", "member_name", "rgb_member",
           "sample_members", "write_wids_index"]
