"""Atomic file writes: write a temporary file beside the target, fsync, then rename over it.

A reader (or a run killed with kill -9 at any moment) therefore sees either the old file or the new one,
never a partial file under the final name. Temporary names start with ``.tmp-`` so a later run can clean
them up.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

TMP_PREFIX = ".tmp-"


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder + fsync + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp creates 0600; outputs are meant to be shared
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def replace_if_changed(path: str | os.PathLike, data: bytes) -> bool:
    """Atomically write ``data`` unless ``path`` already holds exactly these bytes.

    Returns True when the file was (re)written. Re-running a finished stage therefore rewrites nothing
    (same mtime, same inode), which is how "a rerun is a no-op" is observable and tested.
    """
    path = Path(path)
    try:
        if path.stat().st_size == len(data) and path.read_bytes() == data:
            return False
    except FileNotFoundError:
        pass
    atomic_write_bytes(path, data)
    return True


def clean_temporaries(folder: str | os.PathLike) -> int:
    """Remove leftover ``.tmp-*`` files under ``folder`` (from a killed run). Returns how many."""
    n = 0
    for p in Path(folder).rglob(TMP_PREFIX + "*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            n += 1
    return n


def npz_bytes(**arrays) -> bytes:
    """``np.savez``'s bytes with fixed member timestamps (``np.savez`` stamps the current time), so the same
    arrays always give the same file."""
    import io
    import zipfile

    import numpy as np

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    src = zipfile.ZipFile(io.BytesIO(buf.getvalue()))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            fixed = zipfile.ZipInfo(info.filename, date_time=(1980, 1, 1, 0, 0, 0))
            fixed.external_attr = 0o644 << 16
            dst.writestr(fixed, src.read(info.filename))
    return out.getvalue()
