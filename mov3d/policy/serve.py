"""``mov3d serve``: a trained policy answering ``act`` over a websocket, for a robot computer that runs
``mov3d.client.PolicyClient`` (docs/deploy.md).

The policy is loaded once (``mov3d.policy.load(RUN, device)``). A client connects (with the shared token, when
the server has one: ``Authorization: Bearer TOKEN``, compared in constant time) and gets the hello with the
policy's metadata; then each binary frame it sends is one act request and gets one answer: the action, or an
error message. The wire format is ``mov3d_client.wire``'s (the mov3d-client distribution), the one module both sides use.

Nothing a client sends takes the server down: a frame that is not msgpack, a text frame, a missing field, an
array of a refused dtype, inputs ``act`` refuses (a wrong shape, integer depth, an unknown task) and anything
``act`` raises are error answers, and the connection stays open for the next request; a frame over
``max_message_bytes`` closes that connection (1009, with the limit in the reason), and the others carry on.

Threading: the asyncio event loop reads and writes every connection; each ``act`` runs on one worker thread, so
requests are computed one at a time in arrival order, with the thread count of in-process ``act`` (each answer is
the Action ``act`` gives in-process on the same frames). A client that is slow to send or to read, or that stalls,
holds only its own connection, never the loop or the worker; concurrent clients wait for the worker in turn.
"""

from __future__ import annotations

import asyncio
import collections
import hmac
import ipaddress
import logging
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d_client.wire import (CLOSE_REFUSED, CLOSE_TOO_BIG, DEFAULT_HOST, DEFAULT_PORT, MAX_MESSAGE_BYTES, PROTOCOL,
                               WireError, action_answer, error_answer, hello, pack, parse_request, unpack)
from mov3d.errors import Mov3dError

log = logging.getLogger(__name__)


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1): reachable from this computer only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name, or "" (every interface)


def ws_url(host: str, port: int) -> str:
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"


def policy_metadata(run: Path, policy, max_message_bytes: int = MAX_MESSAGE_BYTES) -> dict:
    """The hello's metadata for ``policy`` loaded from ``run``: what a client needs to act and to know which
    weights answer it."""
    from mov3d import __version__
    from mov3d.policy.io import policy_paths
    from mov3d.store.hashing import sha256_file

    info = policy.info()  # tasks, bounds, views and what the kind adds (its orientation classes), as the hello had them
    return {"protocol": PROTOCOL, "mov3d_version": __version__, "run": str(Path(run).resolve()),
            "weights_sha256": sha256_file(policy_paths(Path(run))[0]), **info,
            "device": str(policy.device), "max_message_bytes": int(max_message_bytes)}


@dataclass
class ServeSummary:
    """What a server did, for the line ``mov3d serve`` prints when it stops."""

    requests: int = 0
    errors: int = 0
    connections: int = 0
    refused: int = 0
    seconds: float = 0.0
    act_ms: collections.deque = field(default_factory=lambda: collections.deque(maxlen=10_000))

    def lines(self) -> list[str]:
        p50 = f"; act p50 {float(np.median(self.act_ms)):.1f} ms" if self.act_ms else ""
        return [f"stopped after {self.seconds:.0f} s: {self.requests} requests answered ({self.errors} with an error) "
                f"over {self.connections} connections, {self.refused} refused{p50}"]


