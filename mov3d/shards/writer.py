"""Byte-identical tar shards and wids indexes.

webdataset's ``TarWriter`` stamps each member with the current (float) time — which also makes Python's
tarfile add a PAX header per member — and the writing user's name. Here every member gets fixed metadata
(mtime 0, uid/gid 0, uname/gname "mov3d", mode 0644) in the plain ustar format, so the same members in the
same order always give the same bytes. Member names are checked to be ASCII and at most 100 bytes: wids'
tar reader only sees ustar's 100-byte name field.

A shard is written to a temporary file in the shards folder and renamed into place only when complete,
so no partial tar is ever left under a final name.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
import tempfile
from pathlib import Path

from mov3d.store.atomic import TMP_PREFIX, replace_if_changed

MTIME = 0
UNAME = GNAME = "mov3d"


class TarShardWriter:
    """Write one shard: ``add(name, data)`` members in order, then ``close()`` renames it into place.

    Returns from ``close()``: (bytes, sha256). On an exception inside ``with``, the temporary file is removed.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=self.path.parent, suffix=".tar")
        os.fchmod(fd, 0o644)
        self._file = os.fdopen(fd, "wb")
        self._hash = hashlib.sha256()
        self._tar = tarfile.open(fileobj=_HashingWriter(self._file, self._hash), mode="w", format=tarfile.USTAR_FORMAT)
        self.members = 0

    def add(self, name: str, data: bytes) -> None:
        if not name.isascii() or len(name.encode()) > 100:
            raise ValueError(f"tar member name must be ASCII and <= 100 bytes: {name!r}")
        info = tarfile.TarInfo(name)
        info.size = len(data)
        info.mtime = MTIME
        info.mode = 0o644
        info.uid = info.gid = 0
        info.uname, info.gname = UNAME, GNAME
        self._tar.addfile(info, io.BytesIO(data))
        self.members += 1

    def close(self) -> tuple[int, str]:
        self._tar.close()
        self._file.flush()
        os.fsync(self._file.fileno())
        size = self._file.tell()
        self._file.close()
        os.replace(self.tmp, self.path)
        return size, self._hash.hexdigest()

    def abort(self) -> None:
        try:
            self._file.close()
        finally:
            Path(self.tmp).unlink(missing_ok=True)

    def __enter__(self) -> "TarShardWriter":
        return self

    def __exit__(self, exc_type, *rest) -> None:
        if exc_type is not None:
            self.abort()


class _HashingWriter:
    """A write-only file object that hashes what passes through (tarfile only needs ``write``/``tell``)."""

    def __init__(self, f, h):
        self.f, self.h = f, h

    def write(self, b) -> int:
        self.h.update(b)
        return self.f.write(b)

    def tell(self) -> int:
        return self.f.tell()


def write_wids_index(path: str | os.PathLike, name: str, shards: list[dict]) -> None:
    """A wids shard index (``wids.ShardListDataset(path)``); shard URLs are relative to the index file.

    ``shards``: dicts with ``url`` (file name), ``nsamples``, ``filesize`` and ``sha256``.
    """
    doc = {"__kind__": "wids-shard-index-v1", "wids_version": 1, "name": name,
           "shardlist": [{"url": s["url"], "nsamples": int(s["nsamples"]), "filesize": int(s["filesize"]),
                          "sha256": s["sha256"]} for s in shards]}
    replace_if_changed(path, (json.dumps(doc, indent=1) + "\n").encode())  # a rerun rewrites nothing
