"""Which importer reads what ``mov3d demos import`` is given: one LeRobotDataset (a folder with ``meta/info.json``:
``mov3d.demos.lerobot.importer``), or ROS bags (``mov3d.demos.ros``), each with the options it reads; an option
given that the source does not read is refused in one line, never ignored."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from mov3d.errors import Mov3dError


def import_demonstrations(recordings: list[Path], out: Path, task: str, description: str = "",
                          given: dict | None = None, progress=None):
    """Import ``recordings`` as episodes of ``task`` under ``out``; ``given``: option name -> value (None: not given,
    the importer's default) -> the importer's ``ImportSummary``."""
    from mov3d.demos.lerobot.importer import LeRobotImportOptions, import_lerobot
    from mov3d.demos.lerobot.reader import is_lerobot_dataset
    from mov3d.demos.ros import ImportOptions, import_recordings

    given = {k: v for k, v in (given or {}).items() if v is not None}
    lerobot = len(recordings) == 1 and is_lerobot_dataset(recordings[0])
    cls = LeRobotImportOptions if lerobot else ImportOptions
    names = {f.name for f in fields(cls)}
    foreign = [k for k in given if k not in names]
    if foreign:
        flags = ", ".join("--" + k.replace("_", "-") for k in foreign)
        raise Mov3dError(f"{flags}: not read from {'a LeRobotDataset' if lerobot else 'ROS bags'}")
    if lerobot:
        return import_lerobot(recordings[0], out, task, description, cls(**given), progress=progress)
    return import_recordings(recordings, out, task, description, cls(**given), progress=progress)
