"""Benchmark of ``easyrig rig``: accuracy against ground truth and speed, with two baselines.

    python -m bench.rig_bench                      # 40 faces x the quick variants (long)
    python -m bench.rig_bench --faces 10 --variants base/m decimated_2k/mm_shifted face_crop/m
    python -m bench.rig_bench --age 0 ...          # every face 1 year old (MakeHuman's age slider)
    python -m bench.rig_bench --ethnicity asian ... # every face of one ethnicity alone

Prints, for easyrig (``paper`` and ``full``) and the baselines (a) similarity alignment plus
closest-point transfer and (b) trimesh's ``nricp_amberg`` with no landmarks: FP error over the IOD
(median / p90 / max), the paper's error, weight error, deformation ratio (``deform``: over every one
of MakeHuman's 34 expression units, as the issue asks; ``deform4``: over the four units of
``FIXTURE_UNITS`` alone, one per region, the harder figure earlier sessions printed), lip bleed
(METRICS.md) and how many of its vertices touch the other lip on the unremeshed face
(``touching``: closer to it than half the mesh's edge length there, so that no mesh-based rule can
tell their lip); then time per stage and peak memory at about 1k, 12k, 50k and 200k triangles.
"""
from __future__ import annotations

import os

# As the command line does (app/cli.py): one BLAS thread unless asked otherwise.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import time
import tracemalloc
import warnings

import numpy as np

from rigging.frame import align_to_reference
from rigging.geometry import SurfaceLocator
from rigging.mesh import Mesh
from rigging.pipeline import _ref_cache, IMAGE_SIZE, rig
from rigging.reference import registration_rig
from rigging.rig import FP_NAMES, JOINT_NAMES, LOWER_LIP_FPS, UPPER_LIP_FPS, Rig, fp_index
from rigging.weights import idw_weights, keep_largest

SEEDS_START = 1000


# --------------------------------------------------------------------------------- metrics

def fp_error(pred: np.ndarray, true: np.ndarray) -> float:
    iod = np.linalg.norm(true[fp_index("eye_outer_l")] - true[fp_index("eye_outer_r")])
    return float(np.linalg.norm(pred - true, axis=1).mean() / iod)


def fp_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """(30,) each FP's |predicted - true| / IOD."""
    iod = np.linalg.norm(true[fp_index("eye_outer_l")] - true[fp_index("eye_outer_r")])
    return np.linalg.norm(pred - true, axis=1) / iod


def paper_error(pred: np.ndarray, true: np.ndarray) -> float:
    diag = np.linalg.norm(np.ptp(true, axis=0))
    return float(np.linalg.norm(pred - true, axis=1).sum() / diag)


def weight_error(dense_pred: np.ndarray, dense_true: np.ndarray) -> float:
    return float(0.5 * np.abs(dense_pred - dense_true).sum(1).mean())


def share_wrong(vertices, dense, fp_offsets, true_pos) -> float:
    disp = np.vstack([np.zeros((1, 3)), fp_offsets])
    skinned = vertices + dense @ disp
    motion = np.linalg.norm(true_pos - vertices, axis=1)
    m = motion > 0.05 * motion.max()
    if not m.any():
        return float("nan")
    return float(np.linalg.norm(skinned[m] - true_pos[m], axis=1).mean() / motion[m].mean())


def deformation_ratios(face, dense_pred, units=None) -> list[float]:
    """Each expression unit's share of motion wrong on ``dense_pred`` over the same on the true
    weights (METRICS.md), for ``units`` (names; default every unit the face carries)."""
    out = []
    for u, true_pos in face.expressions.items():
        if units is not None and u not in units:
            continue
        off = face.fp_expression_offsets[u]
        a = share_wrong(face.vertices, dense_pred, off, true_pos)
        b = share_wrong(face.vertices, face.weights_true, off, true_pos)
        if np.isfinite(a) and np.isfinite(b) and b > 1e-9:
            out.append(a / b)
    return out


_UP = np.array([fp_index(n) + 1 for n in UPPER_LIP_FPS])
_LO = np.array([fp_index(n) + 1 for n in LOWER_LIP_FPS])


