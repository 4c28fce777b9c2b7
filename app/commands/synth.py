"""``easyrig synth -o VIDEO.mp4 [--truth TRUTH.json]``: a marker video with its ground truth.

By default the built-in reference rig (or ``--rig RIG.glb``) is rendered offscreen with OpenGL
(:class:`shaders.synth_render.GLMarkerRenderer`), animated by MakeHuman's expression units
(:func:`rigging.reference.expression_units`) blended over time, with each crease FP's dot painted
on smooth skin beside its crease (:func:`tracking.sites.marker_sites`; the truth's
``markers`` are the dots' centres, its ``fp_offsets`` the FPs' own); ``--renderer dots`` (or no OpenGL,
with a warning) draws the 2D fallback face of :class:`tracking.synth.DotFaceRenderer` on the
reference's FPs, animated by the same units.
"""
from __future__ import annotations

import argparse
import json
import logging

from app.cliutil import atomic_output, progress_bar
from rigging.errors import EasyrigError
from rigging.reference import expression_units, load_reference
from rigging.rig import fp_index
from tracking.synth import NUISANCES, DotFaceRenderer, SynthConfig, synthesize

log = logging.getLogger(__name__)

#: Mean number of MakeHuman expression units active at once: a few, as in speech and expressions
#: (all 34 at once would fold the face onto itself).
ACTIVE_UNITS = 3.0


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
    p.add_argument(
        "--renderer", choices=("gl", "dots"), default="gl",
        help="gl: the rig rendered offscreen (EGL or OSMesa, EASYRIG_GL); dots: a 2D face drawn without GL "
        "(default gl, falling back to dots without OpenGL)",
    )
    p.add_argument("--rig", help="rig to render with --renderer gl (.glb; default: the built-in reference rig)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def make_renderer(kind: str, size: tuple[int, int], *, seed: int, rig_path: str | None = None):
    """(render_frame, units (34, 30, 3) in its units) for ``easyrig synth``.

    ``kind`` "gl" falls back to "dots" with a warning when no offscreen OpenGL exists.
    """
    _, units = expression_units()
    reference_iod = load_reference().iod
    if kind == "gl":
        from shaders.contexts import GLUnavailableError

        try:
            from shaders.synth_render import GLMarkerRenderer

            rig = load_reference() if rig_path is None else _read_rig(rig_path)
            return GLMarkerRenderer(rig, size), units * (rig.iod / reference_iod)
        except GLUnavailableError as exc:
            log.warning("synth: no offscreen OpenGL (%s); drawing the 2D dot face instead", exc)
    return reference_dot_face(size, seed=seed), units


def reference_dot_face(size: tuple[int, int], *, seed: int) -> DotFaceRenderer:
    """The 2D dot face with the reference rig's FPs (moved so the outer eye corners' midpoint is the
    origin, the dot face's frame), turning about the reference's head centre."""
    reference = load_reference()
    fps = reference.fp_positions
    middle = 0.5 * (fps[fp_index("eye_outer_l")] + fps[fp_index("eye_outer_r")])
    render = DotFaceRenderer(fps - middle, size, seed=seed)
    render.pivot = reference.head_position - middle
    return render


def _read_rig(path: str):
    from rigging.rigfile import read_rig

    return read_rig(path)


def run(args: argparse.Namespace) -> int:
    try:
        config = SynthConfig(
            size=args.size, frames=args.frames, fps=args.fps, seed=args.seed, nuisances=args.nuisances,
            occlusions=args.occlusions, active_units=ACTIVE_UNITS,
        )
    except ValueError as exc:
        raise EasyrigError(f"{args.output}: {exc}") from None
    render_frame, units = make_renderer(args.renderer, config.size, seed=config.seed, rig_path=args.rig)
    update, close = progress_bar("synth", quiet=args.quiet)
    try:
        with atomic_output(args.output) as video_tmp:
            try:
                truth = synthesize(video_tmp, config, render_frame=render_frame, units=units, progress=update)
            except ValueError as exc:
                raise EasyrigError(f"{args.output}: {exc}") from None
            if args.truth:
                with atomic_output(args.truth) as truth_tmp:
                    truth_tmp.write_text(json.dumps(truth))
    finally:
        close()
        if hasattr(render_frame, "release"):
            render_frame.release()
    return 0
