"""Mesh input and output: load, validate and clean the user's triangle mesh (pipeline step 1).

Every output of easyrig maps back to the user's mesh vertex by vertex, so loading keeps the file's
vertex order and never merges, splits or drops vertices (unreferenced vertices stay). Faces are
triangulated, and degenerate and duplicate triangles are dropped.

OBJ is parsed here: trimesh's OBJ loader splits vertices at UV and normal seams (and with
``maintain_order`` mixes up per-vertex UVs), which would break the vertex order. PLY, OFF, GLB and
glTF go through trimesh with ``process=False``. STL stores a triangle soup with no shared vertices,
so its corners are merged on exact equality, in order of first appearance.

Every failure raises :class:`rigging.errors.MeshError` with a one-line message naming the file, the
problem and the fix.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rigging.errors import MeshError
from rigging.fileio import atomic_write_bytes
from rigging.geometry import cross3

#: Extensions :func:`load_mesh` reads, and the trimesh file type of each.
LOAD_FORMATS: dict[str, str] = {
    ".obj": "obj", ".ply": "ply", ".stl": "stl", ".off": "off", ".glb": "glb", ".gltf": "gltf",
}

#: Extensions :func:`save_mesh` writes.
SAVE_FORMATS: tuple[str, ...] = (".obj", ".ply", ".stl", ".off")

#: Default cap on triangles: above two million, registration and weight transfer take minutes and
#: the GPU buffers get large; a face needs far fewer (the reference has about 20 thousand).
MAX_TRIANGLES = 2_000_000

#: Default floor on vertices: below a hundred a mesh cannot carry 30 distinct feature points.
MIN_VERTICES = 100

#: A triangle whose doubled area is below this fraction of the squared bounding-box diagonal is
#: degenerate: collinear corners give areas of the order of float64 rounding (1e-16) times it.
DEGENERATE_AREA_FRACTION = 1e-14

_FIX_EXPORT = "re-export it from your modelling tool as OBJ, PLY, STL, OFF or GLB"


@dataclass
class Mesh:
    """A triangle mesh in the user's vertex order.

    Attributes
    ----------
    vertices : (n, 3) float64
        Vertex positions, in the file's order and units.
    faces : (m, 3) int64
        Triangles, indices into ``vertices``; no degenerate or duplicate triangles.
    path : str or None
        The file the mesh came from, for messages.
    uv : (n, 2) float64 or None
        Per-vertex texture coordinates when the file had exactly one per vertex.
    face_parts : (m,) int64 or None
        Connected-component label of each face; filled by :meth:`parts`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    path: str | None = None
    uv: np.ndarray | None = None
    face_parts: np.ndarray | None = None

    def parts(self) -> np.ndarray:
        """(m,) int64 connected-component label of each face (shared vertices connect faces).

        Label 0 is the part with the most faces, 1 the next, and so on (ties: the part whose first
        face comes first). Computed once and kept in :attr:`face_parts`.
        """
        if self.face_parts is None:
            self.face_parts = face_components(self.faces, len(self.vertices))
        return self.face_parts

    @property
    def source(self) -> str:
        """The path, or ``<array>`` for a mesh built in memory."""
        return self.path if self.path is not None else "<array>"


def face_components(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(m,) int64 connected-component label per face, largest component first.

    Parameters
    ----------
    faces : (m, 3) int
        Triangles.
    n_vertices : int
        Number of vertices the faces index into.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    rows = np.concatenate([faces[:, 0], faces[:, 1]])
    cols = np.concatenate([faces[:, 1], faces[:, 2]])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, n_vertices))
    _, vertex_label = connected_components(graph, directed=False)
    raw = vertex_label[faces[:, 0]]
    labels, first, counts = np.unique(raw, return_index=True, return_counts=True)
    order = np.lexsort((first, -counts))  # most faces first, then first appearance
    rank = np.empty(len(labels), dtype=np.int64)
    rank[order] = np.arange(len(labels))
    return rank[np.searchsorted(labels, raw)]


