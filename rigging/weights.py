"""Weight transfer (paper section 6.2): inverse distance weighting from the source triangle each
target vertex lands on, lip conflicts resolved by geodesic distance, a smooth blend into ``head`` at
the crop border, and rigid parts (eyeballs, teeth, hair cards) bound to one joint each.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra

from rigging.geometry import closest_point_on_triangles
from rigging.rig import FP_NAMES, LOWER_LIP_FPS, MAX_INFLUENCES, UPPER_LIP_FPS, fp_index

#: Weights fade into ``head`` between these distances to the nearest landmark (fraction of the
#: IOD), so the crop border leaves no seam when the face moves.
BLEND_START_IOD = 0.75
BLEND_END_IOD = 1.0

#: Joint index of each lip FP and of its counterpart on the other lip (mid <-> mid, l <-> l, r <-> r).
_UPPER = np.array([fp_index(n) + 1 for n in UPPER_LIP_FPS])
_LOWER = np.array([fp_index(n) + 1 for n in LOWER_LIP_FPS])


#: A rigid part follows an FP only if its centre lies within this distance of it (fraction of the
#: IOD); otherwise it follows ``head``.
RIGID_FP_RADIUS_IOD = 0.35


def idw_weights(src_vertices: np.ndarray, src_faces: np.ndarray, src_dense: np.ndarray, tri: np.ndarray,
                point: np.ndarray) -> np.ndarray:
    """Dense (k, J) weights of points on source triangles by inverse distance weighting of the
    triangle's three vertices (paper 6.2: w_i proportional to 1 / |V_i - P|)."""
    f = src_faces[tri]
    d = np.linalg.norm(src_vertices[f] - point[:, None, :], axis=2)
    exact = d < 1e-12
    inv = 1.0 / np.maximum(d, 1e-12)
    inv = np.where(exact.any(1, keepdims=True), exact.astype(np.float64), inv)
    c = inv / inv.sum(1, keepdims=True)
    return np.einsum("kt,ktj->kj", c, src_dense[f])


def barycentric_weights(src_vertices: np.ndarray, src_faces: np.ndarray, src_dense: np.ndarray, tri: np.ndarray,
                        point: np.ndarray) -> np.ndarray:
    """Dense (k, J) weights of points on source triangles by linear (barycentric) interpolation of
    the triangle's three vertices: the source's own piecewise-linear weight field, exact at its
    vertices (beyond the paper, whose IDW, :func:`idw_weights`, a tenth of an edge from a vertex
    still gives the other two vertices a sixth of the weight). Points off their triangle (projection
    round-off) take the coordinates of their closest point on it."""
    f = src_faces[tri]
    _, coef = closest_point_on_triangles(point, *(src_vertices[f[:, i]] for i in range(3)))
    return np.einsum("kt,ktj->kj", coef, src_dense[f])


#: How the full method interpolates the source triangle's weights (:func:`transfer_weights`):
#: ``"barycentric"``, measured better than the paper's IDW on 100 dev targets (20 seeds x 5
#: variants: weight error 0.049 -> 0.047, deformation ratio 1.37 -> 1.34; IDW with squared
#: distances 0.045 and 1.36), and on 240 fresh targets (40 seeds x 6 variants: 0.054 -> 0.052,
#: 1.40 -> 1.38, FPs and lip bleed unchanged); the paper method keeps ``"idw"``.
FULL_INTERPOLATION = "barycentric"


