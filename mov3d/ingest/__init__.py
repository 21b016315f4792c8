"""Stage 1, ingest: real 3D sources -> the cloud store + ``clouds.parquet`` / ``failures.parquet``.

Sources: ``scannet`` (axis-aligned scans cut into partitions), ``toscene`` (tabletop .npz, vanilla/crowd),
``objaverse`` (meshes sampled into coloured clouds), and ``demo`` (procedural data written in those same
formats, then ingested by the same code).
"""

from mov3d.ingest.api import ingest, resolve_root, source_params
from mov3d.ingest.runner import IngestSummary, report_lines, summary_lines

__all__ = ["IngestSummary", "ingest", "resolve_root", "report_lines", "source_params", "summary_lines"]
