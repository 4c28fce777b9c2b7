"""``easyrig render RIG.glb --track TRACK.json -o OUT.mp4``: offscreen GPU rendering of an animation.

Each TRACK.json frame (DESIGN.md) poses the rig: ``fp_offsets`` move the FPs (rig units) and
``head`` ({"rotation": 3x3, "translation": [x, y, z]}) moves the whole head, rotating about the
rig's ``head_position`` and then translating (rig units). The frames are drawn with the GPU
renderer on an offscreen context (``--gl`` or ``EASYRIG_GL``: egl or osmesa) and written as an
MP4 (OpenCV, mp4v) and/or as numbered PNGs.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from rigging.errors import EasyrigError

#: Frame rate when neither --fps nor TRACK.json says.
DEFAULT_FPS = 30.0

#: Image size (width, height) when neither --size nor TRACK.json says: 720p.
DEFAULT_SIZE = (1280, 720)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render a rig animated by a track to video, offscreen (EGL or OSMesa)",
                       description="Pose the rig by each TRACK.json frame and render it on the GPU offscreen.")
    p.add_argument("rig", metavar="RIG.glb")
    p.add_argument("--track", required=True, metavar="TRACK.json", help="frames of FP offsets and head poses")
    p.add_argument("-o", "--output", metavar="OUT.mp4", help="video to write (MP4, mp4v codec)")
    p.add_argument("--frames", metavar="DIR", help="also (or instead) write frame_00000.png, ... into DIR")
    p.add_argument("--size", metavar="WxH", help="image size in pixels (default: the track's, else 1280x720)")
    p.add_argument("--fps", type=float, help="frames per second of the video (default: the track's, else 30)")
    p.add_argument("--yaw", type=float, default=0.0, help="camera yaw in degrees about +Y (default 0: frontal)")
    p.add_argument("--pitch", type=float, default=0.0, help="camera pitch in degrees (default 0)")
    p.add_argument("--zoom", type=float, default=1.0, help="camera zoom factor (> 1 closer; default 1 frames the rig)")
    p.add_argument("--overlay", action="append", default=[], choices=("wireframe", "points", "labels"),
                   help="draw an overlay over the skin (repeatable)")
    p.add_argument("--heatmap", metavar="FP", help="show the weights of this FP instead of the skin")
    p.add_argument("--no-head", action="store_true", help="ignore the head motion of the track")
    p.add_argument("--msaa", type=int, default=4, help="multisampling samples (0 = off; default 4)")
    p.add_argument("--gl", choices=("egl", "osmesa"), help="offscreen OpenGL platform (default: EASYRIG_GL, else EGL then OSMesa)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def parse_size(text: str) -> tuple[int, int]:
    """``'WxH'`` -> (W, H); EasyrigError otherwise."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise EasyrigError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 1280x720") from None
    if not (0 < width <= 8192 and 0 < height <= 8192):
        raise EasyrigError(f"--size {text!r}: width and height must lie in 1..8192")
    return width, height


def head_transform(head: Any, pivot: np.ndarray, where: str) -> np.ndarray:
    """(4, 4) float64 head motion: rotate about ``pivot`` ((3,) float64), then translate."""
    if head is None:
        return np.eye(4)
    if not isinstance(head, dict):
        raise EasyrigError(f"{where}: 'head' must be an object with 'rotation' (3x3) and 'translation' (3)")
    try:
        rotation = np.asarray(head.get("rotation", np.eye(3)), dtype=np.float64)
        translation = np.asarray(head.get("translation", np.zeros(3)), dtype=np.float64)
    except (TypeError, ValueError):
        raise EasyrigError(f"{where}: 'head' rotation and translation must be numbers") from None
    if rotation.shape != (3, 3) or translation.shape != (3,) or not (np.isfinite(rotation).all() and np.isfinite(translation).all()):
        raise EasyrigError(
            f"{where}: 'head' needs rotation 3x3 and translation [x, y, z], finite; got shapes {rotation.shape} and {translation.shape}"
        )
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = pivot - rotation @ pivot + translation
    return m


def track_transforms(track: Any, rig, source: str, *, use_head: bool = True) -> list[np.ndarray]:
    """(31, 4, 4) float64 joint transforms of every frame of a TRACK.json document."""
    from rigging.rig import fp_offsets_to_transforms

    if not isinstance(track, dict) or not isinstance(track.get("frames"), list):
        raise EasyrigError(f"{source}: a track must be a JSON object with a 'frames' list (see easyrig track)")
    if not track["frames"]:
        raise EasyrigError(f"{source}: the track has no frames; nothing to render")
    transforms = []
    for k, frame in enumerate(track["frames"]):
        where = f"{source}: frame {k}"
        if not isinstance(frame, dict):
            raise EasyrigError(f"{where} must be an object")
        offsets = frame.get("fp_offsets") or {}
        if not isinstance(offsets, dict):
            raise EasyrigError(f"{where}: 'fp_offsets' must map FP names to [dx, dy, dz]")
        head = head_transform(frame.get("head"), rig.head_position, where) if use_head else None
        try:
            transforms.append(fp_offsets_to_transforms(offsets, head=head))
        except (ValueError, TypeError) as exc:
            raise EasyrigError(f"{where}: {exc}") from None
    return transforms


