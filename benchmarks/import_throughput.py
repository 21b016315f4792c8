"""Recording import throughput: ``mov3d demos import`` (mov3d.demos.ros.import_recordings) in frames per second
on a synthetic D435-like recording, per storage kind.

The recording: ``--seconds`` of colour (640 x 480 rgb8) and aligned depth (16UC1 mm) at 30 Hz on
realsense2_camera's topics, camera_info, /tf_static base_link -> camera_link -> camera_color_optical_frame,
/tf base_link -> tool0 at 100 Hz (a reach, a pause, a grasp and a lift), /joint_states at 100 Hz: what one
kinesthetic demonstration of the paper's setting holds. Timed: the whole import of one recording (both passes,
the episode written), wall seconds, after the bag is written; frames/s = colour/depth pairs scanned per second,
and MB/s of the recording read.

Usage: OMP_NUM_THREADS=1 python benchmarks/import_throughput.py [--seconds 10] [--storages mcap,sqlite3,ros1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mov3d.demos.bagfile import RecordingWriter
from mov3d.demos.ros import import_recordings
from mov3d.geometry import T_LINK_OPTICAL, make_transform

K = np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]])


def write_recording(path: Path, storage: str, seconds: float) -> int:
    """A synthetic demonstration (module docstring) -> the number of colour frames."""
    rng = np.random.default_rng(0)
    t0 = 1_700_000_000 * 10**9
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    depth = np.full((480, 640), 0.9, np.float32) + rng.normal(0, 0.002, (480, 640)).astype(np.float32)
    frames = int(seconds * 30)
    with RecordingWriter(path, storage=storage) as w:
        w.camera_info(t0, K, 640, 480)
        w.tf(t0, "base_link", "camera_link", make_transform([0.9, 0.0, 0.6], [0.0, 0.2588, 0.0, 0.9659]), static=True)
        w.tf(t0, "camera_link", "camera_color_optical_frame", T_LINK_OPTICAL, static=True)
        for i in range(int(seconds * 100) + 1):
            t = t0 + i * 10**7
            s = i / (seconds * 100)
            z = 0.4 - 0.3 * min(1.0, 2 * s) + 0.3 * max(0.0, 2 * s - 1.4)
            w.tf(t, "base_link", "tool0", make_transform([0.5, 0.1 * s, z], [1.0, 0.0, 0.0, 0.0]))
            w.joint_state(t, ["panda_finger_joint1"], [0.04 if s < 0.55 else 0.0])
        for i in range(frames):
            t = t0 + int(i * 1e9 / 30)
            w.color(t, rgb)
            w.depth(t + 2 * 10**6, depth)
    return frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--storages", default="mcap,sqlite3,ros1")
    args = ap.parse_args()
    print(f"{'storage':<8} {'frames':>6} {'MB':>7} {'import s':>9} {'frames/s':>9} {'MB/s':>7}")
    for storage in args.storages.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            rec = Path(tmp) / ("demo.bag" if storage == "ros1" else "demo")
            n = write_recording(rec, storage, args.seconds)
            mb = sum(p.stat().st_size for p in ([rec] if rec.is_file() else rec.rglob("*")) if p.is_file()) / 1e6
            t = time.perf_counter()
            s = import_recordings([rec], Path(tmp) / "demos", "pick", options=None)
            dt = time.perf_counter() - t
            assert s.episodes == 1, s.lines()
            print(f"{storage:<8} {n:>6} {mb:>7.0f} {dt:>9.2f} {n / dt:>9.1f} {mb / dt:>7.0f}")


if __name__ == "__main__":
    main()
