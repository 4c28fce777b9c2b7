"""The rig file: a glTF 2.0 binary (``.glb``) holding one skinned mesh (DESIGN.md "Conventions").

Layout written by :func:`rig_to_glb_bytes`:

- node 0 ``face``: the skinned mesh, at the scene root without a transform;
- node 1 ``head``: the skeleton root, translated to ``rig.head_position``;
- nodes 2..31: one per FP, named by the FP name, children of ``head``, translated by
  ``fp_position - head_position`` so that their world position is the FP position;
- a skin whose joints are nodes 1..31 in :data:`rigging.rig.JOINT_NAMES` order, with inverse bind
  matrices (the inverse of each joint's world rest transform, a pure translation);
- one triangle primitive: POSITION, NORMAL (from the rest mesh), TEXCOORD_0 when the rig has
  per-vertex ``uv``, JOINTS_0/WEIGHTS_0 and JOINTS_1/WEIGHTS_1 (eight influences), uint32 indices;
- the mesh node's ``extras["easyrig"]``: format version, FP names and positions, the head position,
  the FP anchors (``fp_triangles``, ``fp_barycentric``), ``vertex_ids`` and ``rig.extras``.

Every float is stored as float32, so :func:`read_rig` gives back the float32 values of the written
rig exactly. FP positions come from the extras (stored as the float32 values), not from adding up
node translations, so they too are exact.
"""
from __future__ import annotations

import dataclasses
import json
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from rigging.errors import RigFileError
from rigging import geometry
from rigging.fileio import atomic_write_bytes
from rigging.rig import FP_NAMES, JOINT_NAMES, MAX_INFLUENCES, ROOT_JOINT, Rig

#: Version of the easyrig layout inside the glTF file; bumped when :func:`read_rig` must tell apart.
FORMAT_VERSION = 1

#: Key of the easyrig data in the mesh node's extras.
EXTRAS_KEY = "easyrig"

_GLB_MAGIC = 0x46546C67  # b"glTF"
_CHUNK_JSON = 0x4E4F534A  # b"JSON"
_CHUNK_BIN = 0x004E4942  # b"BIN\0"

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}

#: Largest |sum - 1| of a vertex's float32 weights left as it is (two float32 epsilons). The
#: glTF-Validator flags sums off by 1e-5 (not 1e-6), summing in float32, which adds up to four
#: more epsilons of rounding over eight weights; rows further off get the residual on their
#: largest weight. Rows within it keep the plain float32 cast, so normalised weights round-trip.
WEIGHT_SUM_TOLERANCE = 2.0 ** -22

_FIX_READ = "re-export it with `easyrig rig` or `easyrig reference`"


def write_rig(rig: Rig, path: str | os.PathLike) -> None:
    """Write ``rig`` to ``path`` as a glTF binary, atomically (temporary file, then rename)."""
    atomic_write_bytes(path, rig_to_glb_bytes(rig), error=RigFileError)


def read_rig(path: str | os.PathLike) -> Rig:
    """Read a rig file written by :func:`write_rig`.

    Raises
    ------
    RigFileError
        When the file is missing, is not a glTF binary, or does not hold an easyrig rig.
    """
    p = Path(path)
    if not p.exists():
        raise RigFileError(f"{p}: rig file not found; check the path")
    if p.is_dir():
        raise RigFileError(f"{p}: is a folder, not a rig file; give the path of a .glb rig")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise RigFileError(f"{p}: cannot read the file ({exc.strerror}); check its permissions") from None
    return rig_from_glb_bytes(data, source=str(p))