def keep_largest(dense: np.ndarray, k: int = MAX_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest influences per row, renormalised: (joints (n, k) int64, weights (n, k))."""
    if dense.shape[1] > k:
        part = np.argpartition(-dense, k - 1, axis=1)[:, :k]
        # Largest first, ties by joint index (as a stable sort of the whole row would give).
        sub = np.take_along_axis(dense, part, 1)
        o = np.lexsort((part, -sub), axis=-1)
        order = np.take_along_axis(part, o, 1)
    else:
        order = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(dense, order, 1)
    w = np.clip(w, 0.0, None)
    s = w.sum(1, keepdims=True)
    empty = s[:, 0] <= 0
    w = np.divide(w, s, out=np.zeros_like(w), where=s > 0)
    order = np.where(empty[:, None], 0, order)
    w[empty, 0] = 1.0
    return order.astype(np.int64), w


#: Lip sides by geodesic distance on the target (fractions of the IOD): a vertex is on the upper lip
#: when ``g_upper - g_lower < LIP_UPPER_MARGIN_IOD`` (nearest upper-lip FP minus nearest lower-lip FP),
#: on the lower lip when it exceeds
#: ``LIP_LOWER_MARGIN_IOD``, and in between (behind the mouth corners, inside the slit) on the side
#: that already holds more lip weight. Measured on the reference: every vertex the reference gives
#: mostly lower-lip weight has g_upper - g_lower > 0.03 IOD, and 139 of 150 beyond 0.1 IOD do.
LIP_UPPER_MARGIN_IOD = 0.03
LIP_LOWER_MARGIN_IOD = 0.1
#: Where the geodesics do not decide, a vertex up to this far (IOD) beyond the lip line's ends takes
#: the lip on its side of the line (the line held flat past its ends). Measured on 156 dev targets
#: (12 seeds x 13 variants): lip bleed 315 -> 187 vertices; letting the line overrule the geodesics
#: everywhere gave 1033 (inner lip surfaces cross the frontal line). 0.08 -> 0.05 on 720 fresh
#: targets (seeds 15500-15539, 15700-15739 and the bench's 12000-12039, 6 variants each): lip bleed
#: 85 -> 83 and 98 -> 96 on the third and fourth sets (seed15717's base and bust: a cheek vertex
#: 0.06 IOD past the mouth corner, on the held line, put on the lower lip; its truth is 0.25 upper
#: lip), unchanged on the others (106, 94, 186); FP errors the same, weight errors -0.0001 or the
#: same.
LIP_LINE_PAD_IOD = 0.05
#: Within the lip line's span (and its pad), the geodesics put a vertex on the upper lip only when
#: it is nearer the upper lip's FPs by this much (IOD; elsewhere :data:`LIP_UPPER_MARGIN_IOD`):
#: past the corners, where both lips are about equally far, the line's side decides. Measured on
#: 120 fresh targets (seeds 9200-9219 x 6 variants): lip bleed 95 -> 75, the 11 vertices of the
#: unremeshed variants (base, crops, shoulders: lower-lip vertices just past a corner) -> 0.
LIP_SPAN_UPPER_MARGIN_IOD = -0.03
#: ... and one whose normal's vertical component exceeds this (up: lower lip; down: upper lip) takes
#: the lip its surface faces from. Measured on 104 other dev targets (8 seeds x 13 variants): lip
#: bleed 331 (geodesics) -> 191 (line) -> 175 (line and normals).
LIP_CONTACT_NY = 0.7
#: At the lip line itself (within this height, IOD) the surface's facing decides even where the
#: geodesics do (any |ny| > 0.3): a remesher welds touching lips there, so paths cross the slit.
#: Measured on 80 dev targets (20 seeds x base, decimated, re-tessellated, face mask): lip bleed
#: 96 -> 81 (decimated 59 -> 47; at base and face-mask vertices there the facing is always right);
#: on 240 fresh targets (40 seeds x 6 variants) 238 -> 212, FPs unchanged.
LIP_SLIT_DY_IOD = 0.015
LIP_SLIT_NY = 0.3
#: ... unless the geodesics decide by more than this (IOD, |g_upper - g_lower|): an open slit's
#: lips are separate sheets, and a smoothing subdivision bends the upper lip's last rows to face
#: up (seed13035/subdivided_100k: 32 upper-lip vertices bled, geodesics -0.15 to -0.24 IOD for
#: the upper lip). On 60 fresh targets (seeds 13040-13059 x decimated, re-tessellated,
#: subdivided): lip bleed 110 -> 98 (0.15), 95 (0.1, one more on a decimated face), 96 (0.07).
LIP_SLIT_GEO_IOD = 0.15
#: Each lip FP's geodesics start at the nearest vertex on its own side of the lip line by at least
#: this much (IOD), on a front-facing surface, if one is within :data:`LIP_SEED_MAX_IOD` of it: an
#: FP a little off (at the slit) would otherwise start them on the other lip. Fixed the two
#: unremeshed targets that bled on 240 fresh ones (seeds 7000-7039: seed7034/base, 4 vertices, its
#: lower-lip FPs 7 % IOD high; seed7017/face_mask, 6); lip bleed on 120 other fresh targets
#: (9100-9119 x 6 variants) unchanged at 80, all at remeshed slits.
LIP_SEED_DY_IOD = 0.02
LIP_SEED_MAX_IOD = 0.1
#: ... on a front-facing surface alone where no lip line was found: a 1-year-old's upper lip may
#: overhang the lower one (seed12000 at age 0: 0.16 IOD in front of it, no crease in the front
#: view), and its transferred lower-lip FP lay nearest a vertex of the upper lip's underside,
#: from which the lower lip's paths started (21 upper-lip vertices bled). Measured against the
#: nearest vertex: the bench's 1-year-olds (seeds 12000-12019 x 6 variants) lip bleed 232 -> 149,
#: fresh ones (18720-18739 x 4) 344 -> 325; the bench's 240 adult targets 184 -> 181; 180 fresh
#: adult targets (18760-18789) the same; FP errors the same (the weights' last step). Seeds that
#: must also face up or down as their lip does (normal's y over -0.5 for the lower lip, under 0.5
#: for the upper) measured worse (154 and 182).
LIP_SEED_WITHOUT_LINE = True
#: The geodesic search covers the target vertices within this distance (IOD) of the lip FPs.
LIP_REGION_IOD = 0.6


def lip_sides(vertices: np.ndarray, faces: np.ndarray, fp_positions: np.ndarray, iod: float, *,
              region_iod: float = LIP_REGION_IOD, lip_line: np.ndarray | None = None,
              normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodesic distances from the upper and from the lower lip FPs on the target's mouth region.

    Returns (vertex ids (k,), g_upper (k,), g_lower (k,)): the vertices within ``region_iod`` of a
    lip FP (straight-line) that the faces reach, with their shortest-path distances (along edges,
    inside the region) to the nearest upper-lip FP and to the nearest lower-lip FP, in IODs; inf where
    unreachable. The lips are separated by the mouth slit, so the paths between them go round the
    corners.

    With ``lip_line`` ((k, 2) as in :func:`resolve_lip_conflicts`), each FP's paths start on its
    own lip's side of the line (:data:`LIP_SEED_DY_IOD`; front-facing where ``normals`` are given).
    """
    from rigging.kdtree import KDTree

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    lips = fp_positions[np.r_[_UPPER, _LOWER] - 1]
    centre = lips.mean(0)
    reach = np.linalg.norm(lips - centre, axis=1).max() + region_iod * iod
    near = np.flatnonzero(((v - centre) ** 2).sum(1) < reach * reach)
    if len(near):
        d, _ = KDTree(lips).query(v[near], distance_upper_bound=region_iod * iod)
        near = near[np.isfinite(d)]
    local = np.full(len(v), -1, dtype=np.int64)
    local[near] = np.arange(len(near))
    lf = local[f]
    lf = lf[(lf >= 0).all(1)]
    gu = np.full(len(near), np.inf)
    gl = np.full(len(near), np.inf)
    if len(lf) == 0:
        return near, gu, gl
    g = _local_edge_graph(v[near], lf)
    reached = np.unique(lf)
    vr = v[near][reached]
    _, nn = KDTree(vr).query(lips)
    src = reached[nn]
    k = len(_UPPER)
    has_line = lip_line is not None and len(lip_line) >= 2 and LIP_SEED_DY_IOD > 0
    if has_line or (normals is not None and LIP_SEED_WITHOUT_LINE):
        # Seed each lip's paths on its own side of the lip line (where one was found), on a
        # front-facing surface: an FP a little off (at the slit) would otherwise start the other
        # lip's paths.
        dy = vr[:, 1] - np.interp(vr[:, 0], lip_line[:, 0], lip_line[:, 1]) if has_line else None
        nr = None if normals is None else np.asarray(normals)[near][reached]
        front = np.ones(len(vr), bool) if nr is None else nr[:, 2] > 0.3
        for i in range(len(lips)):
            ok = front.copy()
            if has_line:
                ok &= (dy > LIP_SEED_DY_IOD * iod) if i < k else (dy < -LIP_SEED_DY_IOD * iod)
            if ok.any():
                cand = np.flatnonzero(ok)
                j = cand[np.argmin(((vr[cand] - lips[i]) ** 2).sum(1))]
                if np.linalg.norm(vr[j] - lips[i]) < LIP_SEED_MAX_IOD * iod:
                    src[i] = reached[j]
    su, sl = src[:k], src[k:]
    gu = dijkstra(g, directed=False, indices=su, limit=2 * region_iod * iod, min_only=True)
    gl = dijkstra(g, directed=False, indices=sl, limit=2 * region_iod * iod, min_only=True)
    return near, gu / iod, gl / iod


def _local_edge_graph(v: np.ndarray, f: np.ndarray):
    """Symmetric sparse graph of the edges of ``f`` (each once) weighted by their length."""
    import scipy.sparse as sp

    n = len(v)
    e = np.sort(np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    key = np.unique(e[:, 0] * n + e[:, 1])
    a, b = key // n, key % n
    w = np.linalg.norm(v[a] - v[b], axis=1) + 1e-12
    return sp.csr_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n, n))


