"""The names of a sample's members in a shard: the one place they are spelled.

Per sample ``{sample_id}``, in this order (then, view by view in the sample's view order, RGB then depth)::

    {sample_id}.json                 META: sample metadata + per-view camera metadata
    {sample_id}.{view}.png           rgb_member(view): RGB
    {sample_id}.{view}.depth.png     depth_member(view): 16-bit depth (0 = empty)

webdataset and wids key a sample's members by what follows the first dot of the member name (``json``,
``top.png``, ``top.depth.png``); the helpers below return those keys, ``member_name`` the full tar name.
"""

from __future__ import annotations

META = "json"
RGB_SUFFIX = ".png"
DEPTH_SUFFIX = ".depth.png"


def rgb_member(view: str) -> str:
    """``"top"`` -> ``"top.png"``: the key of a view's RGB image."""
    return f"{view}{RGB_SUFFIX}"


def depth_member(view: str) -> str:
    """``"top"`` -> ``"top.depth.png"``: the key of a view's 16-bit depth image."""
    return f"{view}{DEPTH_SUFFIX}"


def is_depth(key: str) -> bool:
    """Whether a member key (or a full member name) is a depth image."""
    return key.endswith(DEPTH_SUFFIX)


def member_name(sample_id: str, key: str) -> str:
    """The tar member name of ``key`` in sample ``sample_id``."""
    return f"{sample_id}.{key}"


def sample_members(views) -> list[str]:
    """Every member key a sample rendered in ``views`` has, in shard order."""
    return [META] + [key for v in views for key in (rgb_member(v), depth_member(v))]
