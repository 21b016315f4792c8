"""A policy served over the network (mov3d.policy.serve) and its client (mov3d.client): the answers of in-process
act, concurrent and slow clients, every bad message answered without taking the server down, the token, loopback
binding, reconnection, `mov3d serve` stopped by SIGTERM, and a client that imports neither torch nor the toolkit."""

import ast
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import msgpack
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from mov3d.client import Action, PolicyClient, ServerError
from mov3d_client.wire import MAX_MESSAGE_BYTES, PROTOCOL, WireError, encode_array, pack, unpack
from mov3d.errors import Mov3dError
from mov3d.policy import load
from mov3d.policy.serve import PolicyServer, check_options, policy_metadata
from mov3d.store.hashing import sha256_file
from test_deploy import CAM, CAM2, K, scene_frame, small_policy

ROOT = Path(__file__).resolve().parents[1]
SMALL_K = np.array([[150.0, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]])  # a 160 x 120 image: quick acts


def frame(cam=CAM, holes: int = 0):
    """A 160 x 120 RGB-D frame of test_deploy's table and box (``holes``: every n-th pixel without a reading)."""
    rgb, depth, _ = scene_frame(SMALL_K, cam, w=160, h=120)
    if holes:
        depth = depth.copy()
        depth.ravel()[::holes] = 0.0
    return rgb, depth, SMALL_K, cam


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from mov3d.config import load_recipe
    from mov3d.policy.io import save_policy

    path = tmp_path_factory.mktemp("serve") / "run"
    save_policy(path, small_policy(tasks=("a", "b"), rot_bins=8).model, {"kind": "none"}, load_recipe("finetune_tiny"))
    return path


@pytest.fixture(scope="module")
def policy(run):
    return load(run)


@pytest.fixture(scope="module")
def server(run, policy):
    s = PolicyServer(policy, policy_metadata(run, policy), port=0).start()
    yield s
    s.stop()


def raw(url):
    """A websocket that speaks no mov3d: what a broken or hostile client sends. Returns (socket, hello)."""
    ws = connect(url, compression=None, max_size=MAX_MESSAGE_BYTES).__enter__()
    return ws, unpack(ws.recv(timeout=30))


def good_request(rid=7, task="a", cam=CAM):
    rgb, depth, K_, T = frame(cam)
    return {"type": "act", "id": rid, "rgb": rgb, "depth": depth, "intrinsics": K_, "camera_to_base": T, "task": task}


def test_the_client_answers_what_in_process_act_answers(server, policy, run):
    """The hello carries the policy's metadata (its weights' sha256 among it); PolicyClient.act equals
    load(RUN).act on the same frames: one camera, two cameras, each task, a frame with holes."""
    with PolicyClient(server.url) as client:
        m = client.metadata
        assert m["weights_sha256"] == sha256_file(run / "policy.safetensors") and m["protocol"] == PROTOCOL
        assert (m["tasks"], m["rot_bins"], m["mov3d_version"]) == (["a", "b"], 8, "0.1.0")
        assert client.tasks == policy.tasks and client.bounds == policy.bounds and client.views == policy.views
        for task in ("a", "b"):
            for args in (frame(), frame(CAM2, holes=7)):
                got = client.act(*args, task=task)
                assert isinstance(got, Action) and got == policy.act(*args, task=task)
        (r1, d1, k1, t1), (r2, d2, k2, t2) = frame(), frame(CAM2)
        both = client.act([r1, r2], [d1, d2], [k1, k2.ravel().tolist()], (t1, t2), task="b")
        assert both == policy.act([r1, r2], [d1, d2], [k1, k2], [t1, t2], task="b")
        bgr_flipped = r1[..., ::-1]  # a view, not contiguous: sent as its own bytes
        assert client.act(bgr_flipped, d1, k1, t1, task="a") == policy.act(bgr_flipped, d1, k1, t1, task="a")


