"""Read RLBench's pickles without RLBench installed — and without letting a pickle run code.

``low_dim_obs.pkl`` holds an ``rlbench.demo.Demo`` of ``rlbench.backend.observation.Observation`` objects
(numpy arrays inside). ``SafeUnpickler`` maps exactly those classes to plain attribute holders, allows the
handful of numpy and copyreg functions that rebuild arrays and plain objects, and refuses every other
global with ``pickle.UnpicklingError`` — so a malicious pickle (``os.system``, ``builtins.eval``,
``subprocess.Popen``, ...) fails before anything runs.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np


class PlainObject:
    """Stands in for RLBench's Demo / Observation: attributes only, no behaviour."""

    _kind = "object"

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots)
            state = {**(state[0] or {}), **(state[1] or {})}
        if isinstance(state, dict):
            self.__dict__.update(state)

    def __repr__(self) -> str:
        return f"<{self._kind} {sorted(self.__dict__)}>"


class PlainDemo(PlainObject):
    _kind = "Demo"


class PlainObservation(PlainObject):
    _kind = "Observation"


_PLAIN = {
    ("rlbench.demo", "Demo"): PlainDemo,
    ("rlbench.backend.observation", "Observation"): PlainObservation,
}


def _safe_reconstructor(cls, base, state):
    if cls not in (PlainDemo, PlainObservation, PlainObject):
        raise pickle.UnpicklingError(f"refused to reconstruct {cls!r}")
    return object.__new__(cls)


def _numpy_globals() -> dict:
    """The numpy functions pickles use to rebuild arrays and scalars (pickled by numpy 1.x or 2.x)."""
    try:
        from numpy._core.multiarray import _reconstruct, scalar
    except ImportError:  # numpy 1.x
        from numpy.core.multiarray import _reconstruct, scalar
    out = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype,
           ("numpy", "float64"): np.float64, ("numpy", "float32"): np.float32}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(mod, "_reconstruct")] = _reconstruct
        out[(mod, "scalar")] = scalar
    return out


_ALLOWED = {
    **_PLAIN,
    **_numpy_globals(),
    ("copyreg", "_reconstructor"): _safe_reconstructor,
    ("builtins", "object"): object,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("collections", "OrderedDict"): dict,
}


class SafeUnpickler(pickle.Unpickler):
    """Unpickler that resolves only the globals in ``_ALLOWED``."""

    def find_class(self, module: str, name: str):
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(f"refused global {module}.{name}: not an RLBench/numpy type mov3d knows") from None


def load_pickle(path: str | Path):
    with open(path, "rb") as f:
        return SafeUnpickler(io.BytesIO(f.read())).load()


def _plain(v):
    if isinstance(v, PlainObject):
        return {k: _plain(x) for k, x in v.__dict__.items()}
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def observations_of(obj) -> list[dict]:
    """Per-frame dicts from mov3d's list of dicts or from an RLBench Demo (``_observations``)."""
    if isinstance(obj, PlainDemo):
        obs = obj.__dict__.get("_observations", [])
    elif isinstance(obj, list):
        obs = obj
    else:
        raise ValueError(f"unexpected low_dim_obs content: {type(obj).__name__}")
    out = []
    for o in obs:
        d = _plain(o)
        if "gripper_pose" not in d or d["gripper_pose"] is None:
            raise ValueError("observation without gripper_pose")
        out.append(d)
    return out

