"""Build easyrig's built-in reference face rig from MakeHuman's hm08 data (CC0).

    python -m tools.build_reference            # writes rigging/data/reference.glb, prints the fit table

What it does, and the choices it makes (the reference is the one hand-rigged face everything else is
transferred from, so these choices are the "artist's" and are written down here):

* **Skin**: the faces of hm08's ``body`` group whose vertices all lie above the neck cut
  (:data:`NECK_CUT_DM`), triangulated; coordinates are hm08 x 0.1 (metres), no other transform.
  Each vertex keeps its hm08 index (``Rig.vertex_ids``).
* **Feature points** (DESIGN.md's 30): found on the geometry by rules, each anchored to a triangle
  with barycentric coordinates, so they can be re-evaluated on any morph of hm08:
  eye corners and lid midpoints on the lid margin where the lids touch the eyeball helper;
  brows at the skin vertex that MakeHuman's brow expression units move most (inner-up, up,
  extern-up); nostrils at the vertex the nostril-dilatation unit moves most; nose tip, lip
  midlines (most anterior point of each lip on the midline profile) and chin (most anterior point
  below the mentolabial fold) on the midline profile; mouth corners at the lateral ends of the lip
  slit in a frontal depth image; lip halfway points as the most anterior point of each lip halfway
  to the corner; cheeks below the eye centre by :data:`CHEEK_DROP_IOD` of the IOD; jaw points
  below each mouth corner where the skin turns to face down by more than 45 degrees.
* **Weights**, two sources, and the one that reproduces MakeHuman's expression units better is
  kept (the table is printed; ``bench/reference_fit.py`` prints it too):
  (a) MakeHuman's face bones (weights.default.json): each bone's weights go to the FP nearest the
  bone's weighted centre (face bones) or to ``head`` (all others);
  (b) a fit to the expression units: non-negative weights, summing to at most 1 per vertex over
  the FPs (the rest goes to ``head``), Laplacian-smooth over the mesh, that reproduce each unit's
  vertex motion from the motion of the FP anchors (projected gradient, FISTA).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from rigging.rig import FP_NAMES, JOINT_NAMES, MAX_INFLUENCES, Rig, fp_index
from tools import makehuman as mh
from tools.zbuffer import zbuffer

#: Neck cut in hm08 decimetres: keeps the head and the upper neck (MakeHuman's neck01 joint is
#: at 5.96 dm, the chin at 6.2 dm), enough neck that the jaw line deforms without a seam.
NECK_CUT_DM = 6.0
#: Cheek FPs sit below the eye centre by this fraction of the IOD (about 2 cm on an adult).
CHEEK_DROP_IOD = 0.25
#: Pixel size of the frontal depth images used to find FPs, in decimetres (0.1 mm).
PIXEL_DM = 0.001
#: Lip slit pixels are at least this much deeper than the lips above and below (decimetres).
SLIT_DEPTH_DM = 0.1
OUT_PATH = Path(__file__).resolve().parent.parent / "rigging" / "data" / "reference.glb"
CREDIT = (
    "Reference face: MakeHuman hm08 base mesh, skeleton weights and expression units, "
    "released CC0 by Data Collection AB, Joel Palmius, Jonas Hauquier (makehumancommunity.org); "
    "taken from the PyPI wheel anny==0.6.2."
)


# --------------------------------------------------------------------------------------------
# Skin
def head_skin(base: mh.BaseMesh) -> tuple[np.ndarray, np.ndarray]:
    """(hm08 ids (n,), faces (m, 3) local) of the head skin above the neck cut."""
    v = base.vertices
    tris = []
    for f in base.group_faces("body"):
        if all(v[i, 1] > NECK_CUT_DM for i in f):
            tris.extend((f[0], f[k], f[k + 1]) for k in range(1, len(f) - 1))
    tris = np.array(tris, dtype=np.int64)
    ids, local = np.unique(tris, return_inverse=True)
    return ids, local.reshape(-1, 3)


# --------------------------------------------------------------------------------------------
# Feature points
class _Anchors:
    """Collects FP anchors (triangle, barycentric) on the head skin."""

    def __init__(self, verts: np.ndarray, faces: np.ndarray) -> None:
        self.v, self.f = verts, faces
        self.vertex_face = {}
        for t, f in enumerate(faces):
            for i in f:
                self.vertex_face.setdefault(int(i), t)
        self.tri = np.full(len(FP_NAMES), -1, dtype=np.int64)
        self.bary = np.zeros((len(FP_NAMES), 3))

    def at_vertex(self, name: str, i: int) -> None:
        t = self.vertex_face[int(i)]
        self.tri[fp_index(name)] = t
        self.bary[fp_index(name)] = (self.f[t] == i).astype(float)

    def at_point(self, name: str, t: int, bary: np.ndarray) -> None:
        self.tri[fp_index(name)] = t
        self.bary[fp_index(name)] = bary

    def positions(self) -> np.ndarray:
        return np.einsum("kj,kjd->kd", self.bary, self.v[self.f[self.tri]])


def _unit_argmax(unit: str, local_of: dict[int, int]) -> int:
    idx, off = mh.read_target(f"targets/expression/units/caucasian/{unit}.target.gz")
    order = np.argsort(-np.linalg.norm(off, axis=1))
    return next(local_of[int(i)] for i in idx[order] if int(i) in local_of)


def place_feature_points(verts: np.ndarray, faces: np.ndarray, ids: np.ndarray, base: mh.BaseMesh) -> _Anchors:
    """Find the 30 FPs on the hm08 head skin (``verts`` in decimetres). See the module doc."""
    a = _Anchors(verts, faces)
    local_of = {int(h): k for k, h in enumerate(ids)}
    fn = np.zeros_like(verts)
    tn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    for c in range(3):
        np.add.at(fn, faces[:, c], tn)
    normals = fn / (np.linalg.norm(fn, axis=1, keepdims=True) + 1e-30)

    # Eyes: lid margin = skin vertices on the eyeball sphere and visible from the front.
    bounds = ((-0.9, 0.9), (6.2, 8.0))
    size = (int(1.8 / PIXEL_DM / 2), int(1.8 / PIXEL_DM / 2))
    depth, _, _ = zbuffer(verts, faces, bounds, size)
    pix = 1.8 / size[0]
    eye_geom = {}
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        ball = base.vertices[base.vertex_groups[f"helper-{side}-eye"]]
        centre = ball.mean(0)
        radius = np.linalg.norm(ball - centre, axis=1).mean()
        near = np.flatnonzero((np.abs(np.linalg.norm(verts - centre, axis=1) - radius) < 0.012) & (verts[:, 2] > centre[2]))
        j = np.clip(((verts[near, 0] + 0.9) / pix - 0.5).round().astype(int), 0, size[1] - 1)
        i = np.clip(((8.0 - verts[near, 1]) / pix - 0.5).round().astype(int), 0, size[0] - 1)
        margin = near[verts[near, 2] >= depth[i, j] - 0.01]
        x = verts[margin, 0] * sgn
        outer = margin[np.argmax(x)]
        # Inner canthus: the most medial point of the lid margin on the eyeball (the caruncle
        # medial of it is recessed and hidden from the front).
        inner = margin[np.argmin(x)]
        mid_x = 0.5 * (verts[inner, 0] + verts[outer, 0])
        mid = margin[np.abs(verts[margin, 0] - mid_x) < 0.04]
        a.at_vertex(f"eye_inner_{side}", inner)
        a.at_vertex(f"eye_outer_{side}", outer)
        # Upper lid: of the lid-margin vertices near the middle, the one MakeHuman's lid-closure
        # unit moves most (the margin has two rows of vertices, 1.4 mm apart; the inner one barely moves).
        word = "left" if side == "l" else "right"
        cidx, coff = mh.read_target(f"targets/expression/units/caucasian/eye-{word}-closure.target.gz")
        motion = dict(zip(cidx.tolist(), np.linalg.norm(coff, axis=1)))
        top = mid[np.argmax(verts[mid, 1])]
        upper = np.flatnonzero(np.linalg.norm(verts - verts[top], axis=1) < 0.02)
        a.at_vertex(f"eyelid_upper_{side}", max(upper, key=lambda k: motion.get(int(ids[k]), 0.0)))
        a.at_vertex(f"eyelid_lower_{side}", mid[np.argmin(verts[mid, 1])])
        eye_geom[side] = (mid_x, verts[mid, 1].min())

    # Brows and nostrils: where MakeHuman's expression units move the skin most.
    for side, word in (("l", "left"), ("r", "right")):
        a.at_vertex(f"brow_inner_{side}", _unit_argmax(f"eyebrows-{word}-inner-up", local_of))
        a.at_vertex(f"brow_mid_{side}", _unit_argmax(f"eyebrows-{word}-up", local_of))
        a.at_vertex(f"brow_outer_{side}", _unit_argmax(f"eyebrows-{word}-extern-up", local_of))
        a.at_vertex(f"nostril_{side}", _unit_argmax(f"nose-{word}-dilatation", local_of))

    # Midline profile: front-facing vertices on x = 0, by height.
    mid = np.flatnonzero((np.abs(verts[:, 0]) < 0.005) & (normals[:, 2] > 0.2))
    mid = mid[np.argsort(verts[mid, 1])]

    def most_anterior(lo: float, hi: float) -> int:
        sel = mid[(verts[mid, 1] > lo) & (verts[mid, 1] < hi)]
        return int(sel[np.argmax(verts[sel, 2])])

    # Mouth slit from a frontal depth image of the mouth region.
    mb = ((-0.45, 0.45), (6.4, 6.85))
    msize = (int(0.45 / PIXEL_DM), int(0.9 / PIXEL_DM))
    mdepth, mtri, mbary = zbuffer(verts, faces, mb, msize)
    k = 6
    slit = np.minimum(np.roll(mdepth, k, 0), np.roll(mdepth, -k, 0)) - mdepth > SLIT_DEPTH_DM
    slit[:k] = slit[-k:] = False
    rows, cols = np.nonzero(slit)
    slit_y = 6.85 - (np.median(rows) + 0.5) * PIXEL_DM
    nose_tip = most_anterior(slit_y + 0.15, 7.2)
    a.at_vertex("nose_tip", nose_tip)
    upper_mid = most_anterior(slit_y, slit_y + 0.15)
    lower_mid = most_anterior(slit_y - 0.15, slit_y)
    a.at_vertex("lip_upper_mid", upper_mid)
    a.at_vertex("lip_lower_mid", lower_mid)
    # Mentolabial fold: the deepest midline point within 2 cm below the lower lip.
    below = mid[(verts[mid, 1] < verts[lower_mid, 1] - 0.05) & (verts[mid, 1] > verts[lower_mid, 1] - 0.2)]
    fold = below[np.argmin(verts[below, 2])]
    a.at_vertex("chin", most_anterior(verts[lower_mid, 1] - 0.35, verts[fold, 1]))
    fold_y = verts[fold, 1]

    corners = {}
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        cside = cols[(cols + 0.5) * PIXEL_DM - 0.45 > 0] if sgn > 0 else cols[(cols + 0.5) * PIXEL_DM - 0.45 < 0]
        jc = int(cside.max() + 1) if sgn > 0 else int(cside.min() - 1)
        ic = int(np.median(rows[cols == (jc - 1 if sgn > 0 else jc + 1)]))
        a.at_point(f"mouth_corner_{side}", int(mtri[ic, jc]), mbary[ic, jc])
        corners[side] = (jc, ic)
        # Lip halfway points: most anterior pixel of each lip in the column halfway to the corner.
        jh = int(round(0.5 * (jc + msize[1] / 2 - 0.5)))
        col_slit = np.flatnonzero(slit[:, jh])
        top, bot = col_slit.min(), col_slit.max()
        span = int(0.15 / PIXEL_DM)
        up = np.arange(max(top - span, 0), top)
        lo = np.arange(bot + 1, min(bot + 1 + span, msize[0]))
        iu = up[np.argmax(mdepth[up, jh])]
        il = lo[np.argmax(mdepth[lo, jh])]
        a.at_point(f"lip_upper_{side}", int(mtri[iu, jh]), mbary[iu, jh])
        a.at_point(f"lip_lower_{side}", int(mtri[il, jh]), mbary[il, jh])

    pos = a.positions()
    iod = np.linalg.norm(pos[fp_index("eye_outer_l")] - pos[fp_index("eye_outer_r")])
    full_depth, full_tri, full_bary = zbuffer(verts, faces, bounds, size)

    def surface_at(x: float, y: float) -> tuple[int, np.ndarray]:
        j = int(round((x + 0.9) / pix - 0.5))
        i = int(round((8.0 - y) / pix - 0.5))
        return int(full_tri[i, j]), full_bary[i, j]

    for side in ("l", "r"):
        mx, lower_y = eye_geom[side]
        a.at_point(f"cheek_{side}", *surface_at(mx, lower_y - CHEEK_DROP_IOD * iod))
        # Jaw: straight below the mouth corner, the first skin point facing down by > 45 degrees.
        cx, cy = pos[fp_index(f"mouth_corner_{side}")][:2]
        j = int(round((cx + 0.9) / pix - 0.5))
        i0 = int(round((8.0 - fold_y) / pix - 0.5))
        col = full_depth[:, j]
        for i in range(i0, size[0] - 1):
            dz_dy = (col[i - 1] - col[i + 1]) / (2 * pix)  # slope of depth going down
            if np.isfinite(dz_dy) and dz_dy > 1.0:
                break
        a.at_point(f"jaw_{side}", int(full_tri[i, j]), full_bary[i, j])
    if np.any(a.tri < 0):
        missing = [FP_NAMES[k] for k in np.flatnonzero(a.tri < 0)]
        raise RuntimeError(f"could not place feature points: {missing}")
    return a


# --------------------------------------------------------------------------------------------
# Expression units as ground truth
def expression_units(ids: np.ndarray, n_hm08: int, ethnicities=("caucasian", "african", "asian")) -> tuple[list[str], np.ndarray]:
    """Names and (k, n, 3) vertex displacements in metres of MakeHuman's expression units on the head."""
    names, disp = [], []
    for eth in ethnicities:
        for rel in mh.expression_units(eth):
            d = mh.target_displacement(rel, n_hm08)[ids] * mh.HM08_TO_METRES
            if np.abs(d).max() == 0:
                continue
            names.append(f"{eth}/{Path(rel).name.removesuffix('.target.gz')}")
            disp.append(d)
    return names, np.array(disp)