def resolve_lip_conflicts(dense: np.ndarray, vertices: np.ndarray, faces: np.ndarray, fp_positions: np.ndarray,
                          subset: np.ndarray, iod: float, *, rows: np.ndarray | None = None,
                          lip_line: np.ndarray | None = None, normals: np.ndarray | None = None
                          ) -> tuple[np.ndarray, int]:
    """Give each mouth vertex one lip (paper 6.2, by geodesic distance on the target).

    Every vertex of ``subset`` holding weight from a lip FP is put on the upper or the lower lip
    (:func:`lip_sides`, margins :data:`LIP_UPPER_MARGIN_IOD`, :data:`LIP_LOWER_MARGIN_IOD`); the
    other lip's influences move to their counterparts on its own lip (mid <-> mid, l <-> l, r <-> r:
    the paper's swap), so the vertex keeps its total lip weight and holds none from the other lip.

    ``rows`` (optional, (len(dense),)): the target vertex of each row of ``dense`` when ``dense``
    holds only some vertices' weights (default: row i is vertex i).

    ``lip_line`` (optional, (k, 2) x, y from left to right, in the frame of ``vertices``, face
    looking down +Z): the lip line found on the target (:func:`rigging.features.lock_mouth_features`).
    Where the geodesics do not decide, a vertex between its ends (:data:`LIP_LINE_PAD_IOD`) is on
    the lip on its side of the line instead of the side holding more weight (beyond the paper).
    With ``normals`` (the target's unit vertex normals, (n, 3)) too, such a vertex on a surface
    facing up or down (:data:`LIP_CONTACT_NY`) is on the lower or the upper lip: inside the slit
    the lips' contact surfaces face each other; at the line itself (:data:`LIP_SLIT_DY_IOD`) the
    facing decides even where the geodesics do (a remesher's welded lips).

    Returns the corrected dense weights and the number of vertices changed.
    """
    lip_joints = np.r_[_UPPER, _LOWER]
    subset = np.asarray(subset, dtype=np.int64)
    vertex_of = np.arange(len(dense)) if rows is None else np.asarray(rows, dtype=np.int64)
    touched = subset[(dense[subset][:, lip_joints] > 0).any(1)]
    if len(touched) == 0:
        return dense, 0
    w = dense[touched].copy()
    wu, wl = w[:, _UPPER].sum(1), w[:, _LOWER].sum(1)
    near, gu, gl = lip_sides(vertices, faces, fp_positions, iod, lip_line=lip_line, normals=normals)
    pos = np.full(len(vertices), -1, dtype=np.int64)
    pos[near] = np.arange(len(near))
    upper = wu >= wl  # where the geodesics do not decide: the side holding more lip weight
    p = pos[vertex_of[touched]]
    has = p >= 0
    diff = np.full(len(touched), np.nan)
    with np.errstate(invalid="ignore"):
        diff[has] = gu[p[has]] - gl[p[has]]  # inf - inf is nan: undecided
        geo_upper, geo_lower = diff < LIP_UPPER_MARGIN_IOD, diff > LIP_LOWER_MARGIN_IOD
    has_line = lip_line is not None and len(lip_line) >= 2
    if has_line:
        x, y = vertices[vertex_of[touched], 0], vertices[vertex_of[touched], 1]
        dy = y - np.interp(x, lip_line[:, 0], lip_line[:, 1])
        pad = LIP_LINE_PAD_IOD * iod
        inspan = (x >= lip_line[0, 0] - pad) & (x <= lip_line[-1, 0] + pad)
        with np.errstate(invalid="ignore"):
            geo_upper &= ~inspan | (diff < LIP_SPAN_UPPER_MARGIN_IOD)
    upper = np.where(geo_upper, True, upper)
    upper = np.where(geo_lower, False, upper)
    if has_line:
        by_line = ~(geo_upper | geo_lower) & inspan
        upper = np.where(by_line, dy > 0, upper)
        if normals is not None:
            ny = np.asarray(normals)[vertex_of[touched], 1]
            contact = by_line & (np.abs(ny) > LIP_CONTACT_NY)
            upper = np.where(contact, ny < 0, upper)
            slit = inspan & (np.abs(dy) < LIP_SLIT_DY_IOD * iod) & (np.abs(ny) > LIP_SLIT_NY)
            with np.errstate(invalid="ignore"):
                slit &= ~(np.abs(diff) > LIP_SLIT_GEO_IOD)
            upper = np.where(slit, ny < 0, upper)
    before = w.copy()
    wu_new = np.where(upper[:, None], w[:, _UPPER] + w[:, _LOWER], 0.0)
    wl_new = np.where(upper[:, None], 0.0, w[:, _UPPER] + w[:, _LOWER])
    w[:, _UPPER] = wu_new
    w[:, _LOWER] = wl_new
    changed = int((np.abs(w - before).sum(1) > 1e-9).sum())
    out = dense.copy()
    out[touched] = w
    return out, changed


