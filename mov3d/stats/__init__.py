"""Stage 5, stats: what is in a build, read from the manifests alone (no re-rendering)."""

from mov3d.stats.summary import BuildSummary, summarize

__all__ = ["BuildSummary", "summarize"]