def load_mesh(path: str | os.PathLike, *, max_triangles: int = MAX_TRIANGLES,
              min_vertices: int = MIN_VERTICES) -> Mesh:
    """Load, triangulate, validate and clean a mesh file.

    Parameters
    ----------
    path : path-like
        An OBJ, PLY, STL, OFF, GLB or glTF file. A scene with several meshes is concatenated in
        scene order, each with its node transform applied.
    max_triangles : int, keyword-only
        Refuse meshes with more triangles than this.
    min_vertices : int, keyword-only
        Refuse meshes whose faces use fewer vertices than this.

    Returns
    -------
    Mesh
        Vertices in the file's order (STL: corners merged in order of first appearance).

    Raises
    ------
    MeshError
        For a missing, empty, unreadable or unusable file; the message says how to fix it.
    """
    p = Path(path)
    source = str(p)
    if not p.exists():
        raise MeshError(f"{source}: mesh file not found; check the path")
    if p.is_dir():
        raise MeshError(f"{source}: is a folder, not a mesh file; give the path of an OBJ, PLY, STL, OFF or GLB file")
    ext = p.suffix.lower()
    if ext not in LOAD_FORMATS:
        raise MeshError(
            f"{source}: unknown mesh format {ext or '(no extension)'!r}; "
            f"easyrig reads {', '.join(LOAD_FORMATS)}: convert the mesh to one of them"
        )
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise MeshError(f"{source}: cannot read the file ({exc.strerror}); check its permissions") from None
    if not data.strip():
        raise MeshError(f"{source}: the file is empty; {_FIX_EXPORT}")
    if ext == ".obj":
        vertices, faces, uv = _parse_obj(data, source)
    else:
        vertices, faces, uv = _load_with_trimesh(p, LOAD_FORMATS[ext], source)
    if ext == ".stl":
        vertices, faces = _merge_exact(vertices, faces)
    mesh = validate_mesh(vertices, faces, source=source, max_triangles=max_triangles, min_vertices=min_vertices)
    if uv is not None and uv.shape == (len(mesh.vertices), 2) and np.all(np.isfinite(uv)):
        mesh.uv = np.asarray(uv, dtype=np.float64)
    return mesh


def validate_mesh(vertices, faces, *, source: str = "<array>", max_triangles: int = MAX_TRIANGLES,
                  min_vertices: int = MIN_VERTICES) -> Mesh:
    """Check and clean a triangle mesh given as arrays.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Vertex positions; kept in order, none removed.
    faces : (m, 3) array_like of int
        Triangles indexing ``vertices``.
    source : str, keyword-only
        What to call the mesh in messages (a file path).
    max_triangles, min_vertices : int, keyword-only
        See :func:`load_mesh`.

    Returns
    -------
    Mesh
        With degenerate triangles (a repeated corner or no area) and duplicates (the same three
        vertices, in any order) dropped; the first of each set of duplicates is kept.
    """
    try:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{source}: vertices and faces must be numeric arrays ({exc}); pass (n, 3) floats and (m, 3) ints") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"{source}: vertices must be an (n, 3) array; got shape {v.shape}; pass x, y, z per vertex")
    if f.size == 0:
        raise MeshError(
            f"{source}: no faces, only {len(v)} points: a point cloud, easyrig needs a triangle mesh; "
            "mesh it first (e.g. Poisson reconstruction)"
        )
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"{source}: faces must be an (m, 3) array of triangles; got shape {f.shape}; triangulate the mesh first")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.issubdtype(f.dtype, np.floating) or not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise MeshError(f"{source}: face indices must be integers; got {f.dtype}; fix the file's face list")
    f = f.astype(np.int64)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise MeshError(
            f"{source}: {int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {first}); "
            "fix or remove them in your modelling tool and export again"
        )
    if f.min() < 0 or f.max() >= len(v):
        lo, hi = int(f.min()), int(f.max())
        raise MeshError(
            f"{source}: face indices out of range: they span [{lo}, {hi}] but there are {len(v)} vertices; "
            f"the file is corrupt or truncated: {_FIX_EXPORT}"
        )
    if len(f) > max_triangles:
        raise MeshError(
            f"{source}: {len(f)} triangles, more than the limit of {max_triangles}; "
            f"decimate the mesh (e.g. Blender's Decimate modifier or quadric edge collapse) below {max_triangles}"
        )
    f = _drop_bad_faces(v, f)
    if len(f) == 0:
        raise MeshError(
            f"{source}: every face has zero area (the points are collinear or coincide); "
            "easyrig needs a surface: check the export settings"
        )
    used = int(np.count_nonzero(np.bincount(f.ravel(), minlength=len(v))))
    if used < min_vertices:
        raise MeshError(
            f"{source}: only {used} vertices are used by faces, fewer than the {min_vertices} needed; "
            "subdivide the mesh or use a denser model"
        )
    return Mesh(vertices=v, faces=f, path=None if source == "<array>" else source)


