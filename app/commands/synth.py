"""``easyrig synth -o VIDEO.mp4 [--truth TRUTH.json]``: a marker video with its ground truth."""
from __future__ import annotations

import argparse
import json

from app.cliutil import atomic_output, progress_bar
from rigging.errors import EasyrigError
from tracking.synth import NUISANCES, SynthConfig, synthesize


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, like 640x480; got {text!r}") from None
    return w, h


def _nuisances(text: str) -> frozenset[str]:
    if text.strip().lower() in ("", "none"):
        return frozenset()
    if text.strip().lower() == "all":
        return frozenset(NUISANCES)
    names = frozenset(n.strip() for n in text.split(","))
    bad = sorted(names - set(NUISANCES))
    if bad:
        raise argparse.ArgumentTypeError(f"unknown nuisance(s) {', '.join(bad)}; choose from {', '.join(NUISANCES)}, all or none")
    return names


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth",
        help="render a synthetic marker video with exact ground truth",
        description="Render a face with painted marker dots, animated by expression units and head motion, "
        "with optional nuisances; TRUTH.json holds each marker's 2D position and visibility and each FP's "
        "3D displacement per frame.",
    )
    p.add_argument("-o", "--output", required=True, help="video to write (.mp4: MPEG-4, .avi: MJPEG, .mkv: lossless FFV1)")
    p.add_argument("--truth", help="ground-truth JSON to write")
    p.add_argument("--size", type=_size, default=(640, 480), help="frame size WIDTHxHEIGHT (default 640x480)")
    p.add_argument("--frames", type=int, default=150, help="number of frames (default 150)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    p.add_argument("--seed", type=int, default=0, help="random seed of animation, occluders and noise (default 0)")
    p.add_argument(
        "--nuisances", type=_nuisances, default=frozenset(NUISANCES),
        help=f"comma-separated subset of {','.join(NUISANCES)}, or all, or none (default all)",
    )
    p.add_argument("--occlusions", type=int, default=3, help="occluders passing over the face (default 3)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        config = SynthConfig(
            size=args.size, frames=args.frames, fps=args.fps, seed=args.seed, nuisances=args.nuisances,
            occlusions=args.occlusions,
        )
    except ValueError as exc:
        raise EasyrigError(f"{args.output}: {exc}") from None
    update, close = progress_bar("synth", quiet=args.quiet)
    try:
        with atomic_output(args.output) as video_tmp:
            try:
                truth = synthesize(video_tmp, config, progress=update)
            except ValueError as exc:
                raise EasyrigError(f"{args.output}: {exc}") from None
            if args.truth:
                with atomic_output(args.truth) as truth_tmp:
                    truth_tmp.write_text(json.dumps(truth))
    finally:
        close()
    return 0
