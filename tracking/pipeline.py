"""Track a whole source into TRACK.json data (``easyrig track``).

TRACK.json (DESIGN.md): ``{"fps", "size": [w, h], "frames": [{"t", "markers": {FP name: [x, y] or
null when lost}, "fp_offsets": {FP name: [dx, dy, dz]}, "head": {"rotation": 3x3, "translation":
[x, y, z]}}, ...]}``, one entry per video frame. ``markers`` names the FPs that have a marker;
``fp_offsets`` all 30. A frame the source could not decode gets an entry with every marker null and
the previous frame's offsets and head, marked ``"skipped": true``. Frames before a neutral was found
have ``"status": "searching"`` and zero offsets.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rigging.rig import FP_NAMES
from tracking.sources import VideoSource
from tracking.tracker import FaceTracker, FrameResult


@dataclass
class TrackRun:
    """Per-frame results of :func:`track_source`, with the source's events and the time taken."""

    fps: float
    size: tuple[int, int]
    results: list[FrameResult | None] = field(default_factory=list)  # None: skipped frame
    events: list[str] = field(default_factory=list)
    seconds: float = 0.0


def track_source(
    source: VideoSource,
    tracker: FaceTracker,
    *,
    max_frames: int | None = None,
    progress: Callable[[str, float], None] | None = None,
    on_frame: Callable[[FrameResult], None] | None = None,
    interruptible: bool = False,
) -> TrackRun:
    """Run ``tracker`` over every frame of ``source``; gaps in frame indices become None entries.

    With ``interruptible``, Ctrl-C (KeyboardInterrupt) ends the run and returns what was tracked
    (live camera tracking ends that way).
    """
    run = TrackRun(source.fps, source.size)
    start = time.perf_counter()
    try:
        _track_frames(source, tracker, run, max_frames=max_frames, progress=progress, on_frame=on_frame)
    except KeyboardInterrupt:
        if not interruptible:
            raise
        run.events.append(f"{source.name}: interrupted after {len(run.results)} frames")
    run.seconds = time.perf_counter() - start
    run.events = list(source.events) + run.events
    return run


def _track_frames(source, tracker, run, *, max_frames, progress, on_frame) -> None:
    expected = 0
    total = source.frame_count
    shown = -1
    for frame in source:
        while expected < frame.index:
            run.results.append(None)
            expected += 1
        result = tracker.process(frame.image, frame.t)
        run.results.append(result)
        expected = frame.index + 1
        run.size = (frame.image.shape[1], frame.image.shape[0])
        if on_frame is not None:
            on_frame(result)
        if progress is not None and total and (percent := min(100, 100 * expected // total)) != shown:
            shown = percent  # a bar redrawn every frame would cost more than the tracking
            progress("tracking", percent / 100)
        if max_frames is not None and expected >= max_frames:
            break


def _xy(p: np.ndarray) -> list[float] | None:
    return None if not np.all(np.isfinite(p)) else [float(p[0]), float(p[1])]


def frame_json(result: FrameResult) -> dict:
    """One TRACK.json frame entry."""
    return {
        "t": float(result.t),
        "status": result.status,
        "markers": {FP_NAMES[i]: _xy(result.markers[i]) for i in np.flatnonzero(result.marked)},
        "fp_offsets": {n: [float(v) for v in d] for n, d in zip(FP_NAMES, result.fp_offsets)},
        "head": {"rotation": result.head_rotation.tolist(), "translation": [float(v) for v in result.head_translation]},
    }


def track_json(run: TrackRun) -> dict:
    """The TRACK.json content of a run."""
    frames = []
    last: dict | None = None
    for i, result in enumerate(run.results):
        if result is None:
            entry = {
                "t": i / run.fps,
                "status": "skipped",
                "skipped": True,
                "markers": {k: None for k in (last or {}).get("markers", {})},
                "fp_offsets": (last or {}).get("fp_offsets", {n: [0.0, 0.0, 0.0] for n in FP_NAMES}),
                "head": (last or {}).get("head", {"rotation": np.eye(3).tolist(), "translation": [0.0, 0.0, 0.0]}),
            }
        else:
            entry = frame_json(result)
            last = entry
        frames.append(entry)
    fps = run.fps if math.isfinite(run.fps) else 30.0
    return {"fps": fps, "size": list(run.size), "frames": frames, "warnings": run.events}
