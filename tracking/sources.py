"""Video sources behind one interface: a webcam, a video file, a folder of images, or arrays.

Every source yields :class:`Frame` objects (index, timestamp in seconds, BGR image) and never
crashes on a bad frame: a corrupt frame is skipped, a file that ends early is reported, a camera
that disconnects is reopened until ``reconnect_timeout_s`` passes. What happened is kept in
``source.events`` (one line each) and logged as a warning.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np

from rigging.errors import EasyrigError

log = logging.getLogger(__name__)

#: Image suffixes a folder source reads, in the order OpenCV decodes them best.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")

#: A file source gives up after this many undecodable frames in a row: past it the rest of the
#: file is taken as lost (a truncated download), not as a few bad frames.
MAX_CONSECUTIVE_BAD_FRAMES = 30

#: Frame rate assumed where the container gives none (folders, arrays, broken headers).
DEFAULT_FPS = 30.0


class VideoSourceError(EasyrigError):
    """A video, folder or camera that cannot be opened or read at all."""


@dataclass(frozen=True)
class Frame:
    """One decoded frame.

    Attributes
    ----------
    index : int
        Position in the source (0-based); skipped frames leave gaps.
    t : float
        Timestamp in seconds: ``index / fps`` for files and folders, time since opening for cameras.
    image : (h, w, 3) uint8
        BGR pixels; (h, w) grey from a source opened for grey frames (``FileSource(gray=True)``).
    """

    index: int
    t: float
    image: np.ndarray


class VideoSource:
    """Base class: iterate for frames; ``read()`` gives the next one or None at the end."""

    name: str = "source"
    fps: float = DEFAULT_FPS
    size: tuple[int, int] = (0, 0)
    #: Frames the source announces (None when unknown, e.g. a camera).
    frame_count: int | None = None

    def __init__(self) -> None:
        self.events: list[str] = []

    def read(self) -> Frame | None:
        raise NotImplementedError

    def close(self) -> None:
        """Release the device or file; safe to call twice."""

    def _report(self, message: str) -> None:
        self.events.append(message)
        log.warning("%s", message)

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame

    def __enter__(self) -> "VideoSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _as_bgr(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


class FileSource(VideoSource):
    """A video file OpenCV (FFmpeg) can decode.

    Raises :class:`VideoSourceError` for a missing file, one that is not a video, or one with no
    decodable frame. Corrupt frames later on are skipped and reported.
    """

    def __init__(self, path: str | Path, *, decode_threads: int | None = None, gray: bool = False) -> None:
        super().__init__()
        self.path = Path(path)
        self.name = str(self.path)
        if not self.path.exists():
            raise VideoSourceError(f"{self.path}: video file not found; check the path")
        if self.path.is_dir():
            raise VideoSourceError(f"{self.path}: is a folder; pass a video file, or the folder as an image sequence")
        params = [] if decode_threads is None else [cv2.CAP_PROP_N_THREADS, int(decode_threads)]
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG, params)
        if not self._cap.isOpened():
            raise VideoSourceError(
                f"{self.path}: not a video OpenCV can decode; re-encode it (ffmpeg -i IN -c:v libx264 OUT.mp4)"
            )
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and 1.0 <= fps <= 1000.0 else DEFAULT_FPS
        count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.frame_count = count if count > 0 else None
        self.size = (int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self._index = 0
        self._decoded = 0
        self._luma: np.ndarray | None = None
        self._raw = False
        self._first: Frame | None = self._read_next()
        if self._first is None:
            self.close()
            raise VideoSourceError(
                f"{self.path}: no frame could be decoded (corrupt or empty video); re-record or re-encode it"
            )
        self.size = (self._first.image.shape[1], self._first.image.shape[0])
        if gray:
            self._use_luma(params)

    def _read_next(self) -> Frame | None:
        bad = 0
        while True:
            ok, image = _read_quietly(self._cap) if self._raw else self._cap.read()
            index = self._index
            self._index += 1
            if ok and image is not None and image.size:
                if bad:
                    self._report(f"{self.path}: skipped {bad} undecodable frame(s) before frame {index}")
                self._decoded += 1
                if self._luma is not None:
                    if image.ndim != 2:
                        image = cv2.cvtColor(_as_bgr(image), cv2.COLOR_BGR2GRAY)
                    elif self._luma is not _IDENTITY_LUT:  # full-range luma needs no table
                        image = self._map_luma(image)
                    return Frame(index, index / self.fps, image)
                return Frame(index, index / self.fps, _as_bgr(image))
            bad += 1
            more = self.frame_count is not None and self._index < self.frame_count
            if not more or bad >= MAX_CONSECUTIVE_BAD_FRAMES:
                if self.frame_count is not None and self._decoded and self._decoded < self.frame_count:
                    self._report(
                        f"{self.path}: video ended after {self._decoded} of {self.frame_count} announced frames "
                        "(truncated or corrupt); the rest is ignored"
                    )
                return None

    def read(self) -> Frame | None:
        if self._first is not None:
            frame, self._first = self._first, None
            return frame
        if self._cap is None:
            return None
        return self._read_next()

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def _use_luma(self, params: list[int]) -> None:
        """Switch to grey frames (``gray=True``). A planar YUV video decodes straight to its luma
        plane (no colour conversion: a third of the decoding time at 640 x 480), mapped to the
        0-255 grey of ``cv2.COLOR_BGR2GRAY`` (limited-range luma stretched); the first frame,
        decoded both ways, checks the plane and picks the range. Any other video, or a plane that
        does not match, keeps decoding to BGR and converts each frame."""
        first = self._first
        gray = cv2.cvtColor(first.image, cv2.COLOR_BGR2GRAY)
        self._first = Frame(first.index, first.t, gray)
        self._luma = _IDENTITY_LUT  # from here on every frame is grey
        fourcc = (int(self._cap.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT)) & 0xFFFFFFFF).to_bytes(4, "little")
        if fourcc not in PLANAR_YUV_FOURCCS or first.index != 0:
            return
        raw = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG, params)
        ok = raw.isOpened() and raw.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        plane = _read_quietly(raw)[1] if ok else None
        if plane is None or plane.shape != gray.shape or plane.dtype != np.uint8:
            raw.release()
            return
        best = min((float(np.abs(cv2.LUT(plane, lut).astype(np.int16) - gray).mean()), i) for i, lut in enumerate(_LUMA_LUTS))
        if best[0] > MAX_LUMA_MISMATCH:
            raw.release()
            return
        # decode the rest from the raw capture, one frame in like the BGR one
        self._cap.release()
        self._cap = raw
        self._raw = True
        self._luma = _LUMA_LUTS[best[1]]
        self._map_luma = _luma_mapper(self._luma)


def _luma_mapper(lut: np.ndarray):
    """A function mapping a luma plane through ``lut``: the limited-range stretch as one saturating
    multiply-add (``cv2.addWeighted``, twice as fast as ``cv2.LUT`` at 640 x 480) where it gives the
    table's every value exactly, else the table."""
    ramp = np.arange(256, dtype=np.uint8)[None]
    alpha, beta = 255.0 / 219.0, -16.0 * 255.0 / 219.0
    if np.array_equal(cv2.addWeighted(ramp, alpha, ramp, 0.0, beta)[0], lut):
        return lambda image: cv2.addWeighted(image, alpha, image, 0.0, beta)
    return lambda image: cv2.LUT(image, lut)


