"""Frame time of the GPU renderer against CPU skinning, at 1280 x 720.

For face-like meshes of about 10k, 50k and 200k vertices (a bumped height-field grid, 8 influences
per vertex), in one run and on one context:

- GPU: joint transforms -> skinning by transform feedback -> normals (compute) -> shading;
- CPU: numpy skinning (rigging.skinning.skin) -> upload -> the same GPU normals -> the same shading.

Each frame poses the rig with new FP offsets and waits for the GPU to finish (``ctx.finish()``);
nothing is read back. GPU and CPU frames alternate, so load from elsewhere on the machine slows both
alike. Run: ``EASYRIG_GL=egl python -m bench.render_bench [--frames N] [--passes]``.
Targets on Mesa llvmpipe, 2 cores: >= 60 fps at 50k vertices; GPU no slower than CPU at 200k.

``--passes`` adds where a GPU frame's time goes, each part timed alone up to ``ctx.finish()``:
skinning + normals (:meth:`RigRenderer.update` after new transforms), the normals alone (after
:meth:`RigRenderer.set_skinned_positions` of fixed positions: upload + normals), and the drawing
(clear + shading, nothing to recompute).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from rigging.rig import FP_NAMES, JOINT_NAMES, MAX_INFLUENCES, Rig
from rigging.skinning import skin
from shaders.camera import OrbitCamera
from shaders.contexts import default_context
from shaders.renderer import OffscreenTarget, RigRenderer

#: Grid sides giving about 10k, 50k and 200k vertices.
GRID_SIDES = (100, 224, 448)

#: Rendered image size (width, height).
SIZE = (1280, 720)


def face_like_rig(side: int, seed: int = 0) -> Rig:
    """A seeded (side * side)-vertex height field with a nose-like bump, FPs and local weights."""
    rng = np.random.default_rng(seed)
    u = np.linspace(-1.0, 1.0, side)
    x, y = np.meshgrid(u, u * 1.2)
    z = 0.6 * np.exp(-(x ** 2 + y ** 2)) + 0.25 * np.exp(-(x ** 2 + (y + 0.1) ** 2) / 0.02)
    vertices = np.c_[x.ravel(), y.ravel(), z.ravel()]
    idx = np.arange(side * side).reshape(side, side)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.c_[a, b, d], np.c_[a, d, c]])
    fp = vertices[rng.choice(len(vertices), len(FP_NAMES), replace=False)]
    distance = np.linalg.norm(vertices[:, None, :2] - fp[None, :, :2], axis=2)
    nearest = np.argsort(distance, axis=1)[:, : MAX_INFLUENCES - 1]
    raw = np.clip(1.0 - np.take_along_axis(distance, nearest, 1) / 0.5, 0.0, None) ** 2
    joints = np.c_[np.zeros(len(vertices), np.int64), nearest + 1]
    weights = np.c_[np.full(len(vertices), 0.05), raw]
    weights /= weights.sum(axis=1, keepdims=True)
    return Rig(vertices=vertices, faces=faces, fp_positions=fp, head_position=np.zeros(3), joints=joints, weights=weights)


def time_frames(*steps, frames: int) -> list[float]:
    """Median seconds per call of each ``step(k)`` over ``frames`` calls, after two warm-up calls.

    The steps take turns (frame k of every step, then frame k + 1, ...), so a burst of load from
    elsewhere on the machine slows them alike and their ratio stays fair.
    """
    for step in steps:
        step(0)
        step(1)
    times: list[list[float]] = [[] for _ in steps]
    for k in range(frames):
        for step, record in zip(steps, times):
            start = time.perf_counter()
            step(k + 2)
            record.append(time.perf_counter() - start)
    return [float(np.median(t)) for t in times]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="timed frames per path and size (default 30)")
    parser.add_argument("--passes", action="store_true", help="also time the parts of a GPU frame")
    args = parser.parse_args(argv)
    ctx = default_context()
    renderer = RigRenderer(ctx)
    target = OffscreenTarget(ctx, SIZE)
    rng = np.random.default_rng(1)
    print(f"platform {ctx.extra['platform']}: {ctx.info['GL_RENDERER']}, {SIZE[0]}x{SIZE[1]}, median of {args.frames} frames")
    print(f"{'vertices':>9} {'triangles':>9} | {'GPU ms':>7} {'GPU fps':>7} | {'CPU ms':>7} {'CPU fps':>7} | {'CPU/GPU':>7}")
    parts = []
    for side in GRID_SIDES:
        rig = face_like_rig(side)
        renderer.upload(rig)
        camera = OrbitCamera.framing(rig.vertices, aspect=SIZE[0] / SIZE[1], yaw=15.0, pitch=10.0)
        offsets = 0.05 * rng.normal(size=(args.frames + 2, len(FP_NAMES), 3))
        poses = [rig.fp_offsets_to_transforms(o) for o in offsets]

        def gpu_frame(k: int) -> None:
            renderer.set_transforms(poses[k])
            renderer.draw(target.framebuffer, camera)
            ctx.finish()

        def cpu_frame(k: int) -> None:
            renderer.set_skinned_positions(skin(rig.vertices, rig.joints, rig.weights, poses[k]))
            renderer.draw(target.framebuffer, camera)
            ctx.finish()

        gpu, cpu = time_frames(gpu_frame, cpu_frame, frames=args.frames)
        print(f"{len(rig.vertices):>9} {len(rig.faces):>9} | {1e3 * gpu:7.1f} {1 / gpu:7.1f} | "
              f"{1e3 * cpu:7.1f} {1 / cpu:7.1f} | {cpu / gpu:7.2f}")
        if args.passes:
            fixed = skin(rig.vertices, rig.joints, rig.weights, poses[0])

            def skin_normals(k: int) -> None:
                renderer.set_transforms(poses[k])
                renderer.update()
                ctx.finish()

            def normals_only(k: int) -> None:
                renderer.set_skinned_positions(fixed)
                renderer.update()
                ctx.finish()

            def draw_only(k: int) -> None:
                renderer.draw(target.framebuffer, camera)
                ctx.finish()

            times = time_frames(skin_normals, normals_only, draw_only, frames=args.frames)
            parts.append((len(rig.vertices), [1e3 * t for t in times]))
    if parts:
        print(f"GPU frame parts, ms: {'vertices':>9} | {'skin+normals':>12} {'upload+normals':>14} {'draw':>7}")
        for n, (a, b, c) in parts:
            print(f"{'':21}{n:>9} | {a:12.1f} {b:14.1f} {c:7.1f}")
    target.release()
    renderer.release()


if __name__ == "__main__":
    main()
