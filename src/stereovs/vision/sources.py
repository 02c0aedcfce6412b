"""Stereo image sources: image folders, two videos, ROS 2 bags / MCAP files, live cameras.

One protocol, :class:`StereoSource`: iterating a source yields :class:`StereoFrame` objects in
order, each with its 0-based ``index`` in the source, a timestamp ``time_s`` and the two
decoded images (``uint8``/``uint16``, ``(H, W)`` grey or ``(H, W, 3)`` BGR). A frame that
cannot be used (a missing or corrupt file, a dropped message, a failed grab) is still yielded,
with ``left``/``right`` ``None`` where the image is missing and ``error`` saying why and naming
the file, topic or device; iteration never raises for one bad frame. Mistakes a user can make
when naming the source (missing path, no ``left/``, unequal counts, unknown topic, a video or
camera that does not open) raise :class:`~stereovs.errors.ConfigError` when the source is
opened. Sources are context managers.

Decoding is by well-kept libraries only: OpenCV (``cv2.imread``, ``cv2.VideoCapture``,
``cv2.imdecode``, ``cv2.cvtColor`` for colour and Bayer encodings) and the pure-Python
``rosbags`` reader (no ROS installation).

Timestamps: folders ``index / fps`` (``fps`` default 30); videos ``index / fps`` (``fps``
default: the container's frame rate); bags the left message's ``header.stamp``; live cameras
the monotonic clock at the grab, relative to the first grab.
"""

from __future__ import annotations

import re
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Protocol, runtime_checkable

import cv2
import numpy as np

from stereovs.errors import ConfigError, StereovsError

__all__ = [
    "IMAGE_SUFFIXES",
    "StereoFrame",
    "StereoSource",
    "FolderSource",
    "VideoSource",
    "CameraSource",
    "BagSource",
    "open_source",
    "image_from_ros",
]

#: Image file suffixes a folder source reads (lower case).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pnm", ".webp")


@dataclass(frozen=True)
class StereoFrame:
    """One stereo frame of a source (see the module doc)."""

    index: int
    time_s: float
    left: np.ndarray | None
    right: np.ndarray | None
    error: str | None = None

    @property
    def ok(self) -> bool:
        """Both images present and no error."""
        return self.error is None and self.left is not None and self.right is not None


@runtime_checkable
class StereoSource(Protocol):
    """What every source offers: ``name``, iteration over frames, ``close``, ``calibration``."""

    name: str

    def __iter__(self) -> Iterator[StereoFrame]: ...

    def close(self) -> None: ...

    def calibration(self):  # -> StereoCalibration | None
        ...

    def __enter__(self): ...

    def __exit__(self, *exc) -> None: ...


class _Base:
    """Context manager, ``max_frames`` and the default ``calibration`` (None)."""

    name: str = ""

    def __init__(self, max_frames: int | None):
        if max_frames is not None and (not float(max_frames).is_integer() or int(max_frames) < 1):
            raise ConfigError(f"{self.name}: max_frames must be a positive integer, got {max_frames!r}")
        self.max_frames = None if max_frames is None else int(max_frames)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass

    def calibration(self):
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    def _limited(self, frames: Iterator[StereoFrame]) -> Iterator[StereoFrame]:
        for f in frames:
            if self.max_frames is not None and f.index >= self.max_frames:
                return
            yield f


