"""Development target faces: hm08 morphed by random MakeHuman shape targets, cropped, remeshed, moved.

A stand-in for ``tools/evalfaces.py`` while it is being written; the benchmark uses that when it
exists. Ground truth: the reference's FP anchors evaluated on the morphed hm08 and carried through
the similarity; remeshes keep the surface, so the 3D FP positions stay valid.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigging.rig import Rig

CATEGORIES = ("head", "nose", "mouth", "eyes", "chin", "cheek", "forehead", "eyebrows")


@dataclass
class DevFace:
    vertices: np.ndarray
    faces: np.ndarray
    fp: np.ndarray          # (30, 3) true FPs in the face's frame
    iod: float
    name: str
    hm08_ids: np.ndarray | None  # per vertex hm08 index when topology is kept, else None
    to_frame: tuple          # (scale, R, t): face = scale * R @ metres + t


def _morph(rng) -> np.ndarray:
    from tools import makehuman as mh

    base = mh.base_mesh()
    n = len(base.vertices)
    d = np.zeros((n, 3))
    for cat in CATEGORIES:
        files = mh.list_files(f"targets/{cat}/")
        for f in rng.choice(files, size=min(len(files), 3 if cat != "head" else 2), replace=False):
            d += mh.target_displacement(f, n, float(rng.uniform(0.0, 1.0)))
    macro = [f for f in mh.list_files("targets/macrodetails/") if f.count("/") == 2 and "-" in f.split("/")[-1]]
    m = rng.choice(macro)
    d += mh.target_displacement(m, n, float(rng.uniform(0.3, 1.0)))
    return base.vertices + d


def _body_tris():
    from tools import makehuman as mh

    b = mh.base_mesh()
    return np.array([(f[0], f[k], f[k + 1]) for f in b.group_faces("body") for k in range(1, len(f) - 1)])


def _rot(yaw, pitch, roll):
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return ry @ rx @ rz


def make_face(reference: Rig, seed: int, *, crop: str = "head", remesh: str = "none",
              units: float = 1.0, max_angle_deg: float = 0.0, target_faces: int = 5000) -> DevFace:
    """One morphed face.

    crop : 'head' (the reference's neck cut), 'shoulders', 'face'
    remesh : 'none', 'subdivide', 'decimate'
    units : metres -> face units (1000 for mm)
    """
    rng = np.random.default_rng(seed)
    mv = _morph(rng) * 0.1  # metres
    ids = reference.vertex_ids
    fp = _anchor_fp(reference, mv[ids])
    tris = _body_tris()
    basev = None
    from tools import makehuman as mh

    basev = mh.base_mesh().vertices
    if crop == "head":
        keep = (basev[tris][:, :, 1] > 5.9).all(1)
    elif crop == "shoulders":
        keep = (basev[tris][:, :, 1] > 4.6).all(1) & (np.abs(basev[tris][:, :, 0]) < 2.5).all(1)
    elif crop == "face":
        nose = basev[ids][reference.faces[reference.fp_triangles[14]][0]]
        d = np.linalg.norm(basev[tris] - nose, axis=2).max(1)
        keep = (d < 1.25) & (basev[tris][:, :, 2] > 0.5).all(1)
    else:
        raise ValueError(crop)
    t = tris[keep]
    used, inv = np.unique(t, return_inverse=True)
    v = mv[used]
    f = inv.reshape(-1, 3)
    hm = used
    if remesh == "subdivide":
        import trimesh

        v, f = trimesh.remesh.subdivide(v, f)
        hm = None
    elif remesh == "decimate":
        import fast_simplification

        v, f = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32),
                                            target_reduction=max(0.0, 1 - target_faces / len(f)))
        v = v.astype(np.float64)
        f = f.astype(np.int64)
        hm = None
    ang = np.radians(max_angle_deg)
    r = _rot(rng.uniform(-ang, ang), rng.uniform(-ang, ang), rng.uniform(-ang, ang) * 0.5) if ang else np.eye(3)
    tr = rng.uniform(-1, 1, 3) * units * 0.5
    v = units * v @ r.T + tr
    fp = units * fp @ r.T + tr
    iod = float(np.linalg.norm(fp[8] - fp[9]))
    return DevFace(v, f, fp, iod, f"s{seed}-{crop}-{remesh}-u{units:g}-a{max_angle_deg:g}", hm, (units, r, tr))


def _anchor_fp(reference: Rig, ref_vertices: np.ndarray) -> np.ndarray:
    f = reference.faces[reference.fp_triangles]
    b = reference.fp_barycentric
    return (b[:, :, None] * ref_vertices[f]).sum(1)
