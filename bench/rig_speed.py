"""Speed of ``easyrig rig`` per stage at about 1k, 12k, 50k and 200k triangles, on one core
(``--sizes 2M`` adds the issue's largest, 2M triangles: about 22 s and 2.5 GB).

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python -m bench.rig_speed [--repeat 3] [--sizes 1k 12k]
    python -m bench.rig_speed --profile 12k     # cProfile of one rig() call, top functions

Prints the best-of-N wall time of each stage (the report's ``timings_s``), the process (CPU) time of
the whole call, and a baseline measured in the same run: the time to write the mesh as OBJ and load it
back (:func:`rigging.mesh.load_mesh`), so that a slower or busier machine shows as a larger baseline
rather than as a slower pipeline. Targets (issue 3): total <= 0.5 s at 12k and <= 4 s at 200k.
The first ``rig()`` call of the process also gets the reference's data (built, or read from the disk
cache of :mod:`rigging.refcache`); its time is printed apart. A table of fresh ``easyrig rig``
processes follows (``--no-cli`` skips it): the report's total there is the issue's figure as a user
sees it, and the process wall clock adds Python's and the libraries' start.
A second table gives each stage's best-of-N CPU (process) time, which a busy machine inflates less.
A third (``--faces N``, default 5) times N faces (seeds ``--seed`` on) at each size: the median and
the max of their best-of-N totals, and how many re-ran the refinement on FPs locked onto their own
features (the ``fps`` stage's re-anchoring, which most faces take and the first seed may not).
"""
from __future__ import annotations

import os

# As the command line does (app/cli.py): one BLAS thread unless asked otherwise.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from app.cliutil import tune_allocator
from rigging.mesh import Mesh, load_mesh, save_mesh
from rigging.pipeline import default_reference, rig

tune_allocator()  # as the command line does (app/cli.py)

STAGES = ("frame", "depth", "landmarks", "refine", "fps", "dense", "weights", "total")
SIZES = {"1k": 1000, "12k": 12000, "50k": 50000, "200k": 200000, "2M": 2000000}
DEFAULT_SIZES = ("1k", "12k", "50k", "200k")

#: Generated meshes are kept here between runs (building the 200k one takes a while).
CACHE_DIR = Path(tempfile.gettempdir()) / "easyrig_rig_speed"


def speed_meshes(ref, seed: int = 1000, names=DEFAULT_SIZES) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """An evaluation face decimated or subdivided to each size: name -> (vertices, faces)."""
    CACHE_DIR.mkdir(exist_ok=True)
    out = {}
    missing = []
    for name in names:
        p = CACHE_DIR / f"seed{seed}_{name}.npz"
        if p.exists():
            z = np.load(p)
            out[name] = (z["v"], z["f"])
        else:
            missing.append(name)
    if missing:
        from tools import remesh
        from tools.evalfaces import make_face

        face = make_face(seed, ref)
        v0, f0 = face.vertices, face.faces
        v1, f1, _ = remesh.subdivide_midpoint(v0, f0)
        for name in missing:
            n = SIZES[name]
            v, f = v0, f0
            while len(f) < n:
                v, f, _ = remesh.subdivide_midpoint(v, f)
            if len(f) > n:
                v, f = remesh.decimate(v, f, n)
            np.savez(CACHE_DIR / f"seed{seed}_{name}.npz", v=v, f=f)
            out[name] = (v, f)
    return {n: out[n] for n in names}


def io_baseline(v: np.ndarray, f: np.ndarray, repeat: int) -> float:
    """Best-of-``repeat`` seconds to write the mesh as OBJ and load it back."""
    best = np.inf
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "mesh.obj")
        for _ in range(repeat):
            t = time.perf_counter()
            save_mesh(Mesh(v, f), p)
            load_mesh(p)
            best = min(best, time.perf_counter() - t)
    return best


_CACHE_WORDS = {"built": "built, and stored", "disk": "read from disk", "memory": "already in memory"}


