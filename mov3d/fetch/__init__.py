"""Stage 0, fetch (explicit and optional): download a dataset's source files into a local root.

Only ``objaverse`` is fetched: Objaverse-XL is public, selected from its annotations and downloaded through
its own ``objaverse`` package. ScanNet and TO-Scene need signed terms of use and are downloaded by the user.
Nothing else in mov3d touches the network.
"""

from mov3d.fetch.objaverse import FetchSummary, fetch_objaverse, resolve_fetch_root, select_objects

__all__ = ["FetchSummary", "fetch_objaverse", "resolve_fetch_root", "select_objects"]
