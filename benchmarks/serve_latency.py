"""What serving costs: ``PolicyClient.act`` through ``mov3d serve`` on loopback against in-process ``Policy.act`` on
the same 640 x 480 RGB-D frames, in one run, and the server under 8 concurrent clients.

1. Added latency: the policy (benchmarks/act_latency.py's: finetune_metaworld_cpu size, rot_bins 72, the GeoLink
   branch; random weights) is saved as a run; ``mov3d serve --policy RUN --port 0`` runs it in a subprocess (as it
   runs beside a robot: its own process, one worker thread); this process loads the same run. ``--iters`` times, in
   turn: in-process ``act`` on a frame, then ``PolicyClient.act`` on the same frame (the answers must be equal).
   Printed: the medians of both, the median of the paired difference (the added ms), and the round trip less the
   server's own time in ``act`` (``PolicyClient.last_act_ms``): the network's and the wire format's share, free
   of the run-to-run noise of the forward pass. The goal: at most 10 ms added (issue 36).
2. Load: ``--clients`` clients (threads, each its own connection) x ``--requests`` requests at once, each client on
   its own frame; every answer is checked against in-process ``act`` on that frame. Printed: p50 / p99 latency per
   request, answers right / wrong / lost, wall seconds and requests per second. The server computes one ``act`` at
   a time, so under load a request waits for the others in the queue.

Frames: act_latency's D435-like camera over a table and a box, a tenth of the pixels without a reading (each load
client's frame drops another pattern of pixels). One torch thread on both sides (``OMP_NUM_THREADS``, default 1).

Usage: OMP_NUM_THREADS=1 python benchmarks/serve_latency.py [--quick] [--iters 20] [--clients 8] [--requests 50]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from act_latency import build_policy, synthetic_frame  # benchmarks/ (a script's folder is on sys.path)


def start_server(run: Path, log: Path) -> tuple[subprocess.Popen, str]:
    """``mov3d serve --policy RUN --port 0`` in a subprocess; (process, its URL) once it listens."""
    proc = subprocess.Popen([sys.executable, "-m", "mov3d", "serve", "--policy", str(run), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=log.open("w"), text=True)
    line = proc.stdout.readline()
    m = re.search(r"on (ws://\S+?);", line)
    if not m:
        proc.kill()
        raise SystemExit(f"mov3d serve did not start: {line!r}; see {log}")
    return proc, m.group(1)


def pct(values, q) -> float:
    return float(np.percentile(np.asarray(values), q))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=20, help="paired in-process / served calls")
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--requests", type=int, default=50, help="per client")
    ap.add_argument("--quick", action="store_true", help="5 pairs, 8 clients x 5 requests")
    a = ap.parse_args()
    if a.quick:
        a.iters, a.requests = 5, 5
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    from mov3d.client import PolicyClient
    from mov3d_client.action import check_frames
    from mov3d_client.wire import act_request, pack, unpack
    from mov3d.config import load_recipe
    from mov3d.geometry import look_at
    from mov3d.policy import load
    from mov3d.policy.io import save_policy

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    K = np.array([[615.0, 0.0, 320.0], [0.0, 615.0, 240.0], [0.0, 0.0, 1.0]])
    T = look_at([0.0, 0.2, 0.8], [0.0, 0.7, 0.1])
    rgb, depth = synthetic_frame(K, T)
    tmp = Path(tempfile.mkdtemp(prefix="serve-latency-"))
    model, _ = build_policy("tiny")
    save_policy(tmp / "run", model, {"kind": "tiny"}, load_recipe("finetune_metaworld_cpu", ["policy.rot_bins=72"]))
    policy = load(tmp / "run")
    request = pack(act_request(1, check_frames(rgb, depth, K, T), "task"))
    t0 = time.perf_counter()
    for _ in range(20):
        unpack(pack(act_request(1, check_frames(rgb, depth, K, T), "task")))
    wire_ms = (time.perf_counter() - t0) / 20 * 1000
    print(f"policy: finetune_metaworld_cpu size, rot_bins 72, GeoLink tiny; frame 640x480; a request is "
          f"{len(request) / 1e6:.2f} MB (check + encode + decode: {wire_ms:.1f} ms in this process); "
          f"torch {torch.__version__}, {torch.get_num_threads()} thread(s) each side", flush=True)

    proc, url = start_server(tmp / "run", tmp / "serve.log")
    try:
        client = PolicyClient(url)
        local, served, over = [], [], []
        want = policy.act(rgb, depth, K, T)
        assert client.act(rgb, depth, K, T) == want  # warm-up of both, and the answers agree
        for _ in range(a.iters):
            t0 = time.perf_counter()
            x = policy.act(rgb, depth, K, T)
            t1 = time.perf_counter()
            y = client.act(rgb, depth, K, T)
            t2 = time.perf_counter()
            assert x == y == want, "the server's answer differs from in-process act"
            local.append(1000 * (t1 - t0))
            served.append(1000 * (t2 - t1))
            over.append(1000 * (t2 - t1) - client.last_act_ms)
        client.close()
        added = np.subtract(served, local)
        print(f"\n{a.iters} pairs, interleaved (ms):")
        print("| | p50 | p90 | min |")
        print("|---|---|---|---|")
        for name, v in (("in-process act", local), ("through the server (PolicyClient.act)", served),
                        ("added: served - in-process, paired", added),
                        ("added: round trip - the server's own act", over)):
            print(f"| {name} | {pct(v, 50):.1f} | {pct(v, 90):.1f} | {min(v):.1f} |")
        print(f"served / in-process (p50): x{pct(served, 50) / pct(local, 50):.3f}; goal: at most 10 ms added -> "
              f"{'met' if pct(over, 50) <= 10 else 'NOT met'} ({pct(over, 50):.1f} ms)", flush=True)

        frames = []
        for i in range(a.clients):
            d = depth.copy()
            d.ravel()[i::17 + i] = 0.0  # each client its own frame
            frames.append((rgb, d, K, T))
        expected = [policy.act(*f) for f in frames]
        lat, right, wrong, errors = [], [0], [0], []
        lock = threading.Lock()

        def one(i):
            try:
                with PolicyClient(url, timeout=600) as c:
                    for _ in range(a.requests):
                        t0 = time.perf_counter()
                        got = c.act(*frames[i])
                        ms = 1000 * (time.perf_counter() - t0)
                        with lock:
                            lat.append(ms)
                            right[0] += got == expected[i]
                            wrong[0] += got != expected[i]
            except Exception as e:  # noqa: BLE001 - counted as lost
                errors.append(repr(e))

        t0 = time.perf_counter()
        threads = [threading.Thread(target=one, args=(i,)) for i in range(a.clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.perf_counter() - t0
        n = a.clients * a.requests
        print(f"\nload: {a.clients} concurrent clients x {a.requests} requests = {n}")
        print(f"latency per request p50 {pct(lat, 50):.0f} ms, p99 {pct(lat, 99):.0f} ms (max {max(lat):.0f}); "
              f"answers right {right[0]}, wrong {wrong[0]}, lost {n - len(lat)}"
              + (f" ({errors[0]})" if errors else "")
              + f"; {wall:.1f} s wall, {len(lat) / wall:.2f} requests/s "
              f"(one act at a time: in-process act p50 {pct(local, 50):.0f} ms = {1000 / pct(local, 50):.2f}/s)")
    finally:
        proc.terminate()
        proc.wait(60)
    print(f"load average {os.getloadavg()[0]:.1f} on {len(os.sched_getaffinity(0))} cores (a shared machine: "
          f"other jobs' load falls on both sides alike, interleaved); server log: {tmp / 'serve.log'} "
          f"(exit {proc.returncode})")


if __name__ == "__main__":
    main()