def save_mesh(mesh: Mesh | tuple, path: str | os.PathLike) -> None:
    """Write a mesh as OBJ, PLY, STL or OFF (by extension), atomically.

    Parameters
    ----------
    mesh : Mesh or (vertices, faces)
        ``vertices`` (n, 3) float, ``faces`` (m, 3) int. A :class:`Mesh` with ``uv`` writes them
        to OBJ (``vt``) and PLY.
    path : path-like
        Output file; written to a temporary file beside it, then renamed, so nothing half-written
        is left. OBJ, PLY and OFF keep the vertex order; STL stores a triangle soup.
    """
    if isinstance(mesh, Mesh):
        vertices, faces, uv = mesh.vertices, mesh.faces, mesh.uv
    else:
        try:
            vertices, faces = mesh
        except (TypeError, ValueError):
            raise MeshError("save_mesh expects a Mesh or a (vertices, faces) pair; got "
                            f"{type(mesh).__name__}; pass a Mesh") from None
        uv = None
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in SAVE_FORMATS:
        raise MeshError(f"{p}: cannot write {ext or '(no extension)'!r} meshes; use one of {', '.join(SAVE_FORMATS)}")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"{p}: expected vertices (n, 3) and faces (m, 3); got {vertices.shape} and {faces.shape}")
    if ext == ".obj":
        data = _obj_bytes(vertices, faces, uv)
    else:
        import trimesh

        tm = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        if uv is not None and ext == ".ply":
            tm.visual = trimesh.visual.TextureVisuals(uv=uv)
        data = trimesh.exchange.export.export_mesh(tm, None, file_type=ext[1:])
        if isinstance(data, str):
            data = data.encode()
    atomic_write_bytes(p, data, error=MeshError)


# --- private helpers -------------------------------------------------------------------------


def _drop_bad_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces without repeated corners, zero-area triangles or duplicates (first kept), in order."""
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    distinct = (a != b) & (b != c) & (a != c)
    span = vertices[np.bincount(faces.ravel(), minlength=len(vertices)) > 0]
    diag2 = float(np.sum((span.max(axis=0) - span.min(axis=0)) ** 2))
    cross = cross3(vertices[b] - vertices[a], vertices[c] - vertices[a])
    area2 = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    keep = distinct & (area2 > DEGENERATE_AREA_FRACTION * diag2)
    faces = faces[keep]
    corners = np.sort(faces, axis=1)
    n = len(vertices)
    if n < 2**21:  # one int64 key per triangle: a 1-D unique, far faster than rows
        _, first = np.unique((corners[:, 0] * n + corners[:, 1]) * n + corners[:, 2], return_index=True)
    else:
        _, first = np.unique(corners, axis=0, return_index=True)
    return faces[np.sort(first)]


def _merge_exact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertices (:func:`weld_map`), numbered in order of first appearance."""
    rep = weld_map(vertices)
    if rep is None:
        return vertices, faces
    keep = rep == np.arange(len(rep))  # each position's first copy
    new_index = np.cumsum(keep) - 1
    return vertices[keep], new_index[rep][faces]


