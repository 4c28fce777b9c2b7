"""``easyrig track VIDEO -o TRACK.json [--rig RIG.glb]``: markers per frame and FP offsets.

Without ``--rig`` the target is the built-in reference rig (:func:`rigging.reference.load_reference`;
offsets in metres on it, which ``easyrig render`` plays back on the reference). ``--camera N`` tracks a webcam live until interrupted (Ctrl-C), then writes TRACK.json.
"""
from __future__ import annotations

import argparse
import logging
import math

from app.cliutil import progress_bar, write_json_atomic
from rigging.errors import EasyrigError
from rigging.reference import load_reference
from rigging.rigfile import read_rig
from tracking.filters import OneEuroParams
from tracking.headpose import CAMERA_DISTANCE_IOD
from tracking.markers import load_assignment
from tracking.pipeline import track_json, track_source
from tracking.sources import CameraSource, list_cameras, open_source
from tracking.tracker import FaceTracker, TrackerConfig

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "track",
        help="track face markers in a video and retarget them to FP offsets",
        description="Track marker dots (pyramidal Lucas-Kanade), remove head motion, and write per-frame "
        "marker positions, FP offsets in the rig's units, and head motion to TRACK.json.",
    )
    p.add_argument("video", nargs="?", help="video file or folder of images")
    p.add_argument("-o", "--output", help="TRACK.json to write")
    p.add_argument("--rig", help="target rig (.glb); default: the built-in reference rig (offsets in metres)")
    p.add_argument("--camera", type=int, metavar="N", help="track webcam N live until interrupted")
    p.add_argument("--list-cameras", action="store_true", help="list the cameras that open, then exit")
    p.add_argument("--assignment", help='JSON {"markers": {FP name: [x, y] on the first frame}} overriding automatic assignment')
    p.add_argument("--fps", type=float, help="frame rate of an image folder (default 30)")
    p.add_argument(
        "--smoothing", type=float, nargs=2, metavar=("MIN_CUTOFF", "BETA"), default=None,
        help="One Euro filter: cutoff at rest in Hz and its gain per IOD/s (default 1.0 50)",
    )
    p.add_argument("--no-smoothing", action="store_true", help="raw, unfiltered offsets and head motion")
    p.add_argument(
        "--camera-distance", type=float, default=CAMERA_DISTANCE_IOD, metavar="IODS",
        help=f"camera distance in IODs for perspective (default {CAMERA_DISTANCE_IOD:g}); 0 for orthographic",
    )
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def load_target(path: str | None):
    """The rig to drive: a .glb read by :func:`rigging.rigfile.read_rig`, or the reference rig."""
    return load_reference() if path is None else read_rig(path)


def run(args: argparse.Namespace) -> int:
    if args.list_cameras:
        cams = list_cameras()
        for cam in cams:
            print(f"camera {cam.index}: {cam.size[0]}x{cam.size[1]}")
        if not cams:
            print("no camera opens")
        return 0
    if args.output is None:
        raise EasyrigError("track: no output; give -o TRACK.json")
    if (args.video is None) == (args.camera is None):
        raise EasyrigError("track: give either a VIDEO (file or image folder) or --camera N")
    defaults = TrackerConfig()
    smoothing = None if args.no_smoothing else (OneEuroParams(*args.smoothing) if args.smoothing else defaults.smoothing)
    config = TrackerConfig(
        smoothing=smoothing,
        assignment=load_assignment(args.assignment) if args.assignment else None,
        camera_distance_iod=math.inf if args.camera_distance <= 0 else args.camera_distance,
    )
    tracker = FaceTracker(load_target(args.rig), config=config)
    source = CameraSource(args.camera) if args.camera is not None else open_source(args.video, fps=args.fps, gray=config.color is None)
    update, close = progress_bar("track", quiet=args.quiet or args.camera is not None)
    try:
        run_ = track_source(
            source, tracker, max_frames=args.max_frames, progress=update, interruptible=args.camera is not None
        )
    finally:
        close()
        source.close()
    if not run_.results:
        raise EasyrigError(f"{source.name}: no frame could be read; check the video or camera")
    if not any(r is not None and r.status != "searching" for r in run_.results):
        log.warning("%s: no neutral face with at least 4 markers was found in any frame", source.name)
    write_json_atomic(args.output, track_json(run_))
    return 0
