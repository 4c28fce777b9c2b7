"""Tracking benchmark: accuracy on synthetic marker videos with exact truth, and speed.

    python -m bench.track_bench [--frames 150] [--keep DIR]

Accuracy (METRICS.md, "Tracking"), over videos made by ``tracking.synth`` with seeds and nuisances
the tracker was not tuned on, tracked by the default ``FaceTracker`` as ``easyrig track`` runs it:
- marker error: |tracked - true| px over the marker-frames where the marker is visible and
  reported; mean and 95th percentile; coverage = reported / visible marker-frames;
- found again: share of occlusions (a marker hidden, then visible again at frame e) after which the
  marker is reported within 1 px of the truth at some frame in e .. e + 5;
- FP offset error: |offset - true offset| in x and y over each FP's range of motion (the diagonal
  of the bounding box of its true x, y offsets over the video; FPs that do not move are left out),
  median over FPs and frames.

Speed: one core (process pinned to one CPU, OpenCV and FFmpeg single-threaded), decoding the MP4
(to grey frames, as ``easyrig track`` opens a video for dark markers) and tracking, best of 3 runs; frames per second by wall clock and by the process's CPU time (the
second is steadier on a shared machine). Latency: ``FaceTracker.process`` time per frame (decoded
frame in, FP offsets out), median and 95th percentile.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from app.commands.synth import ACTIVE_UNITS, make_renderer
from rigging.rig import FP_NAMES
from tracking.pipeline import track_source
from tracking.sources import FileSource
from tracking.synth import NUISANCES, SynthConfig, synthesize
from tracking.tracker import FaceTracker

ALL = frozenset(NUISANCES)

#: (renderer, seed, nuisances, extra config) of the accuracy videos: seeds far from the tests' and
#: the developers' (0-20). "gl": the reference rig rendered offscreen; "dots": the 2D dot face on
#: the reference's FPs. Both animated by MakeHuman's expression units, as ``easyrig synth`` does.
ACCURACY_VIDEOS = (
    ("dots", 1001, ALL, {}),
    ("dots", 1002, ALL, {}),
    ("gl", 1011, ALL, {}),
    ("gl", 1012, frozenset({"light", "noise", "occlusion"}), {"head_shift_iod": 0.5}),
    ("gl", 1013, frozenset({"blur", "compression", "occlusion"}), {"head_rotation_deg": 18.0}),
    ("gl", 1014, ALL, {"occlusions": 6}),
    ("gl", 1015, frozenset({"light", "noise", "compression"}), {}),
)

#: An FP whose true motion spans less than this (IODs) over a video is left out of the FP offset
#: error, whose denominator is that span: 0.005 IOD is 0.4 mm, a pixel's fifth at 640 x 480.
MIN_SPAN_IOD = 0.005

SPEED_SIZES = ((640, 480), (1280, 720))

#: Targets from the issue.
TARGETS = {"mean": 0.3, "p95": 1.0, "fp": 0.10, "found": 1.0, "fps": 300.0}


def _truth_arrays(truth: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    frames = truth["frames"]
    markers = np.array([[f["markers"][n] for n in FP_NAMES] for f in frames])
    visible = np.array([[f["visible"][n] for n in FP_NAMES] for f in frames])
    offsets = np.array([[f["fp_offsets"][n] for n in FP_NAMES] for f in frames])
    return markers, visible, offsets


def evaluate(truth: dict, results: list, *, target_iod: float | None = None) -> dict:
    """METRICS.md tracking metrics of one video; offsets compared in IODs when ``target_iod`` (the
    tracked rig's) differs from the truth's."""
    true_m, visible, true_o = _truth_arrays(truth)
    got_m = np.array([r.markers if r is not None else np.full((30, 2), np.nan) for r in results])
    got_o = np.array([r.fp_offsets if r is not None else np.zeros((30, 3)) for r in results])
    if target_iod is not None:
        got_o = got_o * (truth["iod"] / target_iod)
    err = np.linalg.norm(got_m - true_m, axis=2)
    seen = visible & np.isfinite(err)
    e = err[seen]
    events = found = 0
    for j in range(len(FP_NAMES)):
        v = visible[:, j]
        for start in np.flatnonzero(v[:-1] & ~v[1:]) + 1:
            back = np.flatnonzero(v[start:])
            if len(back) == 0:
                continue
            end = start + back[0]
            events += 1
            window = err[end : end + 6, j]
            found += bool(np.any(window[np.isfinite(window)] <= 1.0))
    span = np.linalg.norm(true_o[:, :, :2].max(0) - true_o[:, :, :2].min(0), axis=1)
    moving = span > MIN_SPAN_IOD * truth["iod"]
    fp = np.linalg.norm(got_o[:, moving, :2] - true_o[:, moving, :2], axis=2) / span[moving]
    return {
        "mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "coverage": float(seen.sum() / visible.sum()),
        "events": events, "found": found, "fp": float(np.median(fp)), "errors": e, "fp_all": fp.ravel(),
    }


def speed(video: Path) -> dict:
    """Best-of-3 one-core decode + track throughput and per-frame latency of one video."""
    best_wall = best_cpu = np.inf
    latencies = None
    for _ in range(3):
        source = FileSource(video, decode_threads=1, gray=True)  # as easyrig track opens it
        tracker = FaceTracker()
        t0, c0 = time.perf_counter(), time.process_time()
        run = track_source(source, tracker)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        source.close()
        n = len(run.results)
        best_wall, best_cpu = min(best_wall, wall / n), min(best_cpu, cpu / n)
        lat = np.array([r.latency_s for r in run.results[1:] if r is not None])
        latencies = lat if latencies is None or np.median(lat) < np.median(latencies) else latencies
    return {"fps_wall": 1.0 / best_wall, "fps_cpu": 1.0 / best_cpu,
            "lat_med_ms": 1e3 * float(np.median(latencies)), "lat_p95_ms": 1e3 * float(np.percentile(latencies, 95))}


def _speed_table(folder: Path, frames: int) -> list:
    """Make the speed videos in ``folder``, time them (:func:`speed`) and print the table."""
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    speeds = []
    for size in SPEED_SIZES:
        video = folder / f"speed_{size[0]}x{size[1]}.mp4"
        config = SynthConfig(size=size, frames=frames, seed=2000 + size[0], active_units=ACTIVE_UNITS)
        render, units = make_renderer("dots", size, seed=config.seed)
        synthesize(video, config, render_frame=render, units=units)
        speeds.append((size, speed(video)))
    print()
    print("Speed, one core, decode + track + retarget, best of 3")
    print(f"{'size':>10} {'fps (wall)':>11} {'fps (cpu)':>10} {'latency med':>12} {'latency p95':>12}")
    for (w, h), s in speeds:
        print(f"{f'{w}x{h}':>10} {s['fps_wall']:11.0f} {s['fps_cpu']:10.0f} {s['lat_med_ms']:10.2f} ms {s['lat_p95_ms']:9.2f} ms")
    return speeds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=150, help="frames per video (default 150)")
    parser.add_argument("--seed-offset", type=int, default=0, help="add this to every accuracy video's seed: fresh "
                        "videos for validation (e.g. 5000 gives seeds 6001-6015), the same nuisances and settings")
    parser.add_argument("--no-speed", action="store_true", help="accuracy only")
    parser.add_argument("--keep", help="write the videos and truths here instead of a temporary folder; a video "
                        "whose truth is already there (same seed, renderer and frame count) is reused")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.keep or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        rows, all_err, all_fp, events, found = [], [], [], 0, 0
        for kind, seed, nuisances, extra in ACCURACY_VIDEOS:
            seed += args.seed_offset
            video = folder / f"acc_{kind}_{seed}_{args.frames}.mp4"
            truth_path = video.with_suffix(".json")
            config = SynthConfig(frames=args.frames, seed=seed, nuisances=nuisances, active_units=ACTIVE_UNITS, **extra)
            if args.keep and truth_path.exists() and video.exists():
                truth = json.loads(truth_path.read_text())
            else:
                render, units = make_renderer(kind, config.size, seed=seed)
                truth = synthesize(video, config, render_frame=render, units=units)
                if hasattr(render, "release"):
                    render.release()
                truth_path.write_text(json.dumps(truth))
            tracker = FaceTracker()
            with FileSource(video, gray=True) as source:
                run = track_source(source, tracker)
            m = evaluate(truth, run.results, target_iod=tracker.target_iod)
            desc = f"{kind:<4} " + ",".join(sorted(nuisances)) + "".join(f" {k}={v}" for k, v in extra.items())
            rows.append((seed, desc, m))
            all_err.append(m["errors"])
            all_fp.append(m["fp_all"])
            events += m["events"]
            found += m["found"]

        print(f"Tracking accuracy: {len(rows)} synthetic videos, 640x480, {args.frames} frames, MPEG-4 (mp4v), "
              "MakeHuman expression units, tracked onto the reference rig")
        print(f"{'seed':>5}  {'nuisances':<44} {'mean px':>8} {'p95 px':>7} {'cover':>6} {'found':>7} {'FP err':>7}")
        for seed, desc, m in rows:
            print(f"{seed:>5}  {desc:<44} {m['mean']:8.3f} {m['p95']:7.3f} {m['coverage']:6.3f} "
                  f"{m['found']:>3}/{m['events']:<3} {100 * m['fp']:6.2f}%")
        groups = {}
        for label, kinds in (("all", ("dots", "gl")), ("gl", ("gl",))):
            pick = [i for i, (kind, *_rest) in enumerate(ACCURACY_VIDEOS) if kind in kinds]
            ge = np.concatenate([all_err[i] for i in pick])
            gfp = np.concatenate([all_fp[i] for i in pick])
            gev = sum(rows[i][2]["events"] for i in pick)
            gfo = sum(rows[i][2]["found"] for i in pick)
            groups[label] = (ge, gfp, gfo / gev if gev else float("nan"))
            print(f"{label:>5}  {'(' + str(len(pick)) + ' videos)':<44} {ge.mean():8.3f} {np.percentile(ge, 95):7.3f} {'':>6} "
                  f"{gfo:>3}/{gev:<3} {100 * np.median(gfp):6.2f}%")

        speeds = [] if args.no_speed else _speed_table(folder, args.frames)
        print()
        for label, (e, fp, share) in groups.items():
            print(f"Targets ({label} videos): " + "; ".join([
                f"mean <= {TARGETS['mean']} px: {'ok' if e.mean() <= TARGETS['mean'] else 'MISSED'}",
                f"p95 <= {TARGETS['p95']} px: {'ok' if np.percentile(e, 95) <= TARGETS['p95'] else 'MISSED'}",
                f"FP error <= {100 * TARGETS['fp']:.0f} %: {'ok' if np.median(fp) <= TARGETS['fp'] else 'MISSED'}",
                f"found again 100 %: {'ok' if share >= TARGETS['found'] else f'MISSED ({100 * share:.1f} %)'}",
            ]))
        per_video = [(seed, m) for seed, _, m in rows]
        worst = [str(seed) for seed, m in per_video if not (m["mean"] <= TARGETS["mean"] and m["p95"] <= TARGETS["p95"]
                                                            and m["fp"] <= TARGETS["fp"] and m["found"] == m["events"])]
        print(f"Videos missing a target on their own: {', '.join(worst) if worst else 'none'}")
        if speeds:
            fps640 = speeds[0][1]["fps_cpu"]
            print(f"Speed: >= {TARGETS['fps']:.0f} fps at 640x480 (cpu time): {'ok' if fps640 >= TARGETS['fps'] else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
