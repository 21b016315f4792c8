"""The one home of content hashes: sha256 of a file, of bytes, of a JSON document.

Every stage keys work by content (a cloud file's sha256 in the manifest, a shard's sha256 in shards.parquet,
the weights an evaluation read in its results.json) or by a hash of its parameters; all of them come from here.
"""

from __future__ import annotations

import hashlib
import json
import os

CHUNK = 1 << 20  # 1 MiB: files are hashed streaming, never read whole


def sha256_file(path: str | os.PathLike, chunk: int = CHUNK) -> str:
    """Hex sha256 of a file's bytes, read ``chunk`` bytes at a time."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_text(text: str) -> str:
    """Hex sha256 of ``text`` as UTF-8."""
    return sha256_bytes(text.encode())


def json_hash(doc, length: int = 16) -> str:
    """The first ``length`` hex digits of the sha256 of ``doc`` as canonical JSON (sorted keys; values JSON
    does not know, e.g. paths, as ``str``): a parameter set's stable name."""
    return sha256_text(json.dumps(doc, sort_keys=True, default=str))[:length]
