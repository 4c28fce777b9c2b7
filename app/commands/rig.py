"""``easyrig rig TARGET -o OUT.glb``: rig a face by transfer from the reference rig."""
from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="rig a face mesh by transfer from the reference rig",
                       description="Rig a face mesh (OBJ, PLY, STL, OFF, GLB/glTF) automatically: feature points "
                                   "and skin weights transferred from the reference rig (Dutreve et al. 2010).")
    p.add_argument("target", metavar="TARGET", nargs="?", help="face mesh to rig")
    p.add_argument("--sample", action="store_true",
                   help="rig the built-in sample face (a MakeHuman variant, CC0) instead of TARGET")
    p.add_argument("-o", "--output", required=True, metavar="OUT.glb", help="rig file to write (glTF binary)")
    p.add_argument("--reference", metavar="REF.glb", help="reference rig (default: the built-in one)")
    p.add_argument("--report", metavar="REPORT.json", help="write a JSON report (FPs, timings, warnings)")
    p.add_argument("--debug-dir", metavar="DIR", help="write debug figures (PNG) into DIR")
    p.add_argument("--method", choices=("full", "paper"), default="full",
                   help="'paper': the paper's pipeline alone; 'full' (default): with the refinements")
    p.add_argument("--force", action="store_true",
                   help="rig the mesh even where it does not look like a face (a warning instead of an error)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from app.cliutil import atomic_output, progress_bar, write_json_atomic
    from rigging.errors import EasyrigError
    from rigging.mesh import load_mesh
    from rigging.pipeline import rig
    from rigging.rigfile import read_rig, write_rig

    t0 = time.perf_counter()
    if args.sample == (args.target is not None):
        raise EasyrigError("give either a TARGET mesh or --sample (the built-in sample face)")
    if args.sample:
        from rigging.reference import SAMPLE_PATH

        args.target = str(SAMPLE_PATH)
    out = Path(args.output)
    if out.suffix.lower() != ".glb":
        raise EasyrigError(f"{out}: the rig is written as glTF binary; name the output *.glb")
    for p in (args.output, args.report):
        if p and not Path(p).parent.resolve().is_dir():
            raise EasyrigError(f"{p}: the folder {Path(p).parent} does not exist; create it or choose another path")
    t_load = time.perf_counter()
    mesh = load_mesh(args.target)
    t_load = time.perf_counter() - t_load
    reference = read_rig(args.reference) if args.reference else None
    update, close = progress_bar("rig", quiet=args.quiet)
    try:
        result = rig(mesh, reference, method=args.method, progress=update, debug_dir=args.debug_dir,
                     force=args.force)
    finally:
        close()
    t_write = time.perf_counter()
    with atomic_output(out) as tmp:
        write_rig(result.rig, tmp)
    report = dict(result.report)
    timings = dict(report["timings_s"])
    timings["load"] = round(t_load, 4)
    timings["write"] = round(time.perf_counter() - t_write, 4)
    timings["total"] = round(time.perf_counter() - t0, 4)
    report["timings_s"] = timings
    report["target"] = str(args.target)
    if args.report:
        write_json_atomic(args.report, report)
    for w in report["warnings"]:
        print(f"easyrig rig: warning: {w}")
    print(f"rigged {args.target}: {report['vertices']} vertices, {report['landmarks']} landmarks, "
          f"confidence {report['confidence']:.2f}, {timings['total']:.2f} s -> {out}")
    return 0
