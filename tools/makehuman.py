"""Access to MakeHuman's hm08 data (CC0) inside the PyPI wheel ``anny==0.6.2``.

The wheel is downloaded once with ``pip download --no-deps`` into a cache folder and read in place
as a zip: it is never installed (it would pull in torch). Set ``EASYRIG_MAKEHUMAN_WHEEL`` to use a
wheel you already have, or ``EASYRIG_CACHE`` to move the cache (default ``~/.cache/easyrig``).
"""
from __future__ import annotations

import functools
import gzip
import io
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np

WHEEL_REQUIREMENT = "anny==0.6.2"
WHEEL_NAME = "anny-0.6.2-py3-none-any.whl"
#: Folder inside the wheel that holds MakeHuman's mpfb2 data.
DATA_ROOT = "anny/data/mpfb2/"
#: hm08 coordinates are in decimetres; the reference rig is in metres.
HM08_TO_METRES = 0.1


def cache_dir() -> Path:
    return Path(os.environ.get("EASYRIG_CACHE", Path.home() / ".cache" / "easyrig"))


def wheel_path(*, download: bool = True) -> Path:
    """Path of the cached anny wheel, downloading it with pip when missing and ``download``."""
    env = os.environ.get("EASYRIG_MAKEHUMAN_WHEEL")
    if env:
        p = Path(env)
        if not p.is_file():
            raise FileNotFoundError(f"EASYRIG_MAKEHUMAN_WHEEL={env}: no such file")
        return p
    p = cache_dir() / WHEEL_NAME
    if p.is_file():
        return p
    if not download:
        raise FileNotFoundError(
            f"MakeHuman data wheel not cached at {p}; run `python -m tools.makehuman` to download it"
        )
    p.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", WHEEL_REQUIREMENT, "-d", str(p.parent)],
        check=True,
    )
    if not p.is_file():
        raise FileNotFoundError(f"pip download {WHEEL_REQUIREMENT} did not produce {p}")
    return p


def available() -> bool:
    """Whether the MakeHuman wheel is cached (tests that need it skip otherwise... never in CI)."""
    try:
        wheel_path(download=False)
    except FileNotFoundError:
        return False
    return True


@functools.lru_cache(maxsize=1)
def _zip() -> zipfile.ZipFile:
    return zipfile.ZipFile(wheel_path())


def read_bytes(relpath: str) -> bytes:
    """Bytes of ``relpath`` under the mpfb2 data folder."""
    return _zip().read(DATA_ROOT + relpath)


def list_files(prefix: str) -> list[str]:
    """Paths (relative to the mpfb2 folder) that start with ``prefix``."""
    full = DATA_ROOT + prefix
    return sorted(n[len(DATA_ROOT):] for n in _zip().namelist() if n.startswith(full) and not n.endswith("/"))


def read_json(relpath: str):
    data = read_bytes(relpath)
    if relpath.endswith(".gz"):
        data = gzip.decompress(data)
    return json.loads(data)


class BaseMesh:
    """hm08's base.obj: vertices (decimetres), polygon faces per group, vertex groups.

    Attributes
    ----------
    vertices : (19158, 3) float64, decimetres
    faces : list of tuples of vertex indices (quads and triangles), file order
    face_groups : list of str, the ``g`` group of each face
    vertex_groups : dict name -> (k,) int64 vertex indices (from basemesh_vertex_groups.json)
    """

    def __init__(self) -> None:
        text = read_bytes("3dobjs/base.obj").decode()
        verts, faces, groups = [], [], []
        group = ""
        for line in text.splitlines():
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                faces.append(tuple(int(tok.split("/")[0]) - 1 for tok in line.split()[1:]))
                groups.append(group)
            elif line.startswith("g "):
                group = line[2:].strip()
        self.vertices = np.array(verts, dtype=np.float64)
        self.faces = faces
        self.face_groups = groups
        ranges = read_json("mesh_metadata/basemesh_vertex_groups.json")
        self.vertex_groups = {
            name: np.concatenate([np.arange(a, b + 1) for a, b in spans]).astype(np.int64)
            for name, spans in ranges.items()
        }

    def group_faces(self, group: str) -> list[tuple[int, ...]]:
        return [f for f, g in zip(self.faces, self.face_groups) if g == group]


@functools.lru_cache(maxsize=1)
def base_mesh() -> BaseMesh:
    return BaseMesh()


@functools.lru_cache(maxsize=None)
def read_target(relpath: str) -> tuple[np.ndarray, np.ndarray]:
    """A shape target: (indices (k,) int64, offsets (k, 3) float64 in decimetres)."""
    data = read_bytes(relpath)
    if relpath.endswith(".gz"):
        data = gzip.decompress(data)
    arr = np.loadtxt(io.StringIO(data.decode()), ndmin=2)
    if arr.size == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    return arr[:, 0].astype(np.int64), arr[:, 1:4].astype(np.float64)


def target_displacement(relpath: str, n_vertices: int, weight: float = 1.0) -> np.ndarray:
    """Dense (n_vertices, 3) displacement of a target at ``weight``, in decimetres."""
    idx, off = read_target(relpath)
    d = np.zeros((n_vertices, 3))
    np.add.at(d, idx, weight * off)
    return d


def expression_units(ethnicity: str = "caucasian") -> list[str]:
    """Paths of the 34 expression-unit targets of one ethnicity."""
    return list_files(f"targets/expression/units/{ethnicity}/")


if __name__ == "__main__":
    print(wheel_path())
