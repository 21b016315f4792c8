"""A LeRobot camera's frames to and from MP4 through PyAV (FFmpeg's libraries): RGB as AV1, depth as lossless
12-bit HEVC of ``DepthCoding``'s codes (``layout``'s settings, LeRobot's encoder defaults).

``VideoWriter`` streams frames into a temporary file beside the target and renames it when closed, so a killed
run never leaves a partial video under the final name; the encoders run on one thread (``lp=1`` / ``pools=1``) so
the same frames give the same bytes. ``read_video`` decodes the frames of one episode, ``[from_s, to_s)`` of a
file that may hold several, seeking to the episode first.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mov3d.demos.lerobot.layout import DEPTH_VIDEO, RGB_VIDEO, DepthCoding
from mov3d.store.atomic import TMP_PREFIX

INSTALL = "pip install 'mov3d[lerobot]' (PyAV)"


def require_av():
    try:
        import av
    except ImportError:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"LeRobot datasets need PyAV: {INSTALL}") from None
    return av


def codec_options(settings: dict) -> dict:
    """The FFmpeg options of an encoder setting, as strings (LeRobot's ``get_codec_options`` plus one thread)."""
    opts = {"g": str(settings["g"])}
    if settings["crf"] is not None:
        opts["crf"] = str(settings["crf"])
    if settings["preset"] is not None:
        opts["preset"] = str(settings["preset"])
    if settings["codec"] == "libsvtav1":
        opts["svtav1-params"] = f"fast-decode={settings['fast_decode']}:lp=1"
    for k, v in settings["extra_options"].items():
        opts.setdefault(k, str(v))
    if settings["codec"] == "libx265":
        opts["x265-params"] = opts.get("x265-params", "") + ":pools=1:frame-threads=1:log-level=error"
    return opts


class VideoWriter:
    """One camera's frames of one episode -> ``path`` (.mp4). ``depth``: a ``DepthCoding`` for a depth camera
    (frames [H, W] float32 metres), None for RGB (frames [H, W, 3] uint8)."""

    def __init__(self, path: Path, fps: int, width: int, height: int, depth: DepthCoding | None = None):
        av = require_av()
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner to stderr unless told errors only
        self.path, self.depth = Path(path), depth
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.parent / f"{TMP_PREFIX}{self.path.name}"
        settings = DEPTH_VIDEO if depth is not None else RGB_VIDEO
        self.container = av.open(str(self.tmp), "w", format="mp4")
        self.stream = self.container.add_stream(settings["codec"], int(fps), options=codec_options(settings))
        self.stream.pix_fmt = settings["pix_fmt"]
        self.stream.width, self.stream.height = int(width), int(height)
        self.frames = 0

    def write(self, image: np.ndarray) -> None:
        import av

        if self.depth is None:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image, np.uint8), format="rgb24")
        else:
            codes = self.depth.quantize(image)
            frame = av.VideoFrame(codes.shape[1], codes.shape[0], DEPTH_VIDEO["pix_fmt"])
            plane = frame.planes[0]
            dst = np.frombuffer(plane, dtype=np.uint16).reshape(codes.shape[0], plane.line_size // 2)
            dst[:, :codes.shape[1]] = codes
        for packet in self.stream.encode(frame):
            self.container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and move the file into place."""
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        try:
            self.container.close()
        except Exception:  # noqa: BLE001 - the file is removed either way
            pass
        self.tmp.unlink(missing_ok=True)


def read_video(path: Path, from_s: float, to_s: float, depth: DepthCoding | None = None,
               fps: float | None = None) -> Iterator[np.ndarray]:
    """The frames of ``path`` whose timestamps lie in ``[from_s, to_s)`` (half a frame of tolerance): [H, W, 3]
    uint8, or with ``depth`` [H, W] float32 metres (codes 0 and 4095, no reading or out of range, as 0)."""
    av = require_av()
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        tol = 0.5 / float(fps or stream.average_rate or 30)
        if from_s > tol:
            container.seek(int(max(0.0, from_s - tol) / stream.time_base), stream=stream, backward=True)
        for frame in container.decode(stream):
            t = float(frame.pts * stream.time_base) if frame.pts is not None else float(frame.time)
            if t < from_s - tol:
                continue
            if t >= to_s - tol:
                break
            if depth is None:
                yield frame.to_ndarray(format="rgb24")
            else:
                codes = frame.to_ndarray(format=DEPTH_VIDEO["pix_fmt"])
                d = depth.dequantize(codes)
                d[(codes == 0) | (codes >= 4095)] = 0.0
                yield d