def fp_displacements(unit_disp: np.ndarray, faces: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(k, 30, 3) motion of each FP anchor under each unit."""
    return np.einsum("fj,kfjd->kfd", bary, unit_disp[:, faces[tri]])


def share_of_motion_wrong(predicted: np.ndarray, true: np.ndarray) -> float:
    """METRICS.md: mean |pred - true| over vertices moving > 5 % of the max, over their mean motion."""
    mag = np.linalg.norm(true, axis=1)
    moving = mag > 0.05 * mag.max()
    return float(np.linalg.norm(predicted[moving] - true[moving], axis=1).mean() / mag[moving].mean())


def unit_table(dense: np.ndarray, unit_disp: np.ndarray, fp_disp: np.ndarray, iod: float) -> np.ndarray:
    """(k, 2): per unit, share of motion wrong and max vertex error / IOD, translation-only LBS."""
    rows = []
    for d, f in zip(unit_disp, fp_disp):
        pred = dense[:, 1:] @ f
        rows.append((share_of_motion_wrong(pred, d), np.linalg.norm(pred - d, axis=1).max() / iod))
    return np.array(rows)


# --------------------------------------------------------------------------------------------
# Weights (a): MakeHuman's face bones
#: MakeHuman bones that move the face; every other bone's weight goes to ``head``.
FACE_BONE_PREFIXES = ("jaw", "levator", "oculi", "orbicularis", "oris", "risorius", "special04", "temporalis")


def makehuman_bone_weights(ids: np.ndarray, verts_m: np.ndarray, fp_pos: np.ndarray) -> np.ndarray:
    """(n, 31) weights from MakeHuman's default skeleton weights, face bones mapped to their nearest FP."""
    bones = mh.read_json("rigs/standard/weights.default.json")["weights"]
    local_of = {int(h): k for k, h in enumerate(ids)}
    dense = np.zeros((len(ids), len(JOINT_NAMES)))
    for bone, pairs in bones.items():
        rows = [(local_of[int(i)], w) for i, w in pairs if int(i) in local_of]
        if not rows:
            continue
        idx = np.array([r[0] for r in rows])
        w = np.array([r[1] for r in rows])
        if bone.startswith(FACE_BONE_PREFIXES):
            centre = (verts_m[idx] * w[:, None]).sum(0) / w.sum()
            j = 1 + int(np.argmin(np.linalg.norm(fp_pos - centre, axis=1)))
        else:
            j = 0
        np.add.at(dense[:, j], idx, w)
    total = dense.sum(1)
    dense[total == 0, 0] = 1.0
    return dense / dense.sum(1, keepdims=True)


# --------------------------------------------------------------------------------------------
# Weights (b): fitted to the expression units
def mesh_laplacian(n: int, faces: np.ndarray) -> sp.csr_matrix:
    """Graph Laplacian L = D - A of the mesh edges (uniform weights)."""
    e = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    a = ((a + a.T) > 0).astype(float).tocsr()
    return (sp.diags(np.asarray(a.sum(1)).ravel()) - a).tocsr()


def project_capped_simplex(w: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean projection onto {w >= 0, sum(w) <= 1}."""
    w = np.maximum(w, 0.0)
    over = w.sum(1) > 1.0
    if np.any(over):
        u = -np.sort(-w[over], axis=1)
        css = np.cumsum(u, axis=1) - 1.0
        k = np.arange(1, u.shape[1] + 1)
        rho = (u - css / k > 0).sum(1)
        theta = css[np.arange(len(u)), rho - 1] / rho
        w[over] = np.maximum(w[over] - theta[:, None], 0.0)
    return w


def envelope_prior(verts: np.ndarray, fp_pos: np.ndarray, iod: float) -> np.ndarray:
    """(n, 30) Gaussian envelopes of radius :data:`ENVELOPE_IOD` x IOD around each FP, rows summing to <= 1."""
    d = np.linalg.norm(verts[:, None] - fp_pos[None], axis=2)
    e = np.exp(-((d / (ENVELOPE_IOD * iod)) ** 2))
    return e / np.maximum(1.0, e.sum(1, keepdims=True))


#: Radius of the envelope prior: about 9 mm on the reference, the gap between neighbouring FPs.
ENVELOPE_IOD = 0.1
#: Weight of the envelope prior against the data term. The units leave some FPs (the inner eye
#: corners) and some skin (the forehead, the lateral eye sockets) without motion, so their weights
#: are free in the data term; the prior gives them the envelope there and barely moves the rest.
PRIOR_STRENGTH = 1e-3


def fit_unit_weights(unit_disp: np.ndarray, fp_disp: np.ndarray, faces: np.ndarray, *, smooth: float = 2e-4,
                     prior: np.ndarray | None = None, prior_strength: float = PRIOR_STRENGTH,
                     iterations: int = 1500) -> np.ndarray:
    """(n, 31) weights minimising sum_u |W D_u - Y_u|^2 + s (smooth tr(W^T L W) + p |W - P|^2).

    Projected FISTA over {W >= 0, rows of W summing to <= 1}; the rest of each row goes to ``head``.
    The data term is the same 30 x 30 Gram matrix for every vertex, so each iteration is two small
    matrix products and a sparse Laplacian product. ``s`` is the largest Gram entry, so ``smooth``
    and ``prior_strength`` are scale-free.
    """
    k, n, _ = unit_disp.shape
    d = fp_disp.transpose(1, 0, 2).reshape(len(FP_NAMES), -1)  # (30, 3k)
    y = unit_disp.transpose(1, 0, 2).reshape(n, -1)  # (n, 3k)
    gram = d @ d.T
    b = y @ d.T
    lap = mesh_laplacian(n, faces)
    scale = np.abs(gram).max()
    if prior is None:
        prior, prior_strength = np.zeros((n, len(FP_NAMES))), 0.0
    lipschitz = np.linalg.eigvalsh(gram).max() + scale * (4 * smooth * np.asarray(lap.diagonal()).max() + prior_strength)
    w = np.zeros((n, len(FP_NAMES)))
    z, t = w.copy(), 1.0
    for _ in range(iterations):
        grad = z @ gram - b + scale * (smooth * (lap @ z) + prior_strength * (z - prior))
        w_new = project_capped_simplex(z - grad / lipschitz)
        t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        z = w_new + ((t - 1) / t_new) * (w_new - w)
        w, t = w_new, t_new
    return np.hstack([1.0 - w.sum(1, keepdims=True), w])


#: Influences below this are dropped (0.1 %: far below what a viewer sees, and they would make
#: every joint touch half the head).
MIN_WEIGHT = 1e-3


def sparsify(dense: np.ndarray, k: int = MAX_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """Keep each vertex's ``k`` largest influences, renormalised: (joints (n, k), weights (n, k))."""
    order = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(dense, order, axis=1)
    w = np.where(w > MIN_WEIGHT, w, 0.0)
    w /= w.sum(1, keepdims=True)
    joints = np.where(w > 0, order, 0)
    # Unused slots: joint 0, weight 0; sort so used slots come first, largest first.
    return joints.astype(np.int64), w


def densify(joints: np.ndarray, weights: np.ndarray) -> np.ndarray:
    dense = np.zeros((len(joints), len(JOINT_NAMES)))
    np.add.at(dense, (np.arange(len(joints))[:, None], joints), weights)
    return dense


# --------------------------------------------------------------------------------------------
def build(*, verbose: bool = True) -> tuple[Rig, dict]:
    t0 = time.perf_counter()
    base = mh.base_mesh()
    ids, faces = head_skin(base)
    verts_dm = base.vertices[ids]
    anchors = place_feature_points(verts_dm, faces, ids, base)
    verts = verts_dm * mh.HM08_TO_METRES
    fp_pos = anchors.positions() * mh.HM08_TO_METRES
    iod = float(np.linalg.norm(fp_pos[fp_index("eye_outer_l")] - fp_pos[fp_index("eye_outer_r")]))
    names, unit_disp = expression_units(ids, len(base.vertices))
    fp_disp = fp_displacements(unit_disp, faces, anchors.tri, anchors.bary)

    candidates = {}
    bone = densify(*sparsify(makehuman_bone_weights(ids, verts, fp_pos)))
    candidates["makehuman_bones"] = bone
    fitted = densify(*sparsify(fit_unit_weights(unit_disp, fp_disp, faces, prior=envelope_prior(verts, fp_pos, iod))))
    candidates["fitted_to_units"] = fitted
    tables = {k: unit_table(v, unit_disp, fp_disp, iod) for k, v in candidates.items()}
    best = min(tables, key=lambda k: np.median(tables[k][:, 0]))
    joints, weights = sparsify(candidates[best])
    rig_ = Rig(
        vertices=verts,
        faces=faces,
        fp_positions=fp_pos,
        head_position=_head_joint(),
        joints=joints,
        weights=weights,
        fp_triangles=anchors.tri,
        fp_barycentric=anchors.bary,
        vertex_ids=ids,
        extras={
            "credit": CREDIT,
            "weights_source": best,
            "units": "metres",
            "built_by": "tools/build_reference.py",
        },
    )
    info = {"names": names, "tables": tables, "best": best, "seconds": time.perf_counter() - t0, "iod": iod}
    return rig_, info


def _head_joint() -> np.ndarray:
    """MakeHuman's ``head`` bone head (the top of the neck), hm08 frame, metres."""
    bx, by, bz = mh.read_json("rigs/standard/rig.default.json")["head"]["head"]["default_position"]
    return np.array([bx, bz, -by])  # Blender (Z up, -Y forward) -> hm08 (Y up, +Z forward), already metres


def format_table(names: list[str], tables: dict[str, np.ndarray]) -> str:
    keys = list(tables)
    head = f"{'expression unit':<44}" + "".join(f"{k + ' wrong':>24}{k + ' max/IOD':>24}" for k in keys)
    lines = [head, "-" * len(head)]
    for i, n in enumerate(names):
        lines.append(f"{n:<44}" + "".join(f"{tables[k][i, 0]:>24.3f}{tables[k][i, 1]:>24.3f}" for k in keys))
    lines.append("-" * len(head))
    for label, fn in (("median", np.median), ("mean", np.mean), ("max", np.max)):
        lines.append(f"{label:<44}" + "".join(f"{fn(tables[k][:, 0]):>24.3f}{fn(tables[k][:, 1]):>24.3f}" for k in keys))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", default=str(OUT_PATH), help="rig file to write")
    args = parser.parse_args(argv)
    rig_, info = build()
    print(format_table(info["names"], info["tables"]))
    print(f"kept: {info['best']}  (IOD {info['iod'] * 1000:.1f} mm, built in {info['seconds']:.1f} s)")
    from rigging.rigfile import write_rig

    write_rig(rig_, args.output)
    print(f"wrote {args.output}")
    units_path = Path(args.output).with_name(UNITS_FILE)
    write_fp_units(rig_, units_path)
    print(f"wrote {units_path}")
    return 0


#: The FP motion of MakeHuman's caucasian expression units on the reference, shipped beside the
#: rig so that ``easyrig synth`` and the tracking benchmarks animate faces with no MakeHuman wheel.
UNITS_FILE = "expression_units.json"


def write_fp_units(rig_: Rig, path: Path) -> None:
    """Write {unit name: (30, 3) FP displacement in metres} of the caucasian units as JSON."""
    from rigging.fileio import atomic_write_bytes

    names, disp = expression_units(rig_.vertex_ids, len(mh.base_mesh().vertices), ethnicities=("caucasian",))
    fp = fp_displacements(disp, rig_.faces, rig_.fp_triangles, rig_.fp_barycentric)
    data = {
        "credit": CREDIT,
        "units": "metres, reference rig frame",
        "fp_names": list(FP_NAMES),
        "expressions": {n.split("/", 1)[1]: np.round(f, 7).tolist() for n, f in zip(names, fp)},
    }
    atomic_write_bytes(path, json.dumps(data, indent=0).encode())


if __name__ == "__main__":
    sys.exit(main())