def bleeding(dense_pred, dense_true) -> np.ndarray:
    """(n,) bool: vertices of one lip (true weight from that lip's FPs > 0.2, none from the other's)
    holding more than 5 % weight from the other lip's FPs."""
    from tools.evalfaces import lip_sets

    upper, lower = lip_sets(dense_true)
    pu, pl = dense_pred[:, _UP].sum(1), dense_pred[:, _LO].sum(1)
    return (upper & (pl > 0.05)) | (lower & (pu > 0.05))


def lip_bleed(dense_pred, dense_true) -> int:
    """Lip bleed (METRICS.md): the number of :func:`bleeding` vertices."""
    return int(bleeding(dense_pred, dense_true).sum())


#: A lip vertex closer to the other lip's surface on the unremeshed face than this share of the
#: mesh's own edge length at the lips touches it: its mesh cannot tell which lip it is on (where a
#: remesher welded the slit, its true lip is decided by a fraction of a millimetre).
CONTACT_EDGE_SHARE = 0.5


def lip_edge_length(face) -> float:
    """Median length (over the IOD) of the mesh's edges at lip vertices."""
    lip = (face.weights_true[:, np.r_[_UP, _LO]].sum(1) > 0.2)
    f = face.faces[lip[face.faces].any(1)]
    if len(f) == 0:
        return 0.0
    e = np.linalg.norm(face.vertices[f] - face.vertices[np.roll(f, 1, axis=1)], axis=2)
    return float(np.median(e) / face.iod_true)


def contact_bleed(dense_pred, face) -> int:
    """How many of the lip bleed's vertices touch the other lip (:data:`CONTACT_EDGE_SHARE`)."""
    if face.lip_gap is None:
        return 0
    near = face.lip_gap < CONTACT_EDGE_SHARE * lip_edge_length(face)
    return int((bleeding(dense_pred, face.weights_true) & near).sum())


# --------------------------------------------------------------------------------- baselines

def _dense_from(joints, weights, n):
    d = np.zeros((n, len(JOINT_NAMES)))
    np.add.at(d, (np.arange(n)[:, None], joints), weights)
    return d