def test_eight_concurrent_clients_are_all_answered_right(server, policy):
    """8 clients x 10 requests at once, each on its own frame and task: every answer equals in-process act on
    that frame; none is lost or swapped."""
    cams = [CAM, CAM2]
    want = {(i, j): policy.act(*frame(cams[i % 2], holes=3 + j % 5), task="ab"[i % 2]) for i in range(8) for j in range(10)}
    got, errors = {}, []

    def client(i):
        try:
            with PolicyClient(server.url) as c:
                for j in range(10):
                    got[i, j] = c.act(*frame(cams[i % 2], holes=3 + j % 5), task="ab"[i % 2])
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(repr(e))

    threads = [threading.Thread(target=client, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert errors == [] and len(got) == 80
    assert [k for k in want if got[k] != want[k]] == []


BAD = {  # what a broken client sends -> the start of the error answer
    "garbage bytes": (b"\xc1\x00\xff garbage", "not a msgpack message"),
    "a text frame": ('{"type": "act"}', "a text frame"),
    "not a map": (msgpack.packb([1, 2, 3]), "a message must be a msgpack map"),
    "an unknown type": (pack({"type": "train", "id": 1}), "unknown message type 'train'"),
    "a missing field": (pack({k: v for k, v in good_request().items() if k != "depth"}), "missing field depth"),
    "a wrong shape": (pack({**good_request(), "rgb": np.zeros((120, 160, 4), np.uint8)}),
                      "camera 0: rgb must be (H, W, 3) uint8, got (120, 160, 4) uint8"),
    "an integer depth image": (pack({**good_request(), "depth": np.zeros((120, 160), np.uint16)}),
                               "camera 0: depth must be float metres, got uint16"),
    "an unknown task": (pack(good_request(task="fly")), "unknown task 'fly'; this policy knows: a, b"),
    "no task for a two-task policy": (pack(good_request(task=None)), "this policy was trained on 2 tasks"),
    "a task that is not a string": (pack(good_request(task=3)), "task must be a string"),
    "an object array": (pack({**good_request(), "depth": {"__ndarray__": True, "dtype": "|O", "shape": [1],
                                                          "data": b"\0" * 8}}), "arrays of dtype object cannot be sent"),
    "truncated array bytes": (pack({**good_request(), "depth": {**encode_array(np.zeros((120, 160), np.float32)),
                                                                "data": b"\0" * 10}}), "an array of shape (120, 160)"),
    "a non-rigid pose": (pack({**good_request(), "camera_to_base": CAM * 2}), "camera 0: camera_to_base must be a rigid"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_a_bad_message_gets_an_error_answer_and_the_next_request_is_answered(server, policy, name):
    """Each bad message: one error answer with the reason (act's own message where act refuses it), on a
    connection that stays open: the next good request on it is answered right."""
    data, reason = BAD[name]
    ws, hello = raw(server.url)
    assert hello["type"] == "hello"
    ws.send(data)
    answer = unpack(ws.recv(timeout=30))
    assert answer["type"] == "error" and answer["message"].startswith(reason), answer
    ws.send(pack(good_request(rid=8)))
    answer = unpack(ws.recv(timeout=30))
    assert answer["type"] == "action" and answer["id"] == 8
    want = policy.act(*frame(), task="a")
    assert Action(answer["position"], answer["quaternion"], answer["gripper_open"]) == want
    ws.close()


def test_a_message_over_the_limit_closes_only_its_connection(server, policy):
    """A frame over MAX_MESSAGE_BYTES (16 MiB): that connection is closed with 1009 and a reason; another client,
    connected all along, and a new one are answered right."""
    assert MAX_MESSAGE_BYTES == 16 * 2**20
    other = PolicyClient(server.url)
    ws, _ = raw(server.url)
    with pytest.raises(ConnectionClosed) as closed:
        ws.send(b"\0" * (MAX_MESSAGE_BYTES + 1))
        ws.recv(timeout=30)
    assert closed.value.rcvd.code == 1009 and "limit" in closed.value.rcvd.reason, closed.value
    want = policy.act(*frame(), task="b")
    assert other.act(*frame(), task="b") == want
    with PolicyClient(server.url) as new:
        assert new.act(*frame(), task="b") == want
    other.close()


def _masked_frame(payload: bytes) -> bytes:
    """One binary websocket frame as a client sends it (FIN, opcode 2, masked, 64-bit length)."""
    mask = b"\x01\x02\x03\x04"
    body = (np.frombuffer(payload, np.uint8) ^ np.resize(np.frombuffer(mask, np.uint8), len(payload))).tobytes()
    return bytes([0x82, 0x80 | 127]) + len(payload).to_bytes(8, "big") + mask + body


def test_a_slow_client_does_not_stall_the_others(server, policy):
    """A client sends half a request and stalls: meanwhile another client is answered, three times; then the slow
    one finishes its frame and gets its own right answer."""
    ws, _ = raw(server.url)
    data = _masked_frame(pack(good_request(rid=1, task="b", cam=CAM2)))
    ws.socket.sendall(data[: len(data) // 2])
    with PolicyClient(server.url, timeout=20) as fast:
        for _ in range(3):
            assert fast.act(*frame(), task="a") == policy.act(*frame(), task="a")
    ws.socket.sendall(data[len(data) // 2:])
    answer = unpack(ws.recv(timeout=30))
    assert answer["id"] == 1
    assert Action(answer["position"], answer["quaternion"], answer["gripper_open"]) == policy.act(*frame(CAM2), task="b")
    ws.close()


class SlowPolicy:
    """A policy whose act takes 2 s on task "b": a long forward pass."""

    def __init__(self, policy):
        self.policy = policy

    def act(self, rgb, depth, intrinsics, camera_to_base, task=None):
        if task == "b":
            time.sleep(2.0)
        return self.policy.act(rgb, depth, intrinsics, camera_to_base, task=task)


def test_act_runs_off_the_event_loop(run, policy):
    """While one client's act computes (2 s), another client connects, gets its hello and the error answer to a
    bad message at once: the forward pass never holds the event loop."""
    s = PolicyServer(SlowPolicy(policy), policy_metadata(run, policy), port=0).start()
    try:
        slow, got = PolicyClient(s.url), []
        t = threading.Thread(target=lambda: got.append(slow.act(*frame(), task="b")))
        t.start()
        time.sleep(0.3)  # the slow request is in the worker by now
        t0 = time.perf_counter()
        ws, hello = raw(s.url)
        ws.send(b"not msgpack \xc1")
        answer = unpack(ws.recv(timeout=30))
        waited = time.perf_counter() - t0
        t.join()
        assert hello["type"] == "hello" and answer["type"] == "error" and waited < 1.0, waited
        assert got == [policy.act(*frame(), task="b")]
        ws.close()
        slow.close()
    finally:
        s.stop()


def test_the_client_checks_inputs_as_act_does_and_sends_nothing_bad(server, policy):
    """Inputs in the wrong convention are refused before they leave the robot, with act's own message; an
    error the server answers raises ServerError with the server's message."""
    rgb, depth, K_, T = frame()
    bad = [((rgb, (depth * 1000).astype(np.uint16), K_, T), "depth_mm"), ((rgb, depth[:50], K_, T), "not aligned"),
           ((rgb, depth, K_, T * 2), "rigid"), ((rgb[..., :2], depth, K_, T), "rgb must be"),
           (([rgb, rgb], [depth], [K_], [T]), "per camera"), ((rgb, depth, K_[:2], T), "intrinsics must be")]
    with PolicyClient(server.url) as client:
        before = server.summary.requests
        for args, word in bad:
            with pytest.raises(ValueError, match=word) as here:
                client.act(*args, task="a")
            with pytest.raises(Mov3dError) as there:
                policy.act(*args, task="a")
            assert str(here.value) == str(there.value)
        assert server.summary.requests == before  # nothing was sent
        with pytest.raises(ServerError, match="unknown task 'c'; this policy knows: a, b"):
            client.act(rgb, depth, K_, T, task="c")
        assert client.act(rgb, depth, K_, T, task="a") == policy.act(rgb, depth, K_, T, task="a")


def test_the_token_is_checked_on_connect(run, policy, monkeypatch):
    """A server with a token closes a connection without it, or with another, before its hello (1008, with the
    reason); the right token (given, or from MOV3D_SERVE_TOKEN) is answered."""
    s = PolicyServer(policy, policy_metadata(run, policy), port=0, token="s3cret").start()
    try:
        monkeypatch.delenv("MOV3D_SERVE_TOKEN", raising=False)
        for token in (None, "wrong", "s3cret-and-more"):
            with pytest.raises(ServerError, match="missing or wrong token") as e:
                PolicyClient(s.url, token=token)
            assert e.value.code == 1008
        assert s.summary.refused == 3 and s.summary.connections == 0
        with PolicyClient(s.url, token="s3cret") as c:
            assert c.act(*frame(), task="a") == policy.act(*frame(), task="a")
        monkeypatch.setenv("MOV3D_SERVE_TOKEN", "s3cret")
        with PolicyClient(s.url) as c:
            assert c.metadata["tasks"] == ["a", "b"]
    finally:
        s.stop()


def test_loopback_by_default_and_no_other_host_without_a_token(run, policy):
    """The default host binds 127.0.0.1 alone; any address beyond this computer needs a token; a device torch
    lacks is one line."""
    s = PolicyServer(policy, policy_metadata(run, policy), port=0).start()
    try:
        assert [h for h, _ in s.addresses] == ["127.0.0.1"]
    finally:
        s.stop()
    for host in ("0.0.0.0", "", "::", "192.168.1.5", "robot-box.lab"):
        with pytest.raises(Mov3dError, match="reachable from other computers: set a token"):
            check_options(host, None, "cpu")
        check_options(host, "t0ken", "cpu")
    for host in ("127.0.0.1", "127.0.0.2", "::1", "localhost"):
        check_options(host, None, "cpu")
    with pytest.raises(Mov3dError, match="--device tpu"):
        check_options("127.0.0.1", None, "tpu")


def test_the_client_reconnects_after_the_server_drops_the_connection(run, policy):
    """The server stops (its connections closed) and starts again on the same port: the client's next act is
    answered on a new connection; while no server listens, act raises ConnectionError and the next one, once the
    server is back, is answered."""
    s = PolicyServer(policy, policy_metadata(run, policy), port=0).start()
    port, want = s.addresses[0][1], policy.act(*frame(), task="a")
    client = PolicyClient(s.url)
    assert client.act(*frame(), task="a") == want
    s.stop()
    s = PolicyServer(policy, policy_metadata(run, policy), port=port).start()
    try:
        assert client.act(*frame(), task="a") == want
        assert s.summary.connections == 1  # the client opened a new one
    finally:
        s.stop()
    with pytest.raises(ConnectionError, match="cannot reach the policy server"):
        client.act(*frame(), task="a")
    s = PolicyServer(policy, policy_metadata(run, policy), port=port).start()
    try:
        assert client.act(*frame(), task="a") == want
    finally:
        client.close()
        s.stop()


def _listening(port: int) -> list[str]:
    """The local addresses of this machine's TCP sockets listening on ``port`` (Linux /proc/net/tcp{,6})."""
    out = []
    for name in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if int(p, 16) == port and state == "0A":
                out.append(addr)
    return out


def test_mov3d_serve_listens_on_loopback_answers_and_stops_on_sigterm(run, policy):
    """`mov3d serve --policy RUN --port 0`: prints where it listens (loopback only: no other address listens on
    its port), answers a client as in-process act does, and on SIGTERM closes the client's connection and exits 0
    with its summary."""
    proc = subprocess.Popen([sys.executable, "-m", "mov3d", "serve", "--policy", str(run), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        line = proc.stdout.readline()
        m = re.search(r"on ws://127\.0\.0\.1:(\d+);", line)
        assert m, (line, proc.stderr.read() if proc.poll() is not None else "")
        port = int(m.group(1))
        assert _listening(port) == ["0100007F"]  # 127.0.0.1, nothing on 0.0.0.0 or IPv6
        client = PolicyClient(f"ws://127.0.0.1:{port}")
        assert client.act(*frame(), task="b") == policy.act(*frame(), task="b")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "1 requests answered (0 with an error) over 1 connections" in out
    assert re.search(r"127\.0\.0\.1:\d+ #1 task=b: [\d.]+ ms", err) and "SIGTERM: stopping" in err
    with pytest.raises(ConnectionError):
        client.act(*frame(), task="b")


def _client_distribution() -> dict:
    return tomllib.loads((ROOT / "client" / "pyproject.toml").read_text())


def test_the_client_alone_acts_without_torch_or_the_toolkit(server, policy, tmp_path):
    """What the mov3d-client distribution installs (client/pyproject.toml: the package mov3d_client, its own import
    name) with numpy, websockets and msgpack and nothing else on the path, in a fresh interpreter: import
    mov3d_client, connect, act: the in-process Action, and no torch and no mov3d in sys.modules. Then the same
    import in this environment, where the whole toolkit is installed, imports no more; mov3d.client re-exports it."""
    import shutil

    import websockets

    dist = _client_distribution()["tool"]["setuptools"]
    assert dist["packages"] == ["mov3d_client"] and "package-dir" not in dist
    site = tmp_path / "site"
    shutil.copytree(ROOT / "client" / "mov3d_client", site / "mov3d_client", ignore=shutil.ignore_patterns("__pycache__"))
    deps = tmp_path / "deps"
    deps.mkdir()
    for mod in (np, websockets, msgpack):
        pkg = Path(mod.__file__).parent
        for p in [pkg] + list(pkg.parent.glob(f"{pkg.name}.libs")):
            (deps / p.name).symlink_to(p)
    rgb, depth, K_, T = frame(CAM2, holes=5)
    np.savez(tmp_path / "frame.npz", rgb=rgb, depth=depth, K=K_, T=T)
    code = "\n".join([
        "import json, sys",
        f"sys.path[:0] = [{str(site)!r}, {str(deps)!r}]",
        "import numpy as np",
        "from mov3d_client import PolicyClient",
        f"f = np.load({str(tmp_path / 'frame.npz')!r})",
        f"a = PolicyClient({server.url!r}).act(f['rgb'], f['depth'], f['K'], f['T'], task='b')",
        "mods = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'mov3d', 'mov3d_client'))",
        "print(json.dumps({'action': a.as_dict(), 'modules': mods}))",
    ])
    r = subprocess.run([sys.executable, "-S", "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["action"] == policy.act(rgb, depth, K_, T, task="b").as_dict()
    assert out["modules"] == ["mov3d_client", "mov3d_client.action", "mov3d_client.wire"]
    code = ("import sys, mov3d_client; print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('torch', 'mov3d', 'mov3d_client', 'typer', 'scipy', 'safetensors')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip() == str(["mov3d_client", "mov3d_client.action", "mov3d_client.wire"])
    import mov3d.client
    import mov3d_client

    assert mov3d.client.PolicyClient is mov3d_client.PolicyClient and mov3d.client.wire is mov3d_client.wire


def test_the_two_distributions_share_no_installed_file(tmp_path):
    """The wheels of . and ./client: no path in both (mov3d's holds mov3d/..., the client's mov3d_client/...)."""
    import zipfile

    wheels = {}
    for name, src in (("mov3d", ROOT), ("client", ROOT / "client")):
        out = tmp_path / name
        r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                            str(out), str(src)], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        (whl,) = out.glob("*.whl")
        wheels[name] = {n for n in zipfile.ZipFile(whl).namelist() if ".dist-info/" not in n}
    assert wheels["client"] == {"mov3d_client/__init__.py", "mov3d_client/action.py", "mov3d_client/wire.py"}
    assert not wheels["mov3d"] & wheels["client"] and "mov3d/client/__init__.py" in wheels["mov3d"]


def test_the_client_distribution_runs_on_python_3_8():
    """client/pyproject.toml: Python >= 3.8 (ROS Noetic's), websockets from 13.0 (whose sync client's threads are
    daemons: 11 and 12 hang at exit; 13.1 is the last for 3.8); the client's sources parse as Python 3.8 and import
    only the standard library, numpy, websockets, msgpack and each other."""
    project = _client_distribution()["project"]
    assert project["requires-python"] == ">=3.8"
    assert sorted(re.match(r"[a-z]+", d).group() for d in project["dependencies"]) == ["msgpack", "numpy", "websockets"]
    assert "websockets>=13.0" in project["dependencies"]
    allowed = set(sys.stdlib_module_names) | {"numpy", "websockets", "msgpack", "mov3d_client"}
    files = sorted((ROOT / "client" / "mov3d_client").glob("*.py"))
    assert [f.name for f in files] == ["__init__.py", "action.py", "wire.py"]
    for f in files:
        tree = ast.parse(f.read_text(), feature_version=(3, 8))
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            for n in names:
                assert n.split(".")[0] in allowed, (f.name, n)


def test_arrays_travel_as_typed_bytes_never_pickled():
    """Every numeric dtype round-trips exactly (shape, dtype, values, a non-contiguous view included); object,
    string, structured and complex arrays are refused; a map claiming an array it does not hold is refused."""
    for a in (np.arange(12, dtype=np.uint8).reshape(3, 4), np.linspace(0, 1, 7, dtype=np.float32),
              np.array([[1.5, np.nan], [np.inf, -0.0]]), np.arange(6, dtype=">i4").reshape(2, 3)[:, ::2],
              np.array([True, False]), np.zeros((0, 3), np.int16)):
        back = unpack(pack({"x": a}))["x"]
        assert back.dtype == a.dtype and back.shape == a.shape and np.array_equal(back, a, equal_nan=a.dtype.kind == "f")
    for a in (np.array([object()]), np.array(["a"]), np.zeros(2, [("x", "<f4")]), np.zeros(2, np.complex64)):
        with pytest.raises(WireError, match="cannot be sent"):
            pack({"x": a})
    data = pack({"x": np.zeros(3)})
    assert data == msgpack.packb({"x": {"__ndarray__": True, "dtype": "<f8", "shape": [3], "data": bytes(24)}})
    with pytest.raises(WireError, match="shape must be a list"):
        unpack(msgpack.packb({"__ndarray__": True, "dtype": "<f4", "shape": [-1], "data": b""}))


@pytest.fixture(scope="module")
def reach_run(tmp_path_factory):
    """A finetune_tiny-sized policy of reach-v3 on disk (random weights: the path, not the skill, is tested)."""
    import torch

    from mov3d.config import load_recipe
    from mov3d.policy.io import save_policy
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig

    recipe = load_recipe("finetune_tiny")
    torch.manual_seed(1)
    path = tmp_path_factory.mktemp("reach") / "run"
    save_policy(path, MultiviewPolicy(PolicyConfig.from_recipe(recipe, ("reach-v3",))), {"kind": "none"}, recipe)
    return path


def test_eval_through_the_server_decides_what_in_process_act_decides(reach_run, monkeypatch):
    """Meta-World's corner camera, episodes 0 and 1, three decisions each (the arm moving between them):
    the deployed decision through PolicyClient.act sends the controller exactly the targets and gripper commands
    the deployed decision through in-process act sends."""
    import mov3d.sim.episodes as episodes
    from mov3d.sim import make_task
    from mov3d.sim.policies import parse_policy

    policy = load(reach_run)
    s = PolicyServer(policy, policy_metadata(reach_run, policy), port=0).start()
    sent, execute = {"act": [], "server": []}, episodes.execute_keyframe  # the real controller moves the arm
    try:
        with PolicyClient(s.url) as client:
            sim = make_task("metaworld", "reach-v3", seed=0, cameras=("corner",))
            for via, actor in (("act", policy), ("server", client)):
                monkeypatch.setattr(episodes, "execute_keyframe", lambda sim, target, *a, _via=via, **kw:
                                    (sent[_via].append(target), execute(sim, target, *a, **kw))[1])
                run = parse_policy(str(reach_run)).runner(sim, "reach-v3", actor, camera="corner", max_decisions=3)
                for e in (0, 1):
                    run(e)
            sim.close()
    finally:
        s.stop()
    assert len(sent["act"]) == 6 and s.summary.requests == 6
    for a, b in zip(sent["act"], sent["server"]):
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.quaternion, b.quaternion)
        assert a.gripper_open == b.gripper_open


EVAL = ["eval", "--camera", "corner", "--tasks", "reach-v3", "--episodes", "2", "--no-baselines"]


@pytest.mark.slow  # 12 s alone, 20-30 s beside the rest of the suite on two busy cores
def test_mov3d_eval_through_the_server_gives_the_in_process_outcomes(reach_run, tmp_path):
    """`mov3d eval --camera corner --server URL` on 2 episodes: the outcomes, episode by episode, of `--camera
    corner` in-process; results.json records via: server and the server's weights (the run's)."""
    from typer.testing import CliRunner

    from mov3d.cli import app

    runner = CliRunner()
    policy = load(reach_run)
    s = PolicyServer(policy, policy_metadata(reach_run, policy), port=0).start()
    common = EVAL + ["--policy", str(reach_run)]
    try:
        docs = {}
        for via, extra in (("act", []), ("server", ["--server", s.url])):
            r = runner.invoke(app, common + ["--out", str(tmp_path / via)] + extra)
            assert r.exit_code == 0, r.output
            docs[via] = json.loads((tmp_path / via / "results.json").read_text())["policies"][0]
        assert s.summary.requests > 0 and s.summary.errors == 0
    finally:
        s.stop()
    a, b = docs["act"], docs["server"]
    assert (a["via"], b["via"]) == ("act", "server") and b["server"]["url"] == s.url
    assert b["server"]["weights_sha256"] == a["weights_sha256"] == sha256_file(reach_run / "policy.safetensors")
    assert b["tasks"] == a["tasks"] and len(a["tasks"]["reach-v3"]["outcomes"]) == 2


def test_mov3d_eval_refuses_a_server_of_other_weights_an_unreachable_one_and_no_camera(reach_run, tmp_path):
    """Before any episode, in one line (exit 2): a server that serves other weights than --policy's, a server that
    does not answer, and --server without --camera."""
    from typer.testing import CliRunner

    from mov3d.cli import app
    from mov3d.config import load_recipe
    from mov3d.policy.io import save_policy

    runner = CliRunner()
    common = EVAL + ["--policy", str(reach_run)]
    other = tmp_path / "other"
    save_policy(other, small_policy(tasks=("reach-v3",)).model, {"kind": "none"}, load_recipe("finetune_tiny"))
    o = PolicyServer(load(other), policy_metadata(other, load(other)), port=0).start()
    try:
        r = runner.invoke(app, common + ["--out", str(tmp_path / "x"), "--server", o.url])
    finally:
        o.stop()
    assert r.exit_code == 2 and "serves other weights than --policy" in r.output and len(r.output.splitlines()) == 1
    r = runner.invoke(app, common + ["--out", str(tmp_path / "y"), "--server", o.url])  # stopped: nothing listens
    assert r.exit_code == 2 and "cannot reach the policy server" in r.output
    r = runner.invoke(app, [c for c in common if c not in ("--camera", "corner")] + ["--server", o.url])
    assert r.exit_code == 2 and "--server needs --camera NAME" in r.output