def cli_table(meshes: dict, repeat: int) -> None:
    """``easyrig rig MESH.obj -o OUT.glb --report R.json`` in a fresh process per run, as a user
    runs it: the report's total (reading the mesh to writing the rig, the issue's figure) and the
    process's wall clock (Python and the libraries starting too), best and median of ``repeat``
    runs per size. The reference's data come from the disk cache (rigging.refcache), which the
    in-process calls above have written."""
    import json
    import subprocess
    import sys

    print(f"fresh `easyrig rig` processes, {repeat} per size (report total; process wall clock):")
    print(f"{'size':<6} {'best':>7} {'median':>7} {'wall':>7} {'reference':>10}")
    with tempfile.TemporaryDirectory() as d:
        for name, (v, f) in meshes.items():
            path = os.path.join(d, f"{name}.obj")
            save_mesh(Mesh(v, f), path)
            totals, walls, how = [], [], set()
            for _ in range(repeat):
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "app.cli", "rig", path, "-o", os.path.join(d, "out.glb"),
                                "--report", os.path.join(d, "r.json"), "-q"], check=True,
                               stdout=subprocess.DEVNULL)
                walls.append(time.perf_counter() - t)
                rep = json.loads(Path(d, "r.json").read_text())
                totals.append(rep["timings_s"]["total"])
                how.add(rep.get("reference_cache", "?"))
            print(f"{name:<6} {min(totals):>7.3f} {np.median(totals):>7.3f} {np.median(walls):>7.3f} "
                  f"{'/'.join(sorted(how)):>10}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", nargs="+", default=list(DEFAULT_SIZES), choices=list(SIZES))
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--faces", type=int, default=5, help="faces timed at each size for the third table")
    ap.add_argument("--profile", choices=list(SIZES), help="cProfile one rig() call at this size instead")
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--no-cli", dest="cli", action="store_false",
                    help="skip the table of fresh `easyrig rig` processes")
    args = ap.parse_args(argv)
    ref = default_reference()
    meshes = speed_meshes(ref, args.seed, args.sizes if not args.profile else [args.profile])
    t = time.perf_counter()
    first_report = rig(Mesh(*meshes[next(iter(meshes))]), ref).report
    first = time.perf_counter() - t
    if args.profile:
        import cProfile
        import pstats

        mesh = Mesh(*meshes[args.profile])
        pr = cProfile.Profile()
        pr.enable()
        rig(mesh, ref)
        pr.disable()
        pstats.Stats(pr).sort_stats("cumulative").print_stats(args.top)
        pstats.Stats(pr).sort_stats("tottime").print_stats(args.top)
        return 0
    print(f"first call of the process (the reference's data {_CACHE_WORDS[first_report['reference_cache']]}): "
          f"{first:.3f} s; then best of {args.repeat}:")
    print(f"{'size':<6} {'tris':>7} " + " ".join(f"{s:>9}" for s in STAGES) + f" {'cpu':>7} {'io base':>8} {'ratio':>6}")
    cpu_rows = []
    for name, (v, f) in meshes.items():
        mesh = Mesh(v, f)
        best, cpu = None, np.inf
        cpu_best: dict[str, float] = {}
        for _ in range(args.repeat):
            marks: list[tuple[str, float]] = []
            c = time.process_time()
            r = rig(mesh, ref, progress=lambda stage, frac: marks.append((stage, time.process_time())))
            cpu = min(cpu, time.process_time() - c)
            if best is None or r.report["timings_s"]["total"] < best["total"]:
                best = r.report["timings_s"]
            # CPU time per stage: between consecutive progress calls (the first one opens "frame").
            for (_, t0), (stage, t1) in zip(marks, marks[1:]):
                cpu_best[stage] = min(cpu_best.get(stage, np.inf), t1 - t0)
        cpu_best["total"] = cpu
        cpu_rows.append((name, len(f), cpu_best))
        base = io_baseline(v, f, args.repeat)
        print(f"{name:<6} {len(f):>7} " + " ".join(f"{best.get(s, 0.0):>9.3f}" for s in STAGES)
              + f" {cpu:>7.3f} {base:>8.3f} {best['total'] / base:>6.1f}", flush=True)
    print(f"CPU (process) time per stage, best of {args.repeat} (less sensitive to a busy machine):")
    print(f"{'size':<6} {'tris':>7} " + " ".join(f"{s:>9}" for s in STAGES))
    for name, tris, row in cpu_rows:
        print(f"{name:<6} {tris:>7} " + " ".join(f"{row.get(s, 0.0):>9.3f}" for s in STAGES))
    if args.cli:
        cli_table(meshes, args.repeat)
    if args.faces > 1:
        seeds = range(args.seed, args.seed + args.faces)
        print(f"over {args.faces} faces (seeds {seeds.start}-{seeds.stop - 1}), best of {args.repeat} each:")
        print(f"{'size':<6} {'median':>8} {'max':>8} {'re-anchored':>12}")
        per_seed = {sd: (meshes if sd == args.seed else speed_meshes(ref, sd, list(meshes))) for sd in seeds}
        for name in meshes:
            totals, again = [], 0
            for sd in seeds:
                mesh = Mesh(*per_seed[sd][name])
                runs = [rig(mesh, ref).report for _ in range(args.repeat)]
                totals.append(min(r["timings_s"]["total"] for r in runs))
                again += bool(runs[0].get("reanchored"))
            print(f"{name:<6} {np.median(totals):>8.3f} {max(totals):>8.3f} {again:>8d}/{len(totals)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