def blend_to_head(dense: np.ndarray, distance_iod: np.ndarray, *, start: float = BLEND_START_IOD,
                  end: float = BLEND_END_IOD) -> np.ndarray:
    """Fade FP influences into ``head`` (column 0) between ``start`` and ``end`` (smoothstep)."""
    t = np.clip((distance_iod - start) / max(end - start, 1e-9), 0.0, 1.0)
    keep = 1.0 - t * t * (3 - 2 * t)
    out = dense * keep[:, None]
    out[:, 0] += 1.0 - out.sum(1)
    return out


def transfer_weights(src_vertices: np.ndarray, src_faces: np.ndarray, src_dense: np.ndarray, tri: np.ndarray,
                     point: np.ndarray, subset: np.ndarray, distance_iod: np.ndarray, vertices: np.ndarray,
                     faces: np.ndarray, fp_positions: np.ndarray, iod: float, *, k: int = MAX_INFLUENCES,
                     lip_line: np.ndarray | None = None, normals: np.ndarray | None = None,
                     interpolation: str = "idw") -> tuple[np.ndarray, np.ndarray, int]:
    """The whole of paper 6.2 for the target's face vertices ``subset`` (k,), the rest on ``head``.

    IDW from the source triangles ``tri`` at ``point`` (:func:`idw_weights`; or
    ``interpolation="barycentric"``, :func:`barycentric_weights`), lip conflicts
    (:func:`resolve_lip_conflicts`), the fade into ``head`` by ``distance_iod`` (n,)
    (:func:`blend_to_head`) and the ``k`` largest influences (:func:`keep_largest`). Works on the
    subset's rows only, so the cost follows the face, not the whole mesh.

    ``lip_line`` and ``normals`` (optional) go to :func:`resolve_lip_conflicts`.

    Returns (joints (n, k) int64, weights (n, k) float64, vertices changed by the lip rule).
    """
    n = len(vertices)
    subset = np.asarray(subset, dtype=np.int64)
    joints = np.zeros((n, k), dtype=np.int64)
    weights = np.zeros((n, k))
    weights[:, 0] = 1.0
    if len(subset) == 0:
        return joints, weights, 0
    if interpolation not in ("idw", "barycentric"):
        raise ValueError(f"interpolation must be 'idw' or 'barycentric'; got {interpolation!r}")
    interp = idw_weights if interpolation == "idw" else barycentric_weights
    w = interp(src_vertices, src_faces, src_dense, tri, point)
    w, n_lip = resolve_lip_conflicts(w, vertices, faces, fp_positions, np.arange(len(subset)), iod, rows=subset,
                                     lip_line=lip_line, normals=normals)
    w = blend_to_head(w, np.asarray(distance_iod)[subset])
    joints[subset], weights[subset] = keep_largest(w, k)
    return joints, weights, n_lip


