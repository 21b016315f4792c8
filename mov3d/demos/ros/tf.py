"""The tf tree of a recording: static edges, and the time series of dynamic ones (``/tf_static``, ``/tf``).

Conventions (ROS REP 103/105; ``mov3d.geometry``): an edge ``parent -> child`` holds ``T_parent_child``,
p_parent = T p_child; a chain composes left to right, ``T_base_camera = T_base_a @ T_a_b @ ...``, an edge walked
child -> parent contributing its inverse. A dynamic edge at stamp t is interpolated between its samples around t
(translation linearly, rotation by slerp, ``geometry.interpolate``), and undefined outside their time range.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from mov3d.demos.ros.messages import frame_id, stamp_ns
from mov3d.geometry import interpolate, invert, make_transform


class TfBuffer:
    """A tf tree read from a recording: static edges and the time series of dynamic ones.

    An edge ``parent -> child`` holds ``T_parent_child`` (p_parent = T p_child). ``lookup(target, source, t)`` is
    ``T_target_source`` at stamp t: the product along the tree's path from target to source, an edge walked
    child -> parent contributing its inverse, a dynamic edge interpolated between the samples around t (translation
    linear, rotation slerp) and None outside its samples' time range."""

    def __init__(self):
        self.static: dict = {}  # (parent, child) -> [4, 4]
        self._samples: dict = {}  # (parent, child) -> list of (stamp ns, [4, 4])
        self._series: dict = {}  # (parent, child) -> (stamps [S], transforms [S, 4, 4]), sorted by stamp
        self._paths: dict = {}

    def add(self, parent: str, child: str, T, stamp: int = 0, static: bool = False) -> None:
        edge = (frame_id(parent), frame_id(child))
        if static:
            self.static[edge] = np.asarray(T, np.float64)
        else:
            self._samples.setdefault(edge, []).append((int(stamp), np.asarray(T, np.float64)))
            self._series.pop(edge, None)
        self._paths.clear()

    def add_message(self, msg, static: bool) -> None:
        """Every transform of a tf2_msgs/TFMessage."""
        for tr in msg.transforms:
            r, t = tr.transform.rotation, tr.transform.translation
            T = make_transform([t.x, t.y, t.z], [r.x, r.y, r.z, r.w])
            self.add(tr.header.frame_id, tr.child_frame_id, T, stamp_ns(tr.header), static)

    @property
    def edges(self) -> set:
        return set(self.static) | set(self._samples)

    @property
    def frames(self) -> set:
        return {f for e in self.edges for f in e}

    def _edge_series(self, edge):
        if edge not in self._series:
            s = sorted(self._samples[edge], key=lambda x: x[0])
            self._series[edge] = (np.array([x[0] for x in s], np.int64), np.stack([x[1] for x in s]))
        return self._series[edge]

    def path(self, target: str, source: str) -> list | None:
        """The tree's path from ``target`` to ``source`` as [(parent, child, walked parent -> child)], or None."""
        target, source = frame_id(target), frame_id(source)
        key = (target, source)
        if key not in self._paths:
            adj: dict = {}
            for p, c in sorted(self.edges):
                adj.setdefault(p, []).append((c, (p, c), True))
                adj.setdefault(c, []).append((p, (p, c), False))
            prev = {target: None}
            queue = deque([target])
            while queue:  # breadth first: the shortest chain
                f = queue.popleft()
                for g, edge, down in adj.get(f, ()):
                    if g not in prev:
                        prev[g] = (f, edge, down)
                        queue.append(g)
            if source not in prev:
                self._paths[key] = None
            else:
                steps, f = [], source
                while prev[f] is not None:
                    f_prev, edge, down = prev[f]
                    steps.append((edge[0], edge[1], down))
                    f = f_prev
                self._paths[key] = steps[::-1]
        return self._paths[key]

    def edge_at(self, edge, stamp: int) -> np.ndarray | None:
        """``T_parent_child`` of one edge at ``stamp`` (ns), None outside a dynamic edge's time range."""
        if edge not in self._samples:
            return self.static[edge]
        stamps, Ts = self._edge_series(edge)
        i = int(np.searchsorted(stamps, stamp, side="left"))
        if i < len(stamps) and stamps[i] == stamp:
            return Ts[i]
        if i == 0 or i == len(stamps):
            return None
        alpha = (stamp - stamps[i - 1]) / float(stamps[i] - stamps[i - 1])
        return interpolate(Ts[i - 1], Ts[i], alpha)

    def lookup(self, target: str, source: str, stamp: int) -> np.ndarray | None:
        """``T_target_source`` (4 x 4) at ``stamp`` (ns): maps ``source`` coordinates into ``target``'s."""
        steps = self.path(target, source)
        if steps is None:
            return None
        T = np.eye(4)
        for parent, child, down in steps:
            E = self.edge_at((parent, child), stamp)
            if E is None:
                return None
            T = T @ (E if down else invert(E))
        return T

    def gap(self, target: str, source: str) -> str:
        """Why no chain joins ``target`` and ``source``: the frames missing from the tree, or its two parts."""
        frames = self.frames
        missing = [f for f in dict.fromkeys((frame_id(target), frame_id(source))) if f not in frames]
        present = ", ".join(sorted(frames)) or "none: the recording has no /tf or /tf_static messages"
        if missing:
            verb = "is" if len(missing) == 1 else "are"
            return f"{' and '.join(missing)} {verb} not in the tf tree (frames: {present})"
        return f"{target} and {source} are in separate tf trees (frames: {present})"
