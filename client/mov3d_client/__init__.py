"""The client of a policy server (``mov3d serve``): ``act`` on a robot computer without torch or the toolkit.

    from mov3d_client import PolicyClient          # (or mov3d.client, which re-exports it in the toolkit)

    policy = PolicyClient("ws://gpu-box:8000", token="...")     # or $MOV3D_SERVE_TOKEN
    policy.metadata["tasks"], policy.metadata["weights_sha256"]
    action = policy.act(rgb, depth, K, T_base_optical, task="pick-bear")
    action.position, action.quaternion, action.gripper_open        # base frame; x y z w; bool

``act`` takes and gives what ``mov3d.policy.load(RUN).act`` does (docs/deploy.md) and returns the same
``Action``, equal to the in-process one on the same frames: the server runs that very ``act``. The inputs are
checked here, with ``act``'s messages, before they are sent (``ValueError``); an error the server answers (an
unknown task, say) raises ``ServerError`` with the server's message. A dropped connection is reopened and the
request sent again once (``act`` has no state); an unreachable server raises ``ConnectionError``.

This package imports numpy, websockets and msgpack, nothing of mov3d (Python 3.8 and later): it is the
``mov3d-client`` distribution (client/pyproject.toml), under an import name of its own (``mov3d_client``), so it
installs beside mov3d or alone; mov3d depends on it and re-exports it as ``mov3d.client``. The wire format, both
ways: ``mov3d_client.wire``.
"""

from __future__ import annotations

import logging
import os
import threading

from websockets.exceptions import ConnectionClosed, InvalidURI, WebSocketException
from websockets.sync.client import connect

from mov3d_client.action import Action, check_frames
from mov3d_client.wire import (CLOSE_REFUSED, CLOSE_TOO_BIG, MAX_MESSAGE_BYTES, PROTOCOL, TOKEN_ENV, ServerError,
                               WireError, act_request, pack, parse_answer, unpack)

__all__ = ["Action", "PolicyClient", "ServerError"]

log = logging.getLogger(__name__)


class PolicyClient:
    """A connection to ``mov3d serve`` at ``url`` (``ws://HOST:PORT``, or ``wss://`` behind a TLS proxy) that acts
    like ``mov3d.policy.load(RUN)``. ``token``: the server's shared token (None: ``$MOV3D_SERVE_TOKEN``, if set).
    ``timeout``: seconds to wait for the connection and for each answer. Connects at once: ``metadata`` is the
    server's hello (tasks, bounds, views, rot_bins, weights_sha256, mov3d_version, ...); ``last_act_ms``: the
    server's own milliseconds in ``act`` for the last answer (the rest of a call's time is the network's, the wire
    format's and the wait for the server's worker). One request at a time (calls from several threads wait for each
    other)."""

    def __init__(self, url: str, token: str | None = None, timeout: float = 30.0):
        self.url, self.timeout = url, float(timeout)
        self.token = token if token is not None else os.environ.get(TOKEN_ENV) or None
        self.metadata: dict = {}
        self.last_act_ms: float | None = None
        self._ws, self._next_id, self._lock = None, 0, threading.Lock()
        self.connect()

    def __repr__(self) -> str:
        return f"PolicyClient({self.url!r}, tasks={self.tasks}, weights_sha256={self.metadata.get('weights_sha256')})"

    # what Policy has, read from the server's metadata
    @property
    def tasks(self) -> tuple:
        return tuple(self.metadata.get("tasks", ()))

    @property
    def bounds(self) -> tuple:
        return tuple(self.metadata.get("bounds", ()))

    @property
    def views(self) -> tuple:
        return tuple(self.metadata.get("views", ()))

    @property
    def rot_bins(self) -> int:
        return int(self.metadata.get("rot_bins", 0))

    def connect(self) -> None:
        """(Re)open the connection and read the server's hello."""
        self.close()
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        try:
            ws = connect(self.url, additional_headers=headers, compression=None, max_size=MAX_MESSAGE_BYTES,
                         open_timeout=self.timeout).__enter__()  # entered by hand: websockets 11 to 17 alike
        except InvalidURI as e:
            raise ValueError(f"{self.url!r} is not a websocket URL (ws://HOST:PORT): {e}") from None
        except (OSError, WebSocketException) as e:  # refused, unreachable, not a websocket server
            raise ConnectionError(f"cannot reach the policy server at {self.url}: {e}") from None
        try:
            hello = unpack(ws.recv(timeout=self.timeout))
        except ConnectionClosed as e:
            ws.close()
            raise _closed(self.url, e) from None
        except (TimeoutError, WireError) as e:
            ws.close()
            raise ConnectionError(f"{self.url} is not a mov3d policy server (no hello: {e or 'timed out'})") from None
        if hello.get("type") != "hello" or hello.get("protocol") != PROTOCOL:
            ws.close()
            raise ConnectionError(f"{self.url} speaks protocol {hello.get('protocol')!r}, this client {PROTOCOL}: "
                                  f"install the mov3d-client of the server's mov3d version")
        self._ws, self.metadata = ws, dict(hello.get("metadata") or {})

    def close(self) -> None:
        ws, self._ws = self._ws, None
        if ws is not None:
            ws.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def act(self, rgb, depth, intrinsics, camera_to_base, task: str | None = None) -> Action:
        """One control step through the server: ``mov3d.policy.load(RUN).act``'s arguments and Action."""
        frames = check_frames(rgb, depth, intrinsics, camera_to_base)
        with self._lock:
            self._next_id += 1
            rid = self._next_id
            data = pack(act_request(rid, frames, task))
            limit = int(self.metadata.get("max_message_bytes", MAX_MESSAGE_BYTES))
            if len(data) > limit:
                raise ValueError(f"this request is {len(data):,} bytes, over the server's limit of {limit:,} "
                                 f"(send fewer or smaller images)")
            answer = self._exchange(data, rid)
        fields, self.last_act_ms = parse_answer(answer, self.url)
        return Action(*fields)

    def _exchange(self, data: bytes, rid: int) -> dict:
        """Send one request and read its answer; after a dropped connection, reconnect and send it once more."""
        for attempt in (0, 1):
            if self._ws is None:
                self.connect()
            try:
                self._ws.send(data)
                while True:
                    answer = unpack(self._ws.recv(timeout=self.timeout))
                    if answer.get("id") in (rid, None):
                        return answer  # other ids: answers to requests given up on (timed out)
            except TimeoutError:
                self.close()  # its answer may still come: a new connection keeps answers apart
                raise TimeoutError(f"no answer from {self.url} within {self.timeout:g} s") from None
            except (ConnectionClosed, OSError) as e:  # OSError: the socket failed under websockets
                self.close()
                rcvd = getattr(e, "rcvd", None)
                if attempt or (rcvd is not None and rcvd.code in (CLOSE_REFUSED, CLOSE_TOO_BIG)):
                    raise _closed(self.url, e) from None
                log.warning("the connection to %s dropped (%s); reconnecting", self.url, e)
        raise AssertionError("unreachable")


def _closed(url: str, e: Exception) -> Exception:
    rcvd = getattr(e, "rcvd", None)
    if rcvd is not None and rcvd.code in (CLOSE_REFUSED, CLOSE_TOO_BIG):
        return ServerError(f"the server at {url} closed the connection: {rcvd.reason or rcvd.code}", rcvd.code)
    return ConnectionError(f"the connection to {url} closed: {e}")