#: A rigid part whose nearest FP is one of the eye's (lids, corners) follows the upper lid if it is
#: that lid's and lies within EYE_CARRY_IOD of it (an eyelash card at its margin: MakeHuman's upper
#: lashes lie 0.03 IOD from the lid's FP), else the head: an eyeball (its centre about 0.15 IOD
#: behind the lids, 0.17-0.19 from their FPs) does not slide with a corner when the face squints,
#: and the lower lashes, which MakeHuman's expression units hardly move, do not follow the lower
#: lid. Measured against those units on 6 faces (seeds 15980-15985) with MakeHuman's helper
#: geometry: the upper lashes' error 0.99 -> 0.52 of their motion; the lower lashes' 1.00 either way.
EYE_CARRY_IOD = 0.06
_EYE_FPS = frozenset(n for n in FP_NAMES if n.startswith(("eyelid_", "eye_inner_", "eye_outer_")))
_UPPER_LIDS = frozenset(n for n in FP_NAMES if n.startswith("eyelid_upper_"))
#: A part inside the mouth (its centre behind the lips by more than MOUTH_DEPTH_IOD, within the
#: mouth's width and MOUTH_REACH_IOD of its line, in the reference frame: +Y up, +Z out of the
#: face) follows the jaw (``chin``) if it is an arch (its centre farther than MOUTH_ARCH_IOD from
#: its own vertices) whose centre lies below the mouth line, else the head: the lower teeth open
#: with the mouth; the upper teeth stay with the skull, and so does the tongue (a solid part:
#: MakeHuman's units move it little). MakeHuman's helpers in the rig's frame, 6 faces: upper teeth
#: +0.11 to +0.18 IOD above the mouth line, lower teeth -0.03 to -0.08, tongue -0.03 to +0.04 (so
#: its height does not tell it from the lower teeth), all 0.34-0.43 behind the lips; the teeth's
#: centres lie 0.18-0.22 IOD from their vertices, the tongue's 0.02-0.04. Before, all of them were
#: beyond RIGID_FP_RADIUS_IOD of every FP and followed the head: the lower teeth's error against
#: MakeHuman's units 0.89 of their motion, 0.69 following the chin (seeds 15980-15985).
MOUTH_DEPTH_IOD = 0.1
MOUTH_REACH_IOD = 0.35
MOUTH_ARCH_IOD = 0.1


