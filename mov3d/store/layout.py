"""Where things live inside a work directory."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

WORK_ENV = "MOV3D_WORK"
DEFAULT_WORK_NAME = "mov3d-work"


def resolve_work(work: str | os.PathLike | None) -> Path:
    """The work directory: ``--work``, else ``$MOV3D_WORK``, else ``./mov3d-work``."""
    if work:
        return Path(work).expanduser().resolve()
    env = os.environ.get(WORK_ENV)
    if env:
        return Path(env).expanduser().resolve()
    return (Path.cwd() / DEFAULT_WORK_NAME).resolve()


@dataclass(frozen=True)
class WorkDir:
    """Paths of one build. Nothing is created until a stage writes."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))  # accept str too

    @classmethod
    def at(cls, work: str | os.PathLike | None) -> "WorkDir":
        return cls(resolve_work(work))

    @property
    def clouds(self) -> Path:
        return self.root / "clouds"

    @property
    def manifests(self) -> Path:
        return self.root / "manifests"

    @property
    def clouds_manifest(self) -> Path:
        return self.manifests / "clouds.parquet"

    @property
    def failures_manifest(self) -> Path:
        return self.manifests / "failures.parquet"

    @property
    def state(self) -> Path:
        """Internal bookkeeping (resumability); not part of the output contract."""
        return self.root / "state"

    @property
    def ingest_db(self) -> Path:
        return self.state / "ingest.sqlite"

    @property
    def logs(self) -> Path:
        return self.root / "logs"

    @property
    def shards(self) -> Path:
        return self.root / "shards"

    @property
    def procedural_sources(self) -> Path:
        """Where ``mov3d ingest demo`` writes its procedurally generated source files."""
        return self.root / "demo-sources"

    def start_log(self, stage: str) -> Path:
        """Also write the ``mov3d`` logger's INFO records, timestamped, to ``logs/<stage>-<time>.log`` (times go
        into logs only, never into manifests); returns the log's path."""
        import logging
        import time

        self.logs.mkdir(parents=True, exist_ok=True)
        path = self.logs / f"{stage}-{time.strftime('%Y%m%d-%H%M%S')}.log"
        fh = logging.FileHandler(path)
        fh.setLevel(logging.INFO)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logging.getLogger("mov3d").addHandler(fh)
        return path