def _check_fps(where: str, fps) -> float | None:
    if fps is None:
        return None
    try:
        v = float(fps)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: fps must be a number > 0, got {fps!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise ConfigError(f"{where}: fps must be a finite number > 0, got {fps!r}")
    return v


def _to_bgr(img: np.ndarray) -> np.ndarray:
    """Drop an alpha channel (BGRA → BGR); other layouts unchanged."""
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    return img


def _pair_error(left, right, lname: str, rname: str) -> str | None:
    if left is not None and right is not None and left.shape[:2] != right.shape[:2]:
        return (f"{lname} is {left.shape[1]}×{left.shape[0]} but {rname} is "
                f"{right.shape[1]}×{right.shape[0]}: the two images must have the same size")
    return None


# --------------------------------------------------------------------------------------------
# image folders
# --------------------------------------------------------------------------------------------
def _natural_key(name: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _side_key(stem: str) -> str:
    """The pairing key of a file: its stem without the words ``left``/``right``."""
    return re.sub(r"(?i)left|right", "", stem)


class FolderSource(_Base):
    """``DIR/left/*`` and ``DIR/right/*`` image files, paired by sorted name.

    Pairing: when the two folders share file names (after removing the words ``left`` and
    ``right`` from the stems, so ``left_0003.png`` pairs with ``right_0003.png``), the frames
    are the union of the names in natural sort order (``2 < 10``) and a name present on one
    side only is a flagged frame (the other image missing). When no name is shared, images
    are paired by sorted position and unequal counts are a ConfigError. ``time_s = index / fps``.
    """

    def __init__(self, path, *, fps: float | None = None, max_frames: int | None = None):
        self.path = Path(path)
        self.name = str(self.path)
        super().__init__(max_frames)
        self.fps = _check_fps(self.name, fps) or 30.0
        if not self.path.is_dir():
            raise ConfigError(f"{self.path}: image folder not found")
        for side in ("left", "right"):
            if not (self.path / side).is_dir():
                raise ConfigError(f"{self.path}: no {side}/ folder (a folder source needs left/ and right/ image folders)")
        sides = []
        for side in ("left", "right"):
            d = self.path / side
            files = [f for f in d.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES]
            if not files:
                raise ConfigError(f"{d}: no image files (suffixes {', '.join(IMAGE_SUFFIXES)})")
            sides.append(sorted(files, key=lambda f: _natural_key(f.name)))
        lf, rf = sides
        kl = {}
        kr = {}
        for files, keys, side in ((lf, kl, "left"), (rf, kr, "right")):
            for f in files:
                k = _side_key(f.stem)
                if k in keys:
                    raise ConfigError(f"{self.path / side}: {keys[k].name} and {f.name} are the same frame (same name, two files)")
                keys[k] = f
        common = kl.keys() & kr.keys()
        if common and 2 * len(common) >= max(len(kl), len(kr)):
            names = sorted(kl.keys() | kr.keys(), key=_natural_key)
            self.pairs = [(kl.get(k), kr.get(k), k) for k in names]
            self.paired_by = "name"
        else:
            if len(lf) != len(rf):
                raise ConfigError(
                    f"{self.path}: left/ has {len(lf)} images and right/ has {len(rf)}, and their names do not "
                    f"match (e.g. {lf[0].name} vs {rf[0].name}), so they cannot be paired: give both the same names"
                )
            self.pairs = [(a, b, None) for a, b in zip(lf, rf)]
            self.paired_by = "position"
        self.left_count, self.right_count = len(lf), len(rf)

    def __len__(self) -> int:
        n = len(self.pairs)
        return n if self.max_frames is None else min(n, self.max_frames)

    def _read(self, f: Path | None, side: str, key) -> tuple[np.ndarray | None, str | None]:
        if f is None:
            return None, f"{self.path / side}: image {key!r} missing (dropped frame)"
        if not f.is_file():
            return None, f"{f}: file missing"
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None or img.size == 0:
            return None, f"{f}: cannot decode the image (corrupt or truncated file)"
        return _to_bgr(img), None

    def __iter__(self) -> Iterator[StereoFrame]:
        def frames():
            for i, (a, b, key) in enumerate(self.pairs):
                left, el = self._read(a, "left", key)
                right, er = self._read(b, "right", key)
                err = "; ".join(e for e in (el, er) if e) or _pair_error(left, right, str(a), str(b))
                yield StereoFrame(i, i / self.fps, left, right, err)

        return self._limited(frames())


# --------------------------------------------------------------------------------------------
# OpenCV VideoCapture: video files and live cameras
# --------------------------------------------------------------------------------------------
def _capture(spec, what: str, live: bool, fps: float | None) -> cv2.VideoCapture:
    if live:
        params = []
        for prop in ("CAP_PROP_OPEN_TIMEOUT_MSEC", "CAP_PROP_READ_TIMEOUT_MSEC"):
            if hasattr(cv2, prop):
                params += [getattr(cv2, prop), 5000]
        cap = cv2.VideoCapture(spec, cv2.CAP_ANY, params) if params else cv2.VideoCapture(spec)
    else:
        cap = cv2.VideoCapture(str(spec))
    if not cap.isOpened():
        cap.release()
        kind = "camera" if live else "video"
        raise ConfigError(f"{what}: cannot open the {kind} {spec!r} with OpenCV VideoCapture "
                          f"({'no such device or stream' if live else 'missing file or unsupported codec'})")
    if live and fps is not None:
        cap.set(cv2.CAP_PROP_FPS, float(fps))
    return cap


class _CapturePair(_Base):
    """Two ``cv2.VideoCapture``: both grabbed, then both retrieved (the least skew).

    ``live``: timestamps from the monotonic clock, a failed grab is a flagged frame, and the
    stream ends after ``max_failures`` consecutive failed frames. Otherwise (video files)
    ``time_s = index / fps`` and the stream ends when both videos end; one video ending first
    flags the remaining frames of the other.
    """

    live = False
    max_failures = 5

    def __init__(self, specs, labels, *, fps=None, max_frames=None):
        super().__init__(max_frames)
        self.specs = list(specs)
        self.labels = list(labels)
        self.caps: list[cv2.VideoCapture] = []
        try:
            for spec, label in zip(self.specs, self.labels):
                self.caps.append(_capture(spec, label, self.live, fps))
        except ConfigError:
            self.close()
            raise
        own = self.caps[0].get(cv2.CAP_PROP_FPS)
        self.fps = fps or (own if np.isfinite(own) and own > 0 else 30.0)

    def close(self) -> None:
        for c in self.caps:
            c.release()
        self.caps = []

    def _one(self, cap, label, grabbed) -> tuple[np.ndarray | None, str | None]:
        if not grabbed:
            return None, f"{label}: {'grab failed or timed out' if self.live else 'no frame (end of video)'}"
        ok, img = cap.retrieve()
        if not ok or img is None or img.size == 0:
            return None, f"{label}: cannot decode the frame"
        return _to_bgr(img), None

    def __iter__(self) -> Iterator[StereoFrame]:
        def frames():
            if not self.caps:
                raise ConfigError(f"{self.name}: source is closed")
            t0 = None
            fails = 0
            i = 0
            while True:
                grabbed = [c.grab() for c in self.caps]
                t = time.monotonic()
                if not self.live and not any(grabbed):
                    return
                imgs = [self._one(c, lab, g) for c, lab, g in zip(self.caps, self.labels, grabbed)]
                (left, el), (right, er) = imgs
                err = "; ".join(e for e in (el, er) if e) or _pair_error(left, right, self.labels[0], self.labels[1])
                if self.live:
                    t0 = t if t0 is None else t0
                    ts = t - t0
                    fails = fails + 1 if err else 0
                else:
                    ts = i / self.fps
                yield StereoFrame(i, ts, left, right, err)
                i += 1
                if self.live and fails >= self.max_failures:
                    return

        return self._limited(frames())


class VideoSource(_CapturePair):
    """Two video files (any container/codec the OpenCV FFmpeg backend reads)."""

    def __init__(self, left_video, right_video, *, fps=None, max_frames=None):
        self.name = f"{left_video} + {right_video}"
        self.fps = _check_fps(self.name, fps)
        for p in (left_video, right_video):
            if not Path(p).is_file():
                raise ConfigError(f"{p}: video file not found")
        super().__init__([left_video, right_video], [str(left_video), str(right_video)], fps=self.fps, max_frames=max_frames)
        n = [int(c.get(cv2.CAP_PROP_FRAME_COUNT)) for c in self.caps]
        if n[0] > 0 and n[1] > 0 and n[0] != n[1]:
            self.close()
            raise ConfigError(f"{left_video} has {n[0]} frames and {right_video} has {n[1]}: the two videos must have the same count")
        self.frame_count = n[0] if n[0] > 0 else None


def _camera_specs(cameras) -> list:
    if isinstance(cameras, str):
        parts = [p.strip() for p in cameras.split(",")]
    else:
        parts = list(cameras)
    if len(parts) != 2 or any(p == "" for p in parts):
        raise ConfigError(f"cameras: expected two devices (indices '0,1' or two URLs), got {cameras!r}")
    return [int(p) if isinstance(p, (int, np.integer)) or (isinstance(p, str) and p.isdigit()) else str(p) for p in parts]


class CameraSource(_CapturePair):
    """Two live cameras (device indices or stream URLs) through ``cv2.VideoCapture``.

    Opening and reading time out after 5 s where the backend supports it; a failed or timed-out
    grab is a flagged frame; ``max_failures`` consecutive failures end the stream. A video file
    given as a "device" is read through the same path (as in the tests).
    """

    live = True

    def __init__(self, cameras, *, fps=None, max_frames=None, max_failures: int = 5):
        specs = _camera_specs(cameras)
        self.name = f"cameras {specs[0]!r}, {specs[1]!r}"
        self.max_failures = int(max_failures)
        super().__init__(specs, [f"camera {s!r}" for s in specs], fps=_check_fps(self.name, fps), max_frames=max_frames)


# --------------------------------------------------------------------------------------------
# ROS 2 bags and MCAP files (rosbags)
# --------------------------------------------------------------------------------------------
_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2BGR, "bayer_bggr8": cv2.COLOR_BayerRG2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGR2BGR, "bayer_grbg8": cv2.COLOR_BayerGB2BGR,
}
_ENCODINGS = {  # encoding -> (dtype, channels)
    "mono8": (np.uint8, 1), "8uc1": (np.uint8, 1), "mono16": (np.uint16, 1), "16uc1": (np.uint16, 1),
    "bgr8": (np.uint8, 3), "rgb8": (np.uint8, 3), "8uc3": (np.uint8, 3), "bgra8": (np.uint8, 4), "rgba8": (np.uint8, 4),
    "8uc4": (np.uint8, 4), "bgr16": (np.uint16, 3), "rgb16": (np.uint16, 3), "16uc3": (np.uint16, 3),
    **{k: (np.uint8, 1) for k in _BAYER},
}


def image_from_ros(msg) -> np.ndarray:
    """Decode a ``sensor_msgs/Image`` (or ``CompressedImage``) message to a uint8/uint16 array
    ``(H, W)`` or BGR ``(H, W, 3)``; a StereovsError says what is wrong."""
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):
        buf = np.frombuffer(bytes(msg.data), np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if img is None:
            raise StereovsError(f"cannot decode the compressed image (format {msg.format!r})")
        return _to_bgr(img)
    enc = str(msg.encoding).lower()
    if enc not in _ENCODINGS:
        raise StereovsError(f"unsupported image encoding {msg.encoding!r} (supported: {', '.join(sorted(_ENCODINGS))})")
    dt, ch = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dt).itemsize * ch
    data = np.asarray(msg.data, np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or step < w * item or data.size < step * h:
        raise StereovsError(f"image {w}×{h} {msg.encoding} with step {step} does not fit its {data.size} bytes")
    rows = data[: step * h].reshape(h, step)[:, : w * item]
    img = np.ascontiguousarray(rows).view(np.dtype(dt).newbyteorder(">" if msg.is_bigendian else "<"))
    img = img.astype(dt, copy=False).reshape((h, w, ch) if ch > 1 else (h, w))
    if enc in _BAYER:
        return cv2.cvtColor(img, _BAYER[enc])
    if enc.startswith("rgb"):
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if ch == 4:
        return cv2.cvtColor(img, cv2.COLOR_RGBA2BGR if enc.startswith("rgba") else cv2.COLOR_BGRA2BGR)
    return img


def _stamp_s(msg) -> float:
    st = msg.header.stamp
    return float(st.sec) + 1e-9 * float(st.nanosec)


def _stamp_ns(msg) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


class BagSource(_Base):
    """Two image topics of a ROS 2 bag folder (``metadata.yaml``; sqlite3 or MCAP storage) or
    of an ``.mcap`` file, read with ``rosbags.highlevel.AnyReader``.

    Topics: ``left_topic`` / ``right_topic``, or by default the two ``sensor_msgs/Image`` (or
    ``CompressedImage``) topics if there are exactly two (the one whose name contains
    ``left`` is the left one, else the first in sorted order). Frames pair the left and right
    messages whose ``header.stamp`` differ by at most ``sync_tolerance_s`` (merge in stamp
    order); a message without a partner is a flagged frame (the other side dropped).
    ``time_s`` is the stamp in seconds (NaN for a message that cannot be deserialised; a bag
    that cannot be read further ends with one flagged frame). :meth:`calibration` reads the ``camera_info`` topics
    next to the image topics (``<namespace>/camera_info``) when both exist.
    """

    def __init__(self, path, *, left_topic=None, right_topic=None, max_frames=None, sync_tolerance_s: float = 0.002):
        self.path = Path(path)
        self.name = str(self.path)
        super().__init__(max_frames)
        self.sync_tolerance_ns = int(round(float(sync_tolerance_s) * 1e9))
        try:
            from rosbags.highlevel import AnyReader
        except ImportError:  # pragma: no cover - depends on the environment
            raise ConfigError(f"{self.path}: reading ROS 2 bags needs the rosbags package (pip install 'stereovs[ros]')") from None
        if not self.path.exists():
            raise ConfigError(f"{self.path}: bag not found")
        try:
            self._reader = AnyReader([self.path])
            self._reader.open()
        except Exception as exc:  # rosbags raises its own error types (AnyReaderError, ReaderError, KeyError, ...)
            raise ConfigError(f"{self.path}: cannot read as a ROS 2 bag or MCAP file ({exc})") from None
        topics = {c.topic: c for c in self._reader.connections}
        images = sorted(t for t, c in topics.items() if c.msgtype in _IMAGE_TYPES)
        self.topics = {t: c.msgtype for t, c in topics.items()}
        listing = ", ".join(f"{t} ({c.msgtype})" for t, c in sorted(topics.items())) or "no topics"
        if left_topic is None and right_topic is None:
            if len(images) != 2:
                self.close()
                raise ConfigError(f"{self.path}: {len(images)} image topics, cannot choose two: give --left-topic and "
                                  f"--right-topic (topics: {listing})")
            named = [t for t in images if "left" in t.lower()]
            left_topic = named[0] if len(named) == 1 else images[0]
            right_topic = images[1] if left_topic == images[0] else images[0]
        for side, t in (("left", left_topic), ("right", right_topic)):
            if t is None:
                self.close()
                raise ConfigError(f"{self.path}: give both topics (the {side} topic is missing); topics: {listing}")
            if t not in topics:
                self.close()
                raise ConfigError(f"{self.path}: topic {t!r} is not in the bag (topics: {listing})")
            if topics[t].msgtype not in _IMAGE_TYPES:
                self.close()
                raise ConfigError(f"{self.path}: topic {t!r} is {topics[t].msgtype}, not sensor_msgs/msg/Image")
        if left_topic == right_topic:
            self.close()
            raise ConfigError(f"{self.path}: left and right topics are the same ({left_topic!r})")
        self.left_topic, self.right_topic = left_topic, right_topic
        self.name = f"{self.path} [{left_topic}, {right_topic}]"
        self._calib = None
        self._calib_read = False

    def close(self) -> None:
        r = getattr(self, "_reader", None)
        if r is not None:
            r.close()
            self._reader = None

    def _messages(self, topics):
        if self._reader is None:
            raise ConfigError(f"{self.name}: source is closed")
        conns = [c for c in self._reader.connections if c.topic in topics]
        it = self._reader.messages(connections=conns)
        while True:
            try:
                conn, _t, raw = next(it)
            except StopIteration:
                return
            except Exception as exc:  # a damaged chunk or database: one flagged frame, then the end
                yield None, None, f"{self.path}: the bag cannot be read further ({type(exc).__name__}: {exc})"
                return
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # a corrupt message: flagged by the caller
                yield conn.topic, None, f"{self.path}: topic {conn.topic}: cannot deserialise a message ({exc})"
                continue
            yield conn.topic, msg, None

    def __iter__(self) -> Iterator[StereoFrame]:
        return self._limited(self._frames())

    def _frames(self) -> Iterator[StereoFrame]:
        queues = {self.left_topic: deque(), self.right_topic: deque()}
        index = 0

        def decode(topic, msg):
            try:
                return image_from_ros(msg), None
            except StereovsError as exc:
                return None, f"{self.path}: topic {topic} stamp {_stamp_s(msg):.6f}: {exc}"

        def emit(lm, rm):
            nonlocal index
            msg = lm if lm is not None else rm
            left, el = decode(self.left_topic, lm) if lm is not None else (None, None)
            right, er = decode(self.right_topic, rm) if rm is not None else (None, None)
            if lm is None:
                el = f"{self.path}: topic {self.left_topic}: no message at stamp {_stamp_s(rm):.6f} (dropped)"
            if rm is None:
                er = f"{self.path}: topic {self.right_topic}: no message at stamp {_stamp_s(lm):.6f} (dropped)"
            err = "; ".join(e for e in (el, er) if e) or _pair_error(left, right, self.left_topic, self.right_topic)
            f = StereoFrame(index, _stamp_s(msg), left, right, err)
            index += 1
            return f

        def drain(final=False):
            L, R = queues[self.left_topic], queues[self.right_topic]
            while L and R:
                dl, dr = _stamp_ns(L[0]), _stamp_ns(R[0])
                if abs(dl - dr) <= self.sync_tolerance_ns:
                    yield emit(L.popleft(), R.popleft())
                elif dl < dr:
                    yield emit(L.popleft(), None)
                else:
                    yield emit(None, R.popleft())
            if final:
                rest = sorted([(_stamp_ns(m), 0, m) for m in L] + [(_stamp_ns(m), 1, m) for m in R], key=lambda x: x[:2])
                for _, side, m in rest:
                    yield emit(m, None) if side == 0 else emit(None, m)

        for topic, msg, err in self._messages({self.left_topic, self.right_topic}):
            if msg is None:  # time unknown: NaN
                yield from drain(final=topic is None)
                yield StereoFrame(index, float("nan"), None, None, err)
                index += 1
                if topic is None:  # the bag cannot be read further
                    return
                continue
            queues[topic].append(msg)
            yield from drain()
        yield from drain(final=True)

    def calibration(self):
        """The :class:`StereoCalibration` from the ``camera_info`` topics beside the image topics
        (first message of each), or None when the bag has none."""
        if self._calib_read:
            return self._calib
        info = {}
        for side, t in (("left", self.left_topic), ("right", self.right_topic)):
            base = t.rsplit("/", 1)[0] if t.count("/") > 1 else ""
            cand = [f"{base}/camera_info"] + [k for k, v in self.topics.items() if v == _INFO_TYPE and k.startswith(base + "/")]
            info[side] = next((c for c in cand if self.topics.get(c) == _INFO_TYPE), None)
        if info["left"] and info["right"] and info["left"] != info["right"]:
            first = {}
            for topic, msg, err in self._messages({info["left"], info["right"]}):
                if msg is not None and topic not in first:
                    first[topic] = msg
                if len(first) == 2:
                    break
            if len(first) == 2:
                from stereovs.vision.calibration import calibration_from_camera_info

                self._calib = calibration_from_camera_info(
                    _info_dict(first[info["left"]]), _info_dict(first[info["right"]]),
                    source=f"{self.path} [{info['left']}, {info['right']}]")
        self._calib_read = True
        return self._calib


def _info_dict(msg) -> dict:
    return {
        "width": int(msg.width), "height": int(msg.height), "distortion_model": str(msg.distortion_model),
        "d": np.asarray(msg.d, float).tolist(), "k": np.asarray(msg.k, float).tolist(),
        "r": np.asarray(msg.r, float).tolist(), "p": np.asarray(msg.p, float).tolist(),
    }


# --------------------------------------------------------------------------------------------
# choosing a source
# --------------------------------------------------------------------------------------------
def open_source(path=None, *, left_video=None, right_video=None, left_topic=None, right_topic=None,
                cameras=None, fps=None, max_frames=None) -> StereoSource:
    """Open the source a user names (see the module doc):

    * ``cameras="0,1"`` (or two URLs, or a pair): :class:`CameraSource`;
    * ``left_video`` and ``right_video``: :class:`VideoSource`;
    * ``path`` a ROS 2 bag folder (``metadata.yaml``) or an ``.mcap``/``.db3`` file: :class:`BagSource`
      (``left_topic``/``right_topic``);
    * ``path`` a folder with ``left/`` and ``right/``: :class:`FolderSource`.

    Raises ConfigError naming the path and the reason when nothing usable is found.
    """
    if cameras is not None:
        if path is not None or left_video or right_video:
            raise ConfigError("cameras: give either cameras or a recorded source, not both")
        return CameraSource(cameras, fps=fps, max_frames=max_frames)
    if left_video is not None or right_video is not None:
        if left_video is None or right_video is None:
            raise ConfigError(f"videos: give both --left-video and --right-video (got left={left_video!r}, right={right_video!r})")
        return VideoSource(left_video, right_video, fps=fps, max_frames=max_frames)
    if path is None:
        raise ConfigError("source: give a folder, a bag, an .mcap file, two videos or two cameras")
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: source not found")
    if (p.is_dir() and (p / "metadata.yaml").is_file()) or (p.is_file() and p.suffix.lower() in (".mcap", ".db3")):
        return BagSource(p, left_topic=left_topic, right_topic=right_topic, max_frames=max_frames)
    if left_topic is not None or right_topic is not None:
        raise ConfigError(f"{p}: topics given but this is not a ROS 2 bag folder (metadata.yaml) or an .mcap file")
    if p.is_dir():
        return FolderSource(p, fps=fps, max_frames=max_frames)
    raise ConfigError(f"{p}: not a stereo source (expected a folder with left/ and right/, a ROS 2 bag folder with "
                      f"metadata.yaml, or an .mcap file; two videos need --left-video and --right-video)")