def render_frames(
    rig, transforms: list[np.ndarray], size: tuple[int, int], *, yaw: float = 0.0, pitch: float = 0.0,
    zoom: float = 1.0, options=None, samples: int = 4, platform: str | None = None,
    progress: Callable[[str, float], None] | None = None,
):
    """Yield one (h, w, 3) uint8 RGB image per transform set, on an offscreen context."""
    from shaders.camera import OrbitCamera
    from shaders.contexts import default_context
    from shaders.renderer import OffscreenTarget, RigRenderer

    ctx = default_context(platform)
    renderer = RigRenderer(ctx)
    target = OffscreenTarget(ctx, size, samples=samples)
    try:
        renderer.upload(rig)
        camera = OrbitCamera.framing(rig.vertices, aspect=size[0] / size[1], yaw=yaw, pitch=pitch)
        camera.zoom(1.0 / zoom)
        for k, t in enumerate(transforms):
            renderer.set_transforms(t)
            renderer.draw(target.framebuffer, camera, options=options)
            yield target.read_color()
            if progress is not None:
                progress(f"frame {k + 1}/{len(transforms)}", (k + 1) / len(transforms))
    finally:
        target.release()
        renderer.release()


def run(args: argparse.Namespace) -> int:
    import cv2

    from app.cliutil import progress_bar, read_json
    from rigging.rig import FP_NAMES
    from rigging.rigfile import read_rig
    from shaders.renderer import DrawOptions

    if not args.output and not args.frames:
        raise EasyrigError("render: nothing to write; give -o OUT.mp4 and/or --frames DIR")
    if args.output and Path(args.output).suffix.lower() != ".mp4":
        raise EasyrigError(f"{args.output}: the video must be an .mp4 file")
    if args.zoom <= 0 or args.msaa < 0:
        raise EasyrigError("render: --zoom must be positive and --msaa zero or more")
    if args.heatmap and args.heatmap not in FP_NAMES:
        raise EasyrigError(f"--heatmap {args.heatmap!r}: unknown FP; valid names are: {', '.join(FP_NAMES)}")
    track = read_json(args.track, "track")
    rig = read_rig(args.rig)
    transforms = track_transforms(track, rig, args.track, use_head=not args.no_head)
    fps = args.fps or float(track.get("fps") or DEFAULT_FPS)
    if not fps > 0:
        raise EasyrigError(f"render: the frame rate must be positive; got {fps}")
    if args.size:
        size = parse_size(args.size)
    elif isinstance(track.get("size"), list) and len(track["size"]) == 2:
        size = parse_size(f"{int(track['size'][0])}x{int(track['size'][1])}")
    else:
        size = DEFAULT_SIZE
    options = DrawOptions(
        surface="heatmap" if args.heatmap else "skin", heatmap_fp=args.heatmap or "nose_tip",
        wireframe="wireframe" in args.overlay, fp_points="points" in args.overlay, fp_labels="labels" in args.overlay,
    )
    update, close = progress_bar("render", quiet=args.quiet)
    frames = render_frames(rig, transforms, size, yaw=args.yaw, pitch=args.pitch, zoom=args.zoom, options=options,
                           samples=args.msaa, platform=args.gl, progress=update)
    try:
        with _video_writer(args.output, fps, size) as write_video, _png_folder(args.frames) as png_dir:
            for k, image in enumerate(frames):
                bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
                if write_video is not None:
                    write_video(bgr)
                if png_dir is not None and not cv2.imwrite(str(png_dir / f"frame_{k:05d}.png"), bgr):
                    raise EasyrigError(f"{args.frames}: could not write frame {k} as PNG")
    finally:
        frames.close()
        close()
    written = [p for p in (args.output, args.frames) if p]
    print(f"wrote {' and '.join(written)} ({len(transforms)} frames, {size[0]}x{size[1]}, {fps:g} fps)")
    return 0


class _video_writer:
    """Context manager: a frame-writing callable onto a temporary MP4, renamed onto ``path`` on success."""

    def __init__(self, path: str | None, fps: float, size: tuple[int, int]) -> None:
        self.path, self.fps, self.size = path, fps, size
        self._atomic = None
        self._writer = None

    def __enter__(self):
        if self.path is None:
            return None
        import cv2

        from app.cliutil import atomic_output

        self._atomic = atomic_output(self.path, suffix=".mp4")
        tmp = self._atomic.__enter__()
        self._writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size)
        if not self._writer.isOpened():
            self._atomic.__exit__(None, None, None)
            raise EasyrigError(f"{self.path}: OpenCV cannot write MP4 (mp4v) video here")
        return self._writer.write

    def __exit__(self, *exc) -> bool:
        if self._writer is not None:
            self._writer.release()
        if self._atomic is not None:
            return bool(self._atomic.__exit__(*exc))
        return False


class _png_folder:
    """Context manager: a temporary folder beside ``path`` whose PNGs move into ``path`` on success."""

    def __init__(self, path: str | None) -> None:
        self.path = Path(path) if path else None
        self._tmp: Path | None = None

    def __enter__(self) -> Path | None:
        if self.path is None:
            return None
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if not parent.is_dir():
            raise EasyrigError(f"{self.path}: the folder {parent} does not exist; create it or choose another")
        if self.path.exists() and not self.path.is_dir():
            raise EasyrigError(f"{self.path}: exists and is not a folder; choose another --frames path")
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=parent))
        return self._tmp

    def __exit__(self, exc_type, *exc) -> bool:
        if self._tmp is None:
            return False
        try:
            if exc_type is None:
                if not self.path.exists():
                    os.replace(self._tmp, self.path)
                else:
                    for png in sorted(self._tmp.iterdir()):
                        os.replace(png, self.path / png.name)
        finally:
            if self._tmp.exists():
                shutil.rmtree(self._tmp)
        return False