def baseline_similarity(ref: Rig, v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(a) similarity alignment + closest-point transfer: (fp (30, 3), dense weights (n, 31)).

    Both baselines transfer from the same geometry as easyrig (:func:`registration_rig`: the
    built-in reference as MakeHuman's default human), so the table compares the methods alone."""
    ref = registration_rig(ref)
    rc = _ref_cache(ref, None, IMAGE_SIZE)
    sim, _ = align_to_reference(ref.vertices[rc.icp_vertices], rc.template, v, f,
                                ref_normals=rc.normals[rc.icp_vertices])
    vt = sim(v)
    fp, _, _, _ = SurfaceLocator(vt, f).query(ref.fp_positions)
    cl, tri, _, _ = rc.locator.query(vt)
    dense = idw_weights(ref.vertices, ref.faces, rc.dense, tri, cl)
    j, w = keep_largest(dense)
    return sim.inverse()(fp), _dense_from(j, w, len(v))


def baseline_nricp(ref: Rig, v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(b) trimesh ``nricp_amberg`` (no landmarks) of the reference face onto the similarity-aligned
    target; FPs from their anchors on the deformed reference, weights by closest point."""
    import trimesh
    from trimesh.registration import nricp_amberg

    ref = registration_rig(ref)
    rc = _ref_cache(ref, None, IMAGE_SIZE)
    sim, _ = align_to_reference(ref.vertices[rc.icp_vertices], rc.template, v, f,
                                ref_normals=rc.normals[rc.icp_vertices])
    vt = sim(v)
    src = trimesh.Trimesh(ref.vertices, ref.faces, process=False)
    tgt = trimesh.Trimesh(vt, f, process=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        deformed = nricp_amberg(src, tgt, steps=[[0.02, 3, 0.5, 10], [0.007, 3, 0.5, 10], [0.002, 3, 0.5, 10]])
    fpf = ref.faces[ref.fp_triangles]
    fp = (ref.fp_barycentric[:, :, None] * deformed[fpf]).sum(1)
    fp, _, _, _ = SurfaceLocator(vt, f).query(fp)
    loc = SurfaceLocator(deformed, ref.faces)
    cl, tri, bary, _ = loc.query(vt)
    # IDW on the deformed triangle, weights of the reference vertices.
    dense = idw_weights(deformed, ref.faces, rc.dense, tri, cl)
    j, w = keep_largest(dense)
    return sim.inverse()(fp), _dense_from(j, w, len(v))


# --------------------------------------------------------------------------------- runs

def evaluate(faces, ref, methods) -> dict[str, dict[str, list]]:
    from tools.evalfaces import FIXTURE_UNITS

    keys = ("fp", "paper", "weight", "deform", "deform4", "bleed", "contact", "time", "names", "per_fp", "no_face")
    res = {m: {k: [] for k in keys} for m in methods}
    for face in faces:
        mesh = Mesh(face.vertices, face.faces)
        for m in methods:
            t = time.perf_counter()
            if m in ("paper", "full"):
                # forced: a face the check would refuse is counted (print_accuracy), not dropped
                r = rig(mesh, ref, method=m, force=True)
                fp, dense = r.rig.fp_positions, r.rig.dense_weights()
                res[m]["no_face"].append(bool(r.report["no_face_reasons"]))
            elif m == "similarity":
                fp, dense = baseline_similarity(ref, face.vertices, face.faces)
            else:
                fp, dense = baseline_nricp(ref, face.vertices, face.faces)
            dt = time.perf_counter() - t
            e = res[m]
            e["fp"].append(fp_error(fp, face.fp_true))
            e["per_fp"].append(fp_errors(fp, face.fp_true))
            e["paper"].append(paper_error(fp, face.fp_true))
            e["weight"].append(weight_error(dense, face.weights_true))
            e["deform"].extend(deformation_ratios(face, dense))
            e["deform4"].extend(deformation_ratios(face, dense, FIXTURE_UNITS))
            e["bleed"].append(lip_bleed(dense, face.weights_true))
            e["contact"].append(contact_bleed(dense, face))
            e["time"].append(dt)
            e["names"].append(face.name)
        print(f"  {face.name}: " + "  ".join(f"{m} {res[m]['fp'][-1] * 100:.1f}%" for m in methods), flush=True)
    return res


def print_accuracy(res) -> None:
    print()
    print(f"{'method':<11} {'n':>4} {'FP med %':>9} {'p90 %':>7} {'max %':>7} {'paper err':>9} {'weight err':>10} "
          f"{'deform':>7} {'deform4':>7} {'lip bleed':>9} {'touching':>8} {'s/face':>7}")
    for m, e in res.items():
        fp = np.array(e["fp"]) * 100
        print(f"{m:<11} {len(fp):>4} {np.median(fp):>9.2f} {np.quantile(fp, 0.9):>7.2f} {fp.max():>7.2f} "
              f"{np.median(e['paper']):>9.3f} {np.mean(e['weight']):>10.3f} {np.median(e['deform']):>7.2f} "
              f"{np.median(e['deform4']) if e['deform4'] else float('nan'):>7.2f} "
              f"{int(np.sum(e['bleed'])):>9d} {int(np.sum(e['contact'])):>8d} {np.median(e['time']):>7.2f}")
    worst = {m: e["names"][int(np.argmax(e["fp"]))] for m, e in res.items()}
    print("worst face per method:", worst)
    print("taken for no face (rigging.pipeline's face check; forced here):",
          {m: int(np.sum(e["no_face"])) for m, e in res.items() if e["no_face"]})


def print_per_fp(res) -> None:
    print()
    ms = list(res)
    print(f"{'FP error / IOD %':<16} " + " ".join(f"{m + ' med':>12} {'p90':>6}" for m in ms))
    for i, n in enumerate(FP_NAMES):
        cols = []
        for m in ms:
            e = np.array(res[m]["per_fp"])[:, i] * 100
            cols.append(f"{np.median(e):>12.2f} {np.quantile(e, 0.9):>6.2f}")
        print(f"{n:<16} " + " ".join(cols))


def speed_table(ref, seed: int) -> None:
    from tools import remesh
    from tools.evalfaces import make_face

    face = make_face(seed, ref)
    v0, f0 = face.vertices, face.faces
    sizes = {}
    sizes["1k"] = remesh.decimate(v0, f0, 1000)
    v1, f1, _ = remesh.subdivide_midpoint(v0, f0)
    sizes["12k"] = remesh.decimate(v1, f1, 12000)
    sizes["50k"] = remesh.decimate(*remesh.subdivide_midpoint(v1, f1)[:2], 50000)
    v2, f2, _ = remesh.subdivide_midpoint(v1, f1)
    v3, f3, _ = remesh.subdivide_midpoint(v2, f2)
    sizes["200k"] = remesh.decimate(v3, f3, 200000) if len(f3) > 200000 else (v3, f3)
    print()
    print("speed, method full (best of 3; peak memory by tracemalloc in a separate run)")
    stages = ("frame", "depth", "landmarks", "refine", "fps", "dense", "weights", "total")
    print(f"{'size':<6} {'tris':>7} " + " ".join(f"{s:>9}" for s in stages) + f" {'peak MB':>8}")
    for name, (v, f) in sizes.items():
        mesh = Mesh(v, f)
        best = None
        for _ in range(3):
            r = rig(mesh, ref)
            if best is None or r.report["timings_s"]["total"] < best["total"]:
                best = r.report["timings_s"]
        tracemalloc.start()
        rig(mesh, ref)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"{name:<6} {len(f):>7} " + " ".join(f"{best.get(s, 0.0):>9.3f}" for s in stages)
              + f" {peak / 2**20:>8.1f}")


def main(argv=None) -> int:
    from tools.evalfaces import ETHNICITIES, FIXTURE_UNITS, QUICK_VARIANTS, default_reference, eval_set

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", type=int, default=40)
    ap.add_argument("--variants", nargs="+", default=list(QUICK_VARIANTS))
    ap.add_argument("--methods", nargs="+", default=["paper", "full", "similarity", "nricp"])
    ap.add_argument("--seed-start", type=int, default=SEEDS_START,
                    help="first seed (development: 100; the final benchmark: 0)")
    ap.add_argument("--per-fp", action="store_true", help="also print each FP's median / p90 error")
    ap.add_argument("--no-speed", action="store_true")
    def age_slider(text: str) -> float:
        x = float(text)
        if not 0.0 <= x <= 1.0:
            raise argparse.ArgumentTypeError(f"MakeHuman's age slider runs from 0 to 1; got {text}")
        return x

    ap.add_argument("--age", type=age_slider, default=None,
                    help="every face at this MakeHuman age slider value (0: 1 year, 0.09375: 6 years, 0.1875: "
                         "11 years, 0.5: 25 years, 1: 90 years); default random, 25 to 51 years")
    ap.add_argument("--ethnicity", choices=ETHNICITIES, default=None,
                    help="every face of this one ethnicity (MakeHuman's ethnic sliders at 1, 0, 0); default a "
                         "random mix")
    ap.add_argument("--all-units", action=argparse.BooleanOptionalAction, default=True,
                    help="deformation ratio over all 34 expression units (the metric; default) or, with "
                         "--no-all-units, over the four of FIXTURE_UNITS alone (faster)")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", category=UserWarning)
    ref = default_reference()
    seeds = range(args.seed_start, args.seed_start + args.faces)
    print(f"{args.faces} faces (seeds {seeds.start}..{seeds.stop - 1}"
          f"{'' if args.age is None else f', age slider {args.age}'}"
          f"{'' if args.ethnicity is None else f', {args.ethnicity}'}) x {len(args.variants)} variants: "
          f"{', '.join(args.variants)}")
    faces = eval_set(seeds, args.variants, reference=ref, units=None if args.all_units else FIXTURE_UNITS,
                     age=args.age, one_ethnicity=args.ethnicity)
    res = evaluate(faces, ref, args.methods)
    print_accuracy(res)
    if args.per_fp:
        print_per_fp(res)
    if not args.no_speed:
        speed_table(ref, SEEDS_START)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