def weld_map(v: np.ndarray) -> np.ndarray | None:
    """(n,) the index of each vertex's first bit-identical copy (itself where it has none), or None
    when every position differs. A mesh split at its texture seams or hard edges (as glTF and many
    OBJ exporters write it), or a triangle soup, repeats the positions along every split."""
    n = len(v)
    if n < 2:
        return None
    # Identical rows give identical keys; only rows whose key repeats need comparing in full.
    h = v @ np.array([1.0, 1.618033988749895, 2.718281828459045])
    o = np.argsort(h, kind="stable")
    eq = h[o][1:] == h[o][:-1]
    if not eq.any():
        return None
    cand = o[np.r_[eq, False] | np.r_[False, eq]]
    vc = v[cand]
    oo = np.lexsort((vc[:, 2], vc[:, 1], vc[:, 0]))  # equal rows side by side
    cand, vc = cand[oo], vc[oo]
    gid = np.cumsum(np.r_[True, (vc[1:] != vc[:-1]).any(1)]) - 1
    first = np.full(int(gid[-1]) + 1, n, dtype=np.int64)
    np.minimum.at(first, gid, cand)
    rep = np.arange(n)
    rep[cand] = first[gid]
    return None if (rep[cand] == cand).all() else rep


def _parse_obj(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Vertices, fan-triangulated faces and per-vertex UVs (or None) of a Wavefront OBJ."""
    if b"\x00" in data[:65536]:
        raise MeshError(f"{source}: binary data, not a text OBJ file; {_FIX_EXPORT}")
    fast = _parse_obj_fast(data)
    if fast is not None:
        vertices, texcoords, sizes, vi, ti = fast
        return _obj_assemble(vertices, texcoords, sizes, vi, ti)
    text = data.decode("utf-8", errors="replace")
    v_rows: list[list[str]] = []
    vt_rows: list[list[str]] = []
    polys: list[list[str]] = []
    seen_v: list[int] = []  # vertices defined before each face: negative indices count back from it
    seen_vt: list[int] = []
    for number, line in enumerate(text.splitlines(), 1):
        tokens = line.split()
        if not tokens:
            continue
        key = tokens[0]
        if key == "v":
            if len(tokens) < 4:
                raise MeshError(f"{source}: line {number}: a vertex needs x y z, got {line.strip()[:60]!r}; {_FIX_EXPORT}")
            v_rows.append(tokens[1:4])
        elif key == "vt":
            vt_rows.append((tokens[1:3] + ["0"])[:2])
        elif key == "f":
            if len(tokens) < 4:
                raise MeshError(f"{source}: line {number}: a face needs at least 3 corners, got {line.strip()[:60]!r}; "
                                f"{_FIX_EXPORT}")
            polys.append(tokens[1:])
            seen_v.append(len(v_rows))
            seen_vt.append(len(vt_rows))
        elif key in ("vn", "vp", "o", "g", "s", "usemtl", "mtllib", "l", "p") or key.startswith("#"):
            continue
        elif not key.isascii() or not key.isprintable():
            raise MeshError(f"{source}: line {number} is not OBJ text; the file is damaged: {_FIX_EXPORT}")
    try:
        vertices = np.array(v_rows, dtype=np.float64).reshape(-1, 3)
        texcoords = np.array(vt_rows, dtype=np.float64).reshape(-1, 2)
    except ValueError as exc:
        raise MeshError(f"{source}: a vertex or texture coordinate is not a number ({exc}); {_FIX_EXPORT}") from None
    if len(vertices) == 0:
        raise MeshError(f"{source}: no 'v' lines: not an OBJ mesh (or an empty one); {_FIX_EXPORT}")
    if not polys:
        return vertices, np.zeros((0, 3), dtype=np.int64), None
    sizes = np.fromiter(map(len, polys), dtype=np.int64, count=len(polys))
    corners = [token for poly in polys for token in poly]
    vi, ti = _obj_corner_indices(corners, source)
    vi = _obj_absolute(vi, np.repeat(np.asarray(seen_v, dtype=np.int64), sizes))
    ti = _obj_absolute(ti, np.repeat(np.asarray(seen_vt, dtype=np.int64), sizes))
    return _obj_assemble(vertices, texcoords, sizes, vi, ti)


def _obj_assemble(vertices, texcoords, sizes, vi, ti) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Fan-triangulate OBJ polygons given their corner counts and 0-based corner indices."""
    # Fan triangulation: polygon (c0, c1, ..., ck) gives (c0, c1, c2), (c0, c2, c3), ...
    first = np.cumsum(sizes) - sizes
    per_poly = sizes - 2
    owner = np.repeat(np.arange(len(sizes)), per_poly)
    step = np.arange(int(per_poly.sum())) - np.repeat(np.cumsum(per_poly) - per_poly, per_poly) + 1
    base = first[owner]
    tri = np.column_stack([base, base + step, base + step + 1])
    faces = vi[tri]
    uv = _per_vertex_uv(faces, ti[tri], texcoords, len(vertices))
    return vertices, faces, uv


#: Bytes of OBJ lines the fast parser reads: ASCII text, tab, CR and LF. Anything else (non-ASCII
#: names, binary garbage) goes to the line-by-line parser, which reports damaged files precisely.
_OBJ_TEXT = np.zeros(256, dtype=bool)
_OBJ_TEXT[32:127] = True
_OBJ_TEXT[[9, 10, 13]] = True
_OBJ_SPACE = np.zeros(256, dtype=bool)
_OBJ_SPACE[[9, 10, 13, 32]] = True


def _parse_obj_fast(data: bytes):
    """The common OBJ in whole-array numpy (over 10x faster than line by line): ``v``, ``vt`` and
    ``f`` lines starting in column 0, positive indices, one corner style (``v``, ``v/t``, ``v//n``
    or ``v/t/n``) throughout. Returns (vertices, texcoords, corner counts, vertex and texture indices,
    0-based, -1 where missing), or None for anything else, which :func:`_parse_obj` then reads line by
    line (and whose errors it reports)."""
    buf = np.frombuffer(data, dtype=np.uint8)
    if not _OBJ_TEXT[buf].all():
        return None
    nl = np.flatnonzero(buf == 10)
    starts = np.concatenate([[0], nl + 1])
    ends = np.concatenate([nl, [len(buf)]])
    keep = starts < ends
    starts, ends = starts[keep], ends[keep]
    pad = np.concatenate([buf, np.full(3, 10, dtype=np.uint8)])  # start + 2 is always readable
    c0, c1, c2 = pad[starts], pad[starts + 1], pad[starts + 2]
    if ((c0 == 32) | (c0 == 9)).any():
        return None  # indented lines
    is_v = (c0 == ord("v")) & _OBJ_SPACE[c1]
    is_vt = (c0 == ord("v")) & (c1 == ord("t")) & _OBJ_SPACE[c2]
    is_f = (c0 == ord("f")) & _OBJ_SPACE[c1]
    n_v, n_t = int(is_v.sum()), int(is_vt.sum())
    if n_v == 0:
        return None
    vertices = _obj_numbers(_obj_gather(buf, starts[is_v] + 1, ends[is_v]))
    if vertices is None or len(vertices) not in (3 * n_v, 4 * n_v, 6 * n_v, 7 * n_v):
        return None  # x y z, x y z w, or x y z r g b (a): the same on every line
    vertices = vertices.reshape(n_v, -1)[:, :3]
    texcoords = np.zeros((0, 2))
    if n_t:
        texcoords = _obj_numbers(_obj_gather(buf, starts[is_vt] + 2, ends[is_vt]))
        if texcoords is None or len(texcoords) not in (2 * n_t, 3 * n_t):
            return None
        texcoords = texcoords.reshape(n_t, -1)[:, :2]
    fs, fe = starts[is_f] + 1, ends[is_f]
    if len(fs) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return vertices, texcoords, empty, empty, empty
    text = _obj_gather(buf, fs, fe)
    if (text == ord("-")).any():
        return None  # relative (negative) indices
    space = _OBJ_SPACE[text]
    tok_at = np.flatnonzero(~space & np.concatenate([[True], space[:-1]]))  # first byte of each corner
    line_of_tok = np.searchsorted(np.cumsum(fe - fs + 1), tok_at, side="right")
    sizes = np.bincount(line_of_tok, minlength=len(fs)).astype(np.int64)
    if sizes.min() < 3:
        return None
    is_slash = text == ord("/")
    per_tok = np.add.reduceat(is_slash.view(np.uint8), tok_at, dtype=np.int64)
    n_slash = int(per_tok[0])
    double = int((is_slash[:-1] & is_slash[1:]).sum())
    if n_slash > 2 or not (per_tok == n_slash).all() or double not in (0, len(tok_at)):
        return None
    text = np.where(is_slash, np.uint8(32), text)
    per_corner = 1 + n_slash - (1 if double else 0)
    fields = _obj_numbers(text, np.int64)
    if fields is None or len(fields) != per_corner * len(tok_at):
        return None
    fields = fields.reshape(len(tok_at), per_corner)
    vi = fields[:, 0] - 1
    ti = fields[:, 1] - 1 if n_slash and not double else np.full(len(vi), -1, dtype=np.int64)
    return vertices, texcoords, sizes, vi, ti


def _obj_gather(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The bytes ``buf[s:e]`` of every line, each followed by its newline, as one uint8 array."""
    mark = np.zeros(len(buf) + 2, dtype=np.int8)
    mark[starts] += 1
    mark[ends + 1] -= 1  # keep each line's newline (or one past the end of the buffer)
    inside = np.cumsum(mark[:len(buf)], dtype=np.int8).view(bool)
    out = buf[inside]
    if len(ends) and ends[-1] == len(buf):  # the last line has no newline
        out = np.concatenate([out, np.array([10], dtype=np.uint8)])
    return out


def _obj_numbers(text: np.ndarray, dtype=np.float64) -> np.ndarray | None:
    """Every whitespace-separated number in ``text`` (uint8) as ``dtype``, or None where a token is
    not one."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # numpy's "could not be read to its end"
        try:
            out = np.fromstring(text.tobytes(), dtype=dtype, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    space = _OBJ_SPACE[text]
    tokens = int((~space & np.concatenate([[True], space[:-1]])).sum()) if len(text) else 0
    return out if tokens == len(out) else None


def _obj_corner_indices(corners: list[str], source: str) -> tuple[np.ndarray, np.ndarray]:
    """Raw (1-based or negative) vertex and texture indices of OBJ face corners (``v``, ``v/t``,
    ``v//n`` or ``v/t/n``); 0 where a corner has no texture index."""
    slashes = corners[0].count("/")
    try:
        if slashes <= 2 and np.all(np.char.count(np.array(corners), "/") == slashes):
            joined = " ".join(corners).replace("//", "/0/").replace("/", " ")
            fields = np.array(joined.split(), dtype=np.int64).reshape(len(corners), -1)
            if fields.shape[1] > 1:
                return fields[:, 0], fields[:, 1]
            return fields[:, 0], np.zeros(len(corners), dtype=np.int64)
        vi = np.empty(len(corners), dtype=np.int64)
        ti = np.zeros(len(corners), dtype=np.int64)
        for k, corner in enumerate(corners):  # mixed corner styles: the slow path
            parts = corner.split("/")
            vi[k] = int(parts[0])
            if len(parts) > 1 and parts[1]:
                ti[k] = int(parts[1])
        return vi, ti
    except ValueError:
        raise MeshError(f"{source}: a face corner is not a valid index; the face list is damaged: {_FIX_EXPORT}") from None


def _obj_absolute(index: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """0-based indices from OBJ's 1-based ones (negative: relative to the ``seen`` items so far).

    0 is never valid in OBJ; it becomes -1, which validation reports as out of range.
    """
    return np.where(index > 0, index - 1, np.where(index < 0, seen + index, -1))


def _per_vertex_uv(faces: np.ndarray, tex: np.ndarray, texcoords: np.ndarray, n: int) -> np.ndarray | None:
    """(n, 2) UVs when every corner has one and each vertex has a single value; else None."""
    if len(texcoords) == 0 or len(faces) == 0 or np.any(tex < 0) or np.any(tex >= len(texcoords)):
        return None
    if np.any(faces < 0) or np.any(faces >= n):
        return None
    uv = np.full((n, 2), np.nan)
    flat_v, flat_t = faces.reshape(-1), tex.reshape(-1)
    uv[flat_v] = texcoords[flat_t]
    if not np.array_equal(uv[flat_v], texcoords[flat_t]):
        return None  # a UV seam: one vertex, several texture coordinates
    uv[np.isnan(uv)] = 0.0
    return uv


def _load_with_trimesh(p: Path, file_type: str, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Vertices, faces and UVs of a PLY, STL, OFF, GLB or glTF file read by trimesh."""
    import trimesh

    try:
        loaded = trimesh.load(str(p), file_type=file_type, process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises anything from KeyError to struct.error on bad files
        detail = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        raise MeshError(f"{source}: cannot be read as {file_type.upper()} ({detail}); the file is damaged or "
                        f"not a mesh: {_FIX_EXPORT}") from None
    if isinstance(loaded, trimesh.Scene):
        geometries = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geometries.append((loaded.geometry[name], transform))
    else:
        geometries = [(loaded, None)]
    verts, faces, uvs, offset, points = [], [], [], 0, 0
    for geom, transform in geometries:
        if isinstance(geom, trimesh.Trimesh):
            v = np.asarray(geom.vertices, dtype=np.float64)
            if transform is not None and not np.allclose(transform, np.eye(4)):
                v = trimesh.transform_points(v, transform)
            verts.append(v)
            faces.append(np.asarray(geom.faces, dtype=np.int64).reshape(-1, 3) + offset)
            uv = getattr(geom.visual, "uv", None)
            uvs.append(np.asarray(uv, dtype=np.float64) if uv is not None and len(uv) == len(v) else None)
            offset += len(v)
        elif hasattr(geom, "vertices"):
            points += len(geom.vertices)
    if not verts:
        if points:
            raise MeshError(
                f"{source}: no faces, only {points} points: a point cloud, easyrig needs a triangle mesh; "
                "mesh it first (e.g. Poisson reconstruction)"
            )
        raise MeshError(f"{source}: holds no mesh; {_FIX_EXPORT}")
    vertices = np.vstack(verts)
    all_faces = np.vstack(faces)
    uv = np.vstack(uvs) if all(u is not None for u in uvs) else None
    return vertices, all_faces, uv


def _obj_bytes(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None) -> bytes:
    """Wavefront OBJ text with exact (round-trip) coordinates."""
    lines = ["# written by easyrig"]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    f1 = faces + 1
    if uv is not None:
        lines += [f"vt {s!r} {t!r}" for s, t in np.asarray(uv, dtype=np.float64).tolist()]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f1.tolist()]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in f1.tolist()]
    return ("\n".join(lines) + "\n").encode()