def _read_quietly(cap: cv2.VideoCapture) -> tuple[bool, np.ndarray | None]:
    """``cap.read()`` without OpenCV's warning that it hands out a YUV frame's first plane (meant)."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        return cap.read()
    finally:
        cv2.utils.logging.setLogLevel(level)


#: Pixel formats (FFmpeg's codec tags) whose first plane OpenCV hands out as the luma image when
#: asked for no colour conversion: I420 (yuv420p), yuvj420p, 4:2:2 and 4:4:4 planar, grey.
PLANAR_YUV_FOURCCS = frozenset({b"I420", b"IYUV", b"J420", b"Y42B", b"J422", b"444P", b"J444", b"Y800", b"GREY"})

#: Largest mean difference, grey levels, between the mapped luma plane and the BGR decode's grey
#: on the first frame (they differ by rounding and the chroma's share of grey: about 1.5).
MAX_LUMA_MISMATCH = 3.0

_IDENTITY_LUT = np.arange(256, dtype=np.uint8)
# full-range luma as it is; limited range (16-235) stretched to 0-255
_LUMA_LUTS = (
    _IDENTITY_LUT,
    np.clip(np.round((np.arange(256) - 16.0) * 255.0 / 219.0), 0, 255).astype(np.uint8),
)


class ImageFolderSource(VideoSource):
    """The images of a folder (``IMAGE_SUFFIXES``), in name order, at ``fps`` frames per second.

    Unreadable images and images of another size than the first are skipped and reported.
    """

    def __init__(self, folder: str | Path, *, fps: float = DEFAULT_FPS) -> None:
        super().__init__()
        self.folder = Path(folder)
        self.name = str(self.folder)
        if not self.folder.is_dir():
            raise VideoSourceError(f"{self.folder}: image folder not found; check the path")
        self._files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise VideoSourceError(
                f"{self.folder}: holds no images ({', '.join(IMAGE_SUFFIXES)}); point it at a folder of frames"
            )
        self.fps = float(fps)
        self.frame_count = len(self._files)
        self._index = 0
        self._first = self._read_next()
        if self._first is None:
            raise VideoSourceError(f"{self.folder}: none of its {len(self._files)} images can be decoded")
        self.size = (self._first.image.shape[1], self._first.image.shape[0])

    def _read_next(self) -> Frame | None:
        while self._index < len(self._files):
            index = self._index
            self._index += 1
            path = self._files[index]
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                self._report(f"{path}: cannot be decoded; frame {index} skipped")
                continue
            if self.size != (0, 0) and (image.shape[1], image.shape[0]) != self.size:
                self._report(f"{path}: is {image.shape[1]}x{image.shape[0]}, not {self.size[0]}x{self.size[1]}; skipped")
                continue
            return Frame(index, index / self.fps, image)
        return None

    def read(self) -> Frame | None:
        if self._first is not None:
            frame, self._first = self._first, None
            return frame
        return self._read_next()


class ArraySource(VideoSource):
    """Frames from an iterable of (h, w, 3) uint8 arrays (tests, or frames the app already holds)."""

    def __init__(self, images: Iterable[np.ndarray], *, fps: float = DEFAULT_FPS, name: str = "arrays") -> None:
        super().__init__()
        self.name = name
        self.fps = float(fps)
        self._it = iter(images)
        self._index = 0

    def read(self) -> Frame | None:
        for image in self._it:
            index = self._index
            self._index += 1
            image = np.asarray(image)
            if image.dtype != np.uint8 or image.ndim not in (2, 3):
                self._report(f"{self.name}: frame {index} is {image.dtype} {image.shape}, not uint8 (h, w[, 3]); skipped")
                continue
            image = _as_bgr(image)
            self.size = (image.shape[1], image.shape[0])
            return Frame(index, index / self.fps, image)
        return None


class CameraSource(VideoSource):
    """A webcam by index; reconnects after a disconnect for up to ``reconnect_timeout_s`` seconds.

    ``read()`` returns None only once the camera stayed away past the timeout, or after
    :meth:`stop`. Timestamps are seconds since the camera was opened (monotonic clock).
    """

    def __init__(
        self,
        index: int,
        *,
        size: tuple[int, int] | None = None,
        reconnect_timeout_s: float = 10.0,
        retry_interval_s: float = 0.5,
    ) -> None:
        super().__init__()
        self.index = int(index)
        self.name = f"camera {self.index}"
        self._want_size = size
        self.reconnect_timeout_s = float(reconnect_timeout_s)
        self.retry_interval_s = float(retry_interval_s)
        self._stopped = False
        self._cap = self._open()
        if self._cap is None:
            raise VideoSourceError(
                f"camera {self.index}: cannot be opened; `easyrig track --list-cameras` lists the cameras that open"
            )
        self._t0 = time.monotonic()
        self._frames = 0

    def _open(self) -> cv2.VideoCapture | None:
        cap = cv2.VideoCapture(self.index)
        if not cap.isOpened():
            cap.release()
            return None
        if self._want_size is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self._want_size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self._want_size[1])
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and fps >= 1.0 else DEFAULT_FPS
        self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        return cap

    def stop(self) -> None:
        """End the stream: the next ``read()`` returns None (call it from another thread)."""
        self._stopped = True

    def read(self) -> Frame | None:
        lost_since: float | None = None
        while not self._stopped:
            if self._cap is not None:
                ok, image = self._cap.read()
                if ok and image is not None and image.size:
                    if lost_since is not None:
                        self._report(f"{self.name}: reconnected after {time.monotonic() - lost_since:.1f} s")
                    index = self._frames
                    self._frames += 1
                    return Frame(index, time.monotonic() - self._t0, _as_bgr(image))
                self._cap.release()
                self._cap = None
                if lost_since is None:
                    lost_since = time.monotonic()
                    self._report(f"{self.name}: disconnected; trying to reopen for {self.reconnect_timeout_s:.0f} s")
            if lost_since is None:
                lost_since = time.monotonic()
            if time.monotonic() - lost_since > self.reconnect_timeout_s:
                self._report(f"{self.name}: gone for {self.reconnect_timeout_s:.0f} s; stopping")
                return None
            time.sleep(self.retry_interval_s)
            self._cap = self._open()
        return None

    def close(self) -> None:
        self._stopped = True
        if self._cap is not None:
            self._cap.release()
            self._cap = None


@dataclass(frozen=True)
class CameraInfo:
    """A camera that opened and gave a frame: its index and frame size (w, h)."""

    index: int
    size: tuple[int, int]


def list_cameras(*, max_index: int = 8) -> list[CameraInfo]:
    """The cameras among indices ``0 .. max_index - 1`` that open and deliver a frame."""
    found = []
    for index in range(max_index):
        cap = cv2.VideoCapture(index)
        try:
            if cap.isOpened():
                ok, image = cap.read()
                if ok and image is not None:
                    found.append(CameraInfo(index, (image.shape[1], image.shape[0])))
        finally:
            cap.release()
    return found


def open_source(spec: str | Path | int, *, fps: float | None = None, gray: bool = False) -> VideoSource:
    """A camera for an int, an image folder for a directory, a video file otherwise.

    ``fps`` sets the rate of an image folder (ignored for files and cameras, which know theirs).
    ``gray``: a video file gives (h, w) grey frames, decoded faster (:class:`FileSource`).
    """
    if isinstance(spec, int):
        return CameraSource(spec)
    path = Path(spec)
    if path.is_dir():
        return ImageFolderSource(path, fps=fps or DEFAULT_FPS)
    return FileSource(path, gray=gray)