def rigid_part_joint(center: np.ndarray, fp_positions: np.ndarray, iod: float,
                     points: np.ndarray | None = None) -> int:
    """Joint index a rigid part follows, from its centre (in the reference frame: +Y up, +Z out of
    the face) and its vertices ``points`` (default: the centre alone): inside the mouth, the jaw
    (``chin``) for an arch below the mouth line (the lower teeth) and ``head`` otherwise (upper
    teeth, tongue); at the eye, the upper lid for a part at its margin (:data:`EYE_CARRY_IOD`:
    eyelashes) and ``head`` otherwise (eyeballs); else the nearest FP within
    :data:`RIGID_FP_RADIUS_IOD` of its centre, else ``head`` (0)."""
    c = np.asarray(center, dtype=np.float64)
    fp = np.asarray(fp_positions, dtype=np.float64)
    corners = fp[[fp_index("mouth_corner_l"), fp_index("mouth_corner_r")]]
    mouth = fp[[fp_index(n) for n in ("mouth_corner_l", "mouth_corner_r", "lip_upper_mid", "lip_lower_mid")]].mean(0)
    half_width = 0.5 * abs(corners[0, 0] - corners[1, 0])
    rel = (c - mouth) / iod
    if (rel[2] < -MOUTH_DEPTH_IOD and abs(c[0] - mouth[0]) < half_width + 0.1 * iod
            and abs(rel[1]) < MOUTH_REACH_IOD):
        pts = c[None] if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 3)
        hollow = np.sqrt(((pts - c) ** 2).sum(1).min()) > MOUTH_ARCH_IOD * iod
        return fp_index("chin") + 1 if rel[1] < 0 and hollow else 0
    d = np.linalg.norm(fp - c, axis=1)
    k = int(np.argmin(d))
    if FP_NAMES[k] in _EYE_FPS:
        return k + 1 if FP_NAMES[k] in _UPPER_LIDS and d[k] < EYE_CARRY_IOD * iod else 0
    return k + 1 if d[k] < RIGID_FP_RADIUS_IOD * iod else 0


__all__ = ["idw_weights", "barycentric_weights", "keep_largest", "lip_sides", "resolve_lip_conflicts", "transfer_weights", "blend_to_head", "rigid_part_joint", "FP_NAMES"]