def rig_to_glb_bytes(rig: Rig) -> bytes:
    """The glTF binary of ``rig`` (see the module docstring for the layout)."""
    n = len(rig.vertices)
    if n == 0 or len(rig.faces) == 0:
        raise RigFileError("cannot write a rig without vertices and faces; build the rig from a triangle mesh")
    if rig.faces.min() < 0 or rig.faces.max() >= n:
        raise RigFileError(f"cannot write a rig whose faces index outside its {n} vertices; fix the faces")
    positions = rig.vertices.astype(np.float32)
    head = rig.head_position.astype(np.float32)
    fps = rig.fp_positions.astype(np.float32)
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(head)) and np.all(np.isfinite(fps))):
        raise RigFileError("cannot write a rig with NaN or infinite (or beyond float32) coordinates; fix the rig")
    joints, weights = gltf_influences(rig.joints, rig.weights)
    builder = _BufferBuilder()
    attributes = {
        "POSITION": builder.accessor(positions, "VEC3", target=_ARRAY_BUFFER, bounds=True),
        "NORMAL": builder.accessor(vertex_normals(rig.vertices, rig.faces).astype(np.float32), "VEC3",
                                   target=_ARRAY_BUFFER),
    }
    uv = getattr(rig, "uv", None)
    if uv is not None and np.shape(uv) == (n, 2):
        attributes["TEXCOORD_0"] = builder.accessor(np.asarray(uv, dtype=np.float32), "VEC2", target=_ARRAY_BUFFER)
    for s in range(MAX_INFLUENCES // 4):
        attributes[f"JOINTS_{s}"] = builder.accessor(joints[:, 4 * s:4 * s + 4], "VEC4", target=_ARRAY_BUFFER)
        attributes[f"WEIGHTS_{s}"] = builder.accessor(weights[:, 4 * s:4 * s + 4], "VEC4", target=_ARRAY_BUFFER)
    indices = builder.accessor(rig.faces.astype(np.uint32).reshape(-1), "SCALAR", target=_ELEMENT_ARRAY_BUFFER)

    # Joint world positions as an importer computes them: head + (fp - head), both float32.
    relative = (rig.fp_positions - rig.head_position).astype(np.float32)
    world = np.vstack([head[None], head[None] + relative]).astype(np.float32)
    ibm = np.tile(np.eye(4, dtype=np.float32), (len(JOINT_NAMES), 1, 1))
    ibm[:, 3, :3] = -world  # column-major storage: the translation is the fourth column
    ibm_accessor = builder.accessor(ibm.reshape(-1, 16), "MAT4")

    try:
        user_extras = json.loads(json.dumps(rig.extras, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise RigFileError(f"cannot write the rig: its extras are not plain JSON ({exc}); "
                           "keep only strings, numbers, lists and dicts in Rig.extras") from None
    easyrig: dict[str, Any] = {
        "version": FORMAT_VERSION,
        "joint_names": list(JOINT_NAMES),
        "head_position": _floats(head),
        "fp_positions": _floats(fps),
        "extras": user_extras,
    }
    if rig.fp_triangles is not None:
        easyrig["fp_triangles"] = rig.fp_triangles.astype(np.int64).tolist()
    if rig.fp_barycentric is not None:
        easyrig["fp_barycentric"] = _floats(rig.fp_barycentric.astype(np.float32))
    if rig.vertex_ids is not None:
        easyrig["vertex_ids"] = rig.vertex_ids.astype(np.int64).tolist()

    first_fp = 2
    nodes: list[dict[str, Any]] = [
        {"name": "face", "mesh": 0, "skin": 0, "extras": {EXTRAS_KEY: easyrig}},
        {"name": ROOT_JOINT, "translation": _floats(head),
         "children": list(range(first_fp, first_fp + len(FP_NAMES)))},
    ]
    nodes += [{"name": name, "translation": _floats(relative[i])} for i, name in enumerate(FP_NAMES)]
    gltf: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": f"easyrig rig file v{FORMAT_VERSION}"},
        "scene": 0,
        "scenes": [{"name": "easyrig", "nodes": [0, 1]}],
        "nodes": nodes,
        "meshes": [{"name": "face", "primitives": [{"attributes": attributes, "indices": indices, "mode": 4}]}],
        "skins": [{"name": "easyrig", "joints": list(range(1, 1 + len(JOINT_NAMES))),
                   "skeleton": 1, "inverseBindMatrices": ibm_accessor}],
    }
    return builder.glb(gltf)


def rig_from_glb_bytes(data: bytes, *, source: str = "<bytes>") -> Rig:
    """Parse a rig from glTF binary bytes; ``source`` names it in error messages."""
    gltf, binary = _split_glb(data, source)
    try:
        return _rig_from_gltf(gltf, binary, source)
    except RigFileError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise RigFileError(f"{source}: the rig file is damaged ({type(exc).__name__}: {exc}); {_FIX_READ}") from None


def gltf_influences(joints: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Influences as a glTF file must hold them: (n, 8) uint16 joints and (n, 8) float32 weights.

    Slots keep their order. A joint repeated within a vertex is merged into its first slot; a slot
    with zero weight gets joint 0; a vertex with no weight at all goes to the root joint; weights
    are normalised, and where the float32 values do not sum to 1 within :data:`WEIGHT_SUM_TOLERANCE`
    the residual goes to the largest weight.

    Parameters
    ----------
    joints : (n, 8) int
        Indices into :data:`JOINT_NAMES`.
    weights : (n, 8) float
        Non-negative weights.
    """
    j = np.array(joints, dtype=np.int64)
    w = np.array(weights, dtype=np.float64)
    if j.size and (j.min() < 0 or j.max() >= len(JOINT_NAMES)):
        raise RigFileError(f"cannot write the rig: joint indices span [{j.min()}, {j.max()}], "
                           f"expected [0, {len(JOINT_NAMES) - 1}]; fix Rig.joints")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise RigFileError("cannot write the rig: weights must be finite and non-negative; fix Rig.weights")
    k = j.shape[1]
    for later in range(1, k):
        for earlier in range(later):
            dup = (j[:, later] == j[:, earlier]) & (w[:, later] > 0) & (w[:, earlier] > 0)
            w[dup, earlier] += w[dup, later]
            w[dup, later] = 0.0
    total = w.sum(axis=1)
    empty = total <= 0
    w[empty] = 0.0
    w[empty, 0] = 1.0
    j[empty, 0] = 0
    w /= w.sum(axis=1, keepdims=True)
    w32 = w.astype(np.float32)
    j[w32 == 0] = 0
    rows = np.arange(len(w32))
    for _ in range(3):  # one pass nearly always suffices; a second may be needed for the last ulp
        residual = 1.0 - w32.astype(np.float64).sum(axis=1)
        off = np.abs(residual) > WEIGHT_SUM_TOLERANCE
        if not off.any():
            break
        big = np.argmax(w32[off], axis=1)
        w32[rows[off], big] = (w32[rows[off], big].astype(np.float64) + residual[off]).astype(np.float32)
    return j.astype(np.uint16), w32


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) float64 unit area-weighted vertex normals; +Z for vertices on no (or a flat-cancelling)
    face, since glTF wants every NORMAL of unit length."""
    normals = geometry.vertex_normals(vertices, faces)
    normals[~normals.any(axis=1)] = (0.0, 0.0, 1.0)
    return normals


# --- private helpers -------------------------------------------------------------------------


def _floats(a: np.ndarray) -> list:
    """Nested lists of the exact float32 values (as Python floats, which JSON keeps exactly)."""
    return np.asarray(a, dtype=np.float32).astype(np.float64).tolist()


class _BufferBuilder:
    """Accumulates the binary chunk, buffer views and accessors of a single-buffer glTF."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.length = 0
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def accessor(self, array: np.ndarray, kind: str, *, target: int | None = None, bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        component = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint16): _USHORT,
                     np.dtype(np.uint32): _UINT}[array.dtype]
        raw = array.tobytes()
        view: dict[str, Any] = {"buffer": 0, "byteOffset": self.length, "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(raw)) % 4
        self.chunks.append(raw + b"\x00" * pad)
        self.length += len(raw) + pad
        acc: dict[str, Any] = {"bufferView": len(self.views) - 1, "componentType": component,
                               "count": int(len(array)), "type": kind}
        if bounds:
            acc["min"] = array.min(axis=0).astype(np.float64).tolist()
            acc["max"] = array.max(axis=0).astype(np.float64).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def glb(self, gltf: dict[str, Any]) -> bytes:
        binary = b"".join(self.chunks)
        gltf = dict(gltf, buffers=[{"byteLength": len(binary)}], bufferViews=self.views, accessors=self.accessors)
        text = json.dumps(gltf, separators=(",", ":"), allow_nan=False).encode()
        text += b" " * ((-len(text)) % 4)
        total = 12 + 8 + len(text) + 8 + len(binary)
        return b"".join([
            struct.pack("<III", _GLB_MAGIC, 2, total),
            struct.pack("<II", len(text), _CHUNK_JSON), text,
            struct.pack("<II", len(binary), _CHUNK_BIN), binary,
        ])


def _split_glb(data: bytes, source: str) -> tuple[dict[str, Any], bytes]:
    """The JSON document and binary chunk of a GLB; RigFileError for anything else."""
    if len(data) == 0:
        raise RigFileError(f"{source}: the file is empty; {_FIX_READ}")
    if len(data) < 20 or struct.unpack_from("<I", data, 0)[0] != _GLB_MAGIC:
        raise RigFileError(f"{source}: not a glTF binary (.glb) file; a rig file is a .glb: {_FIX_READ}")
    version, total = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise RigFileError(f"{source}: glTF binary version {version}, expected 2; {_FIX_READ}")
    if total > len(data):
        raise RigFileError(f"{source}: truncated: header says {total} bytes, file has {len(data)}; {_FIX_READ}")
    json_len, json_type = struct.unpack_from("<II", data, 12)
    if json_type != _CHUNK_JSON or 20 + json_len > total:
        raise RigFileError(f"{source}: damaged glTF binary (no JSON chunk); {_FIX_READ}")
    try:
        gltf = json.loads(data[20:20 + json_len].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RigFileError(f"{source}: damaged glTF JSON ({exc}); {_FIX_READ}") from None
    if not isinstance(gltf, dict):
        raise RigFileError(f"{source}: damaged glTF JSON (not an object); {_FIX_READ}")
    binary = b""
    offset = 20 + json_len
    if offset + 8 <= total:
        bin_len, bin_type = struct.unpack_from("<II", data, offset)
        if bin_type == _CHUNK_BIN:
            binary = data[offset + 8:offset + 8 + bin_len]
    return gltf, binary


def _read_accessor(gltf: dict[str, Any], binary: bytes, index: int, source: str) -> np.ndarray:
    """An accessor's data as a (count, width) or (count,) array of its component type."""
    acc = gltf["accessors"][index]
    dtype = np.dtype(_COMPONENT[acc["componentType"]])
    width = _WIDTH[acc["type"]]
    count = int(acc["count"])
    view = gltf["bufferViews"][acc["bufferView"]]
    if view.get("buffer", 0) != 0:
        raise RigFileError(f"{source}: accessor {index} uses an external buffer; a rig file is self-contained: {_FIX_READ}")
    start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
    element = dtype.itemsize * width
    stride = int(view.get("byteStride", element))
    end = start + stride * (count - 1) + element if count else start
    if end > len(binary) or end > int(view.get("byteOffset", 0)) + int(view["byteLength"]):
        raise RigFileError(f"{source}: accessor {index} reaches past its data; the file is truncated: {_FIX_READ}")
    if stride == element:
        out = np.frombuffer(binary, dtype=dtype, count=count * width, offset=start).reshape(count, width)
    else:
        out = np.lib.stride_tricks.as_strided(
            np.frombuffer(binary, dtype=np.uint8, count=end - start, offset=start),
            shape=(count, element), strides=(stride, 1)).copy().view(dtype).reshape(count, width)
    return out.copy() if width > 1 else out.reshape(count).copy()


def _rig_from_gltf(gltf: dict[str, Any], binary: bytes, source: str) -> Rig:
    nodes = gltf.get("nodes", [])
    holder = next((node for node in nodes if "mesh" in node and "skin" in node
                   and isinstance(node.get("extras"), dict) and EXTRAS_KEY in node["extras"]), None)
    if holder is None:
        raise RigFileError(f"{source}: a glTF file but not an easyrig rig (no skinned mesh with easyrig data); "
                           f"make a rig from it with `easyrig rig {source} -o RIG.glb`")
    meta = holder["extras"][EXTRAS_KEY]
    version = int(meta.get("version", 0))
    if version > FORMAT_VERSION:
        raise RigFileError(f"{source}: rig file format v{version} is newer than this easyrig (v{FORMAT_VERSION}); "
                           "update easyrig")
    skin = gltf["skins"][holder["skin"]]
    names = [nodes[i].get("name") for i in skin["joints"]]
    missing = [name for name in JOINT_NAMES if name not in names]
    if missing or len(names) != len(JOINT_NAMES):
        raise RigFileError(f"{source}: the skin's joints do not match easyrig's 31 ({', '.join(missing) or 'extra joints'}); "
                           f"{_FIX_READ}")
    to_ours = np.array([JOINT_NAMES.index(name) for name in names], dtype=np.int64)

    primitives = gltf["meshes"][holder["mesh"]]["primitives"]
    if len(primitives) != 1 or primitives[0].get("mode", 4) != 4 or "indices" not in primitives[0]:
        raise RigFileError(f"{source}: the rig mesh must be one indexed triangle primitive; {_FIX_READ}")
    prim = primitives[0]
    attrs = prim["attributes"]
    vertices = _read_accessor(gltf, binary, attrs["POSITION"], source).astype(np.float64)
    faces = _read_accessor(gltf, binary, prim["indices"], source).astype(np.int64)
    if len(faces) % 3 or (len(faces) and (faces.max() >= len(vertices))):
        raise RigFileError(f"{source}: the triangle indices are damaged; {_FIX_READ}")
    sets = [s for s in range(4) if f"JOINTS_{s}" in attrs]
    joint_sets = [_read_accessor(gltf, binary, attrs[f"JOINTS_{s}"], source).astype(np.int64) for s in sets]
    weight_sets = [_read_accessor(gltf, binary, attrs[f"WEIGHTS_{s}"], source).astype(np.float64) for s in sets]
    if not joint_sets:
        raise RigFileError(f"{source}: the rig mesh has no JOINTS_0/WEIGHTS_0; {_FIX_READ}")
    joints = np.hstack(joint_sets)
    weights = np.hstack(weight_sets)
    if joints.max() >= len(to_ours):
        raise RigFileError(f"{source}: joint indices beyond the skin's {len(to_ours)} joints; {_FIX_READ}")
    joints = to_ours[joints]
    joints, weights = _fit_slots(joints, weights)

    head = np.asarray(meta["head_position"], dtype=np.float64)
    fp_positions = np.asarray(meta["fp_positions"], dtype=np.float64)
    kwargs: dict[str, Any] = {}
    field_names = {f.name for f in dataclasses.fields(Rig)}
    if "uv" in field_names and "TEXCOORD_0" in attrs:
        kwargs["uv"] = _read_accessor(gltf, binary, attrs["TEXCOORD_0"], source).astype(np.float64)
    return Rig(
        vertices=vertices,
        faces=faces.reshape(-1, 3),
        fp_positions=fp_positions,
        head_position=head,
        joints=joints,
        weights=weights,
        fp_triangles=np.asarray(meta["fp_triangles"], dtype=np.int64) if "fp_triangles" in meta else None,
        fp_barycentric=np.asarray(meta["fp_barycentric"], dtype=np.float64) if "fp_barycentric" in meta else None,
        vertex_ids=np.asarray(meta["vertex_ids"], dtype=np.int64) if "vertex_ids" in meta else None,
        extras=dict(meta.get("extras", {})),
        **kwargs,
    )


def _fit_slots(joints: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pad or trim influences to :data:`MAX_INFLUENCES` slots (trimming keeps the largest, renormalised)."""
    n, k = joints.shape
    if k == MAX_INFLUENCES:
        return joints, weights
    if k < MAX_INFLUENCES:
        pad = MAX_INFLUENCES - k
        return np.hstack([joints, np.zeros((n, pad), np.int64)]), np.hstack([weights, np.zeros((n, pad))])
    order = np.argsort(-weights, axis=1, kind="stable")[:, :MAX_INFLUENCES]
    j = np.take_along_axis(joints, order, axis=1)
    w = np.take_along_axis(weights, order, axis=1)
    total = w.sum(axis=1, keepdims=True)
    return j, np.divide(w, total, out=np.zeros_like(w), where=total > 0)
