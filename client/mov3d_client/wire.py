"""The wire format of ``mov3d serve``: the one definition the server (``mov3d.policy.serve``) and the client
(``mov3d.client.PolicyClient``) both import.

Transport: a websocket, one binary frame per message, each message one msgpack map (no compression: the images
are already dense, deflate would cost more than it saves on a LAN). Nothing is ever pickled. A numpy array travels
as typed raw bytes:

    {"__ndarray__": True, "dtype": "<f4", "shape": [480, 640], "data": <bin: the C-order bytes>}

with its dtype one of bool, signed or unsigned integers and floats (``ARRAY_KINDS``); object, string, void,
structured, complex and datetime arrays are refused, as is data whose length is not shape x itemsize.

Messages (``PROTOCOL``; a field marked ? may be missing or nil):

    server -> client, once, on connect   {"type": "hello", "protocol": 1, "metadata": {...}}
    client -> server                     {"type": "act", "id": int, "rgb": A, "depth": A, "intrinsics": A,
                                          "camera_to_base": A, "task": str?}
                                         (A: one array, or a list of them, one per camera: as ``Policy.act``)
    server -> client                     {"type": "action", "id": int, "position": [x, y, z],
                                          "quaternion": [x, y, z, w], "gripper_open": bool, "ms": float}
                                      or {"type": "error", "id": int?, "message": str}

``metadata``: ``protocol``, ``mov3d_version``, ``run``, ``weights_sha256``, ``tasks``, ``bounds``, ``views``,
``rot_bins``, ``device``, ``max_message_bytes``. A message over ``MAX_MESSAGE_BYTES`` closes the connection (close
code 1009, with a reason); a missing or wrong token closes it before the hello (``CLOSE_REFUSED``, 1008). The token
is sent in the handshake as ``Authorization: Bearer TOKEN``.

Python 3.8 and numpy/msgpack only: the robot computer's client imports this without torch or the rest of mov3d.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np

PROTOCOL = 1
#: the largest message either side accepts: 16 MiB. A 640 x 480 RGB-D request (uint8 colour + float32 depth) is
#: 2.2 MB, so seven such cameras fit in one request.
MAX_MESSAGE_BYTES = 16 * 2**20
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8000
TOKEN_ENV = "MOV3D_SERVE_TOKEN"
CLOSE_REFUSED = 1008  # RFC 6455 "policy violation": a missing or wrong token
CLOSE_TOO_BIG = 1009  # RFC 6455 "message too big"
ARRAY_KINDS = "biuf"  # numpy kinds: bool, signed and unsigned integers, floats
FRAME_FIELDS = ("rgb", "depth", "intrinsics", "camera_to_base")  # an act request's arrays, in act's order
MAX_DIMS = 32


class WireError(ValueError):
    """A message that does not follow this protocol (the server answers it with an error message)."""


class ServerError(RuntimeError):
    """The server's error answer to a request, or its refusal of the connection; ``message`` is the server's own
    words, ``code`` the websocket close code when the server closed the connection (else None)."""

    def __init__(self, message: str, code: int | None = None):
        super().__init__(message)
        self.message, self.code = message, code


# ------------------------------------------------------------------------------------------ arrays


def encode_array(a: np.ndarray) -> dict:
    """An array as typed raw bytes (C order); a refused dtype raises WireError."""
    a = np.ascontiguousarray(a)
    check_dtype(a.dtype)
    data = a.reshape(-1).view(np.uint8).data  # the array's own bytes: msgpack copies them once, into the message
    return {"__ndarray__": True, "dtype": a.dtype.str, "shape": list(a.shape), "data": data}


def check_dtype(dtype: np.dtype) -> None:
    if dtype.kind not in ARRAY_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise WireError(f"arrays of dtype {dtype} cannot be sent (only bool, integer and float arrays)")


def decode_array(d: dict) -> np.ndarray:
    """The array of an ``encode_array`` map (read-only, sharing the message's bytes); anything else raises
    WireError with the reason."""
    try:
        dtype = np.dtype(d["dtype"]) if isinstance(d.get("dtype"), str) else None
    except TypeError:
        dtype = None
    if dtype is None:
        raise WireError(f"an array's dtype must be a numpy dtype string such as '<f4', got {d.get('dtype')!r}")
    check_dtype(dtype)
    shape, data = d.get("shape"), d.get("data")
    if not isinstance(shape, list) or len(shape) > MAX_DIMS or \
            not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
        raise WireError(f"an array's shape must be a list of at most {MAX_DIMS} sizes >= 0, got {shape!r}")
    if not isinstance(data, bytes):
        raise WireError(f"an array's data must be binary, got {type(data).__name__}")
    want = math.prod(shape) * dtype.itemsize
    if len(data) != want:
        raise WireError(f"an array of shape {tuple(shape)} and dtype {dtype} holds {want} bytes, got {len(data)}")
    return np.frombuffer(data, dtype).reshape(shape)


def _default(obj):
    if isinstance(obj, np.ndarray):
        return encode_array(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot send a {type(obj).__name__}")


def _hook(d: dict):
    return decode_array(d) if "__ndarray__" in d else d


# ------------------------------------------------------------------------------------------ messages


def pack(message: dict) -> bytes:
    """A message as one msgpack map (numpy arrays as typed raw bytes)."""
    return msgpack.packb(message, default=_default, use_bin_type=True)


def unpack(data) -> dict:
    """The message of one binary frame; WireError for a text frame, bytes that are not msgpack, anything but a map
    or a malformed array."""
    if isinstance(data, str):
        raise WireError("a text frame: send each message as one msgpack binary frame (mov3d.client.wire)")
    try:
        message = msgpack.unpackb(data, raw=False, object_hook=_hook, strict_map_key=True)
    except WireError:
        raise
    except Exception as e:  # noqa: BLE001 - msgpack's own errors (ExtraData, FormatError, StackError, ...)
        raise WireError(f"not a msgpack message ({type(e).__name__}: {e})") from None
    if not isinstance(message, dict):
        raise WireError(f"a message must be a msgpack map, got {type(message).__name__}")
    return message


def hello(metadata: dict) -> dict:
    return {"type": "hello", "protocol": PROTOCOL, "metadata": metadata}


def act_request(request_id: int, frames: list, task: str | None) -> dict:
    """An act request for ``frames`` (``action.check_frames``' tuples, one per camera)."""
    msg = {"type": "act", "id": int(request_id), "task": task}
    for i, name in enumerate(FRAME_FIELDS):
        msg[name] = [f[i] for f in frames]
    return msg


def parse_request(message: dict) -> tuple:
    """(id, act's keyword arguments) of an act request; WireError names what is missing or wrong."""
    if message.get("type") != "act":
        raise WireError(f"unknown message type {message.get('type')!r} (this server answers 'act' requests)")
    missing = [k for k in FRAME_FIELDS if k not in message]
    if missing:
        raise WireError(f"missing field{'s' if len(missing) > 1 else ''} {', '.join(missing)} (an act request has "
                        f"{', '.join(FRAME_FIELDS)} and task)")
    task = message.get("task")
    if task is not None and not isinstance(task, str):
        raise WireError(f"task must be a string or nil, got {type(task).__name__}")
    for k in FRAME_FIELDS:
        v = message[k]
        if not all(isinstance(a, np.ndarray) for a in (v if isinstance(v, list) else [v])):
            raise WireError(f"{k} must be an array or a list of arrays (one per camera)")
    return message.get("id"), dict({k: message[k] for k in FRAME_FIELDS}, task=task)


def _id(request_id):
    return request_id if isinstance(request_id, int) and not isinstance(request_id, bool) else None


def action_answer(request_id, action, ms: float) -> dict:
    return {"type": "action", "id": _id(request_id), **action.as_dict(), "ms": float(ms)}


def error_answer(request_id, message: str) -> dict:
    return {"type": "error", "id": _id(request_id), "message": str(message)}


def parse_answer(message: dict, url: str = "the server") -> tuple:
    """(the action's fields (position, quaternion, gripper_open), the server's ms) of an answer to an act request;
    an error answer, or one of another type, is a ``ServerError`` — the client's side of ``action_answer`` and
    ``error_answer``."""
    if message.get("type") == "error":
        raise ServerError(str(message.get("message")))
    if message.get("type") != "action":
        raise ServerError(f"unexpected answer from {url}: type {message.get('type')!r}")
    return (message["position"], message["quaternion"], message["gripper_open"]), message.get("ms")