class PolicyServer:
    """A policy (a ``mov3d.policy.deploy.Policy``) answering act requests on ``host``:``port`` (0: a free port).
    ``serve(stop)`` runs it on the caller's event loop until ``stop`` is set; ``start()`` / ``stop()`` run it on a
    thread of its own (tests, notebooks). ``addresses``: the (host, port) of every bound socket, once bound."""

    def __init__(self, policy, metadata: dict, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 token: str | None = None, max_message_bytes: int = MAX_MESSAGE_BYTES):
        self.policy, self.host, self.port = policy, host, int(port)
        self.token = token or None
        self.max_message_bytes = int(max_message_bytes)
        self.metadata = {**metadata, "max_message_bytes": self.max_message_bytes}
        self.addresses: list[tuple[str, int]] = []
        self.summary = ServeSummary()
        self._pool: ThreadPoolExecutor | None = None
        self._thread = self._loop = self._stop = None

    @property
    def url(self) -> str:
        return ws_url(*self.addresses[0])

    def ready_lines(self) -> list[str]:
        """What ``mov3d serve`` prints once it listens: where, and which policy."""
        m = self.metadata
        where = ", ".join(ws_url(h, p) for h, p in self.addresses)
        return [f"serving {m.get('run')} (tasks {', '.join(m.get('tasks', [])) or '(none)'}; weights sha256 "
                f"{str(m.get('weights_sha256'))[:12]}...; {m.get('device')}) on {where}"
                f"{'' if self.token is None else ', token required'}; Ctrl-C or SIGTERM stops it"]

    async def serve(self, stop: asyncio.Event, ready=None) -> None:
        """Serve until ``stop`` is set, then close every connection (1001, going away) and return. ``ready(self)``
        is called once the sockets are bound."""
        from websockets.asyncio.server import serve

        t0 = time.perf_counter()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mov3d-act")
        try:
            async with serve(self._connection, self.host, self.port, max_size=self.max_message_bytes,
                             max_queue=4, compression=None) as server:  # at most 4 frames buffered per client
                self.addresses = [tuple(s.getsockname()[:2]) for s in server.sockets]
                if ready is not None:
                    ready(self)
                await stop.wait()
                log.info("stopping: closing %d connection(s)", len(server.connections))
        finally:
            self._pool.shutdown(wait=True)
            self.summary.seconds = time.perf_counter() - t0

    async def _connection(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        peer = "%s:%s" % tuple(ws.remote_address[:2]) if ws.remote_address else "?"
        if self.token is not None:
            given = ws.request.headers.get("Authorization", "")
            if not hmac.compare_digest(given.encode(), f"Bearer {self.token}".encode()):
                self.summary.refused += 1
                log.warning("%s refused: %s token", peer, "a wrong" if given else "no")
                # a close reason holds at most 123 bytes
                await ws.close(CLOSE_REFUSED, "missing or wrong token (the server's --token or MOV3D_SERVE_TOKEN; "
                               "PolicyClient(url, token=...))")
                return
        self.summary.connections += 1
        log.info("%s connected", peer)
        loop = asyncio.get_running_loop()
        try:
            await ws.send(pack(hello(self.metadata)))
            async for data in ws:
                t0 = time.perf_counter()
                rid, task = None, None
                try:
                    message = unpack(data)
                    rid, task = message.get("id"), message.get("task")
                    rid, kwargs = parse_request(message)
                except WireError as e:
                    answer, act_ms = error_answer(rid, str(e)), None
                else:
                    answer, act_ms = await loop.run_in_executor(self._pool, self._act, rid, kwargs)
                await ws.send(pack(answer))
                self._record(peer, rid, task, answer, act_ms, 1000 * (time.perf_counter() - t0))
        except ConnectionClosed as e:
            if CLOSE_TOO_BIG in (getattr(e.rcvd, "code", None), getattr(e.sent, "code", None)):
                log.warning("%s closed: a message over the %d-byte limit", peer, self.max_message_bytes)
        finally:
            log.info("%s disconnected", peer)

    def _act(self, rid, kwargs: dict) -> tuple[dict, float]:
        """On the worker thread: the answer to one request, never an exception."""
        t0 = time.perf_counter()
        try:
            action = self.policy.act(**kwargs)
        except Mov3dError as e:  # what act refuses: the client's to fix
            return error_answer(rid, str(e)), 1000 * (time.perf_counter() - t0)
        except Exception as e:  # noqa: BLE001 - one bad request must not take the server down
            log.warning("act raised on request %s", rid, exc_info=True)
            return error_answer(rid, f"act failed: {type(e).__name__}: {e}"), 1000 * (time.perf_counter() - t0)
        ms = 1000 * (time.perf_counter() - t0)
        return action_answer(rid, action, ms), ms

    def _record(self, peer: str, rid, task, answer: dict, act_ms: float | None, ms: float) -> None:
        """One log line per request: the client, the request id and task, the latency, the outcome."""
        s = self.summary
        s.requests += 1
        task = task if task is None or len(str(task)) <= 40 else f"{str(task)[:40]}..."
        took = f"{ms:.1f} ms" + (f" (act {act_ms:.1f} ms)" if act_ms is not None else "")
        if answer["type"] == "error":
            s.errors += 1
            log.warning("%s #%s task=%s: %s, error: %s", peer, rid, task, took, answer["message"])
        else:
            s.act_ms.append(act_ms)
            log.info("%s #%s task=%s: %s", peer, rid, task, took)

    # ------------------------------------------------------------------------------------------ own thread

    def start(self, timeout: float = 60.0) -> PolicyServer:
        """Serve on a background thread; returns once the sockets are bound (``url``, ``addresses``)."""
        bound, failed = threading.Event(), []

        def main():
            async def run():
                self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
                await self.serve(self._stop, ready=lambda _: bound.set())

            try:
                asyncio.run(run())
            except BaseException as e:  # noqa: BLE001 - handed to the caller of start()
                failed.append(e)
                bound.set()

        self._thread = threading.Thread(target=main, name="mov3d-serve", daemon=True)
        self._thread.start()
        bound.wait(timeout)
        if failed:
            raise failed[0]
        return self

    def stop(self) -> None:
        """Stop a server ``start`` started: close its connections and wait for its thread."""
        if self._thread is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join()
            self._thread = None


def check_options(host: str, token: str | None, device: str) -> None:
    """Refuse, in one line each, what ``mov3d serve`` must not do: listen beyond this computer without a token, or
    use a device torch does not have."""
    import torch

    if not is_loopback(host) and not token:
        raise Mov3dError(f"--host {host or '(every interface)'} is reachable from other computers: set a token "
                         f"(--token, or MOV3D_SERVE_TOKEN in the environment) so that only clients holding it are "
                         f"answered, or keep the default --host {DEFAULT_HOST} (an SSH tunnel reaches it safely)")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise Mov3dError(f"--device {device}: {e} (cpu or cuda)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise Mov3dError(f"--device {device}: torch sees no CUDA device here (serve on --device cpu)")
    if dev.type not in ("cpu", "cuda"):
        raise Mov3dError(f"--device {device}: cpu or cuda")


def run_server(run: Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, device: str = "cpu",
               token: str | None = None, ready=None) -> ServeSummary:
    """``mov3d serve``: load the policy of ``run`` on ``device`` and serve it until SIGINT or SIGTERM (then close
    every connection and return the summary). ``ready(server)`` is called once it listens. Call it from the main
    thread (it installs the signal handlers)."""
    from mov3d.policy.deploy import load

    check_options(host, token, device)
    policy = load(Path(run), device)
    server = PolicyServer(policy, policy_metadata(Path(run), policy), host, port, token)
    if not is_loopback(host):
        log.warning("listening on %s: other computers can reach this port; only clients with the token are "
                    "answered, but ws:// is not encrypted: keep it on the robot's own network (docs/deploy.md)", host)

    async def main():
        stop, loop = asyncio.Event(), asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, lambda s=sig: (log.info("%s: stopping", signal.Signals(s).name), stop.set()))
        await server.serve(stop, ready)

    asyncio.run(main())
    return server.summary


def served_policy(url: str, run: Path, token: str | None = None):
    """A ``PolicyClient`` of the server at ``url``, checked to serve the weights of ``run`` (their sha256): what
    ``mov3d eval --server`` acts through. One clear line when the server is unreachable, refuses, or serves other
    weights."""
    from mov3d.client import PolicyClient, ServerError
    from mov3d.policy.io import policy_paths
    from mov3d.store.hashing import sha256_file

    try:
        client = PolicyClient(url, token)
    except (ConnectionError, ServerError, ValueError) as e:
        raise Mov3dError(f"--server {url}: {e}") from None
    want, got = sha256_file(policy_paths(Path(run))[0]), client.metadata.get("weights_sha256")
    if got != want:
        client.close()
        raise Mov3dError(f"--server {url} serves other weights than --policy {run} (sha256 {str(got)[:12]}... of "
                         f"{client.metadata.get('run')}, not {want[:12]}...): serve this run, or evaluate the one served")
    return client


def server_identity(client) -> dict:
    """What results.json records of the server an evaluation acted through."""
    m = client.metadata
    return {"url": client.url, **{k: m.get(k) for k in ("weights_sha256", "mov3d_version", "run", "device")}}
