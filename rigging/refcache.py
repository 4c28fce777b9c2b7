"""The reference's target-independent data, kept on disk between processes.

``rig()`` needs, besides the reference itself, data that depend on the reference and the code
only: its depth image and face template, the template scaled for the face search, the source side
of every descriptor step (filtered image and watershed regions), its eye openings and lip line, a
closest-point index of its surface, the mouth-open unit's motion, the other registration templates'
samples for the face search (:class:`rigging.pipeline._RefCache`). Building them takes
about 0.3 s on this project's 2-core machine, as long as rigging a 12k-triangle face, and a
command-line run is a fresh process that would build them every time. So the first process
writes them here and the next ones map them (about 9 ms).

The file's name holds a key over everything they are computed from: the reference's arrays, the
image size, the source of every module of :mod:`rigging`, the data files the reference's arrays do
not hold (:data:`_DATA_FILES`) and the versions of numpy, scipy and scikit-image (k-d trees are
stored as their points and built again). A change to any of those
writes a new file (the oldest beyond :data:`KEEP_FILES` are removed); a file that cannot be read is
ignored and written again.

Location: ``$EASYRIG_REFERENCE_CACHE`` if set (``off``: no disk cache), else ``reference/`` in
easyrig's cache folder (``$EASYRIG_CACHE``, default ``~/.cache/easyrig``, as for the tools' data). A
folder that cannot be written only costs the time to build the data again. ``python -m
rigging.refcache`` prepares the built-in reference's (the install step runs it).
"""
from __future__ import annotations

import hashlib
import logging
import mmap
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: Environment variable naming the folder of these files ("off" or empty: no disk cache).
CACHE_ENV = "EASYRIG_REFERENCE_CACHE"
#: Bumped when the layout of the stored state changes.
FORMAT = 3
#: Cache files kept (the newest; several references or code versions side by side).
KEEP_FILES = 12
_PREFIX = "refcache-"


def cache_dir() -> Path | None:
    """The cache folder, or None when the disk cache is off."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env).expanduser()
    root = os.environ.get("EASYRIG_CACHE")
    if not root:
        try:
            root = Path.home() / ".cache" / "easyrig"
        except (RuntimeError, KeyError):  # no home folder to be found: no disk cache
            return None
    return Path(root) / "reference"


_CODE_DIGEST: str | None = None
#: Data files (in ``rigging/data``) that the stored state is computed from besides the reference's
#: own arrays: the other registration templates and the expression units (the mouth-open unit).
_DATA_FILES = ("template.npz", "expression_units.json")


def _code_digest() -> str:
    """A digest of the source of every module of :mod:`rigging`, of :data:`_DATA_FILES` and of the
    numerical libraries' versions."""
    global _CODE_DIGEST
    if _CODE_DIGEST is None:
        import scipy
        import skimage

        h = hashlib.sha256()
        for mod in (np, scipy, skimage):
            h.update(f"{mod.__name__} {mod.__version__};".encode())
        here = Path(__file__).parent
        for p in sorted(here.glob("*.py")) + [here / "data" / n for n in _DATA_FILES]:
            h.update(p.name.encode())
            h.update(p.read_bytes() if p.is_file() else b"(none)")
        _CODE_DIGEST = h.hexdigest()
    return _CODE_DIGEST


def cache_key(arrays: tuple[np.ndarray, ...], image_size: tuple[int, int]) -> str:
    """The key of the data computed from the reference ``arrays`` at ``image_size`` by this code."""
    h = hashlib.sha256(f"easyrig refcache {FORMAT} {tuple(int(x) for x in image_size)};".encode())
    h.update(_code_digest().encode())
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _path(folder: Path, key: str) -> Path:
    return folder / f"{_PREFIX}{key[:32]}.bin"


#: A cache file: this magic, the number of arrays n and the pickle's length (little-endian uint64),
#: n (offset, length) pairs, the pickle (protocol 5) and, each at an offset that is a multiple of
#: _ALIGN, the raw bytes of the n arrays it holds out of band. Read back, the arrays are views of
#: the file mapped copy-on-write: only the pages a rig touches are read (from the page cache, many
#: at a time), where unpickling copied all 12 MB (about 13 ms and 3000 page faults of a fresh
#: process's first rig, measured).
_MAGIC = b"ERCACHE3"
_ALIGN = 64


def _dumps(state: dict[str, Any]) -> list:
    """The chunks of a cache file holding ``state`` (:data:`_MAGIC` says how it is laid out)."""
    buffers: list[pickle.PickleBuffer] = []
    body = pickle.dumps(state, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    head = 24 + 16 * len(raws)
    table, chunks, at = [], [], head + len(body)
    for r in raws:
        pad = -at % _ALIGN
        chunks += [b"\0" * pad, r]
        table += [at + pad, r.nbytes]
        at += pad + r.nbytes
    return [_MAGIC, np.array([len(raws), len(body), *table], dtype="<u8").tobytes(), body, *chunks]


def _loads(mm: mmap.mmap) -> Any:
    """The state in the mapped cache file ``mm`` (its arrays views of it); ValueError for a file
    that is not one, or is cut short."""
    size = len(mm)
    if size < 24 or mm[:8] != _MAGIC:
        raise ValueError("not a cache file of this format")
    n, blen = (int(x) for x in np.frombuffer(mm, dtype="<u8", count=2, offset=8))
    if 24 + 16 * n + blen > size:
        raise ValueError("cut short")
    table = np.frombuffer(mm, dtype="<u8", count=2 * n, offset=24).reshape(n, 2).astype(np.int64)
    if n and (table[:, 0] + table[:, 1]).max() > size:
        raise ValueError("cut short")
    view = memoryview(mm)
    body = view[24 + 16 * n:24 + 16 * n + blen]
    return pickle.loads(body, buffers=[view[o:o + ln] for o, ln in table])


def load(key: str) -> dict[str, Any] | None:
    """The state stored under ``key``, or None (no cache, no file, or one that does not read)."""
    folder = cache_dir()
    if folder is None:
        return None
    path = _path(folder, key)
    try:
        with open(path, "rb") as fh:
            # Copy-on-write: the arrays read are writable, as unpickled ones, and the file stays
            # as it is (it is replaced whole, never written in place: save()).
            mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_COPY)
        state = _loads(mm)
    except FileNotFoundError:
        return None
    except Exception as exc:  # noqa: BLE001 - a truncated, empty or foreign file: build again
        log.info("reference cache %s unreadable (%s); building it again", path, exc)
        return None
    if not isinstance(state, dict) or state.get("key") != key:
        log.info("reference cache %s is not this reference's; building it again", path)
        return None
    return state


def save(key: str, state: dict[str, Any]) -> Path | None:
    """Store ``state`` under ``key`` (written whole, then renamed: a reader never sees half a file).
    Returns the file, or None when the cache is off or the folder cannot be written."""
    folder = cache_dir()
    if folder is None:
        return None
    path = _path(folder, key)
    tmp = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=folder)
        with os.fdopen(fd, "wb") as fh:
            fh.writelines(_dumps({**state, "key": key}))
        os.replace(tmp, path)
        tmp = None
    except Exception as exc:  # noqa: BLE001 - a folder not writable, a disk full: build it next time
        log.info("reference cache not written to %s (%s)", folder, exc)
        return None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    _prune(folder, keep=path)
    return path


def _prune(folder: Path, keep: Path) -> None:
    """Remove all but the :data:`KEEP_FILES` newest cache files (``keep`` always stays)."""
    try:
        # (earlier formats' files too: refcache-*.pkl, whole pickles)
        files = sorted((p for p in folder.glob(f"{_PREFIX}*") if p.suffix in (".bin", ".pkl")),
                       key=lambda p: p.stat().st_mtime, reverse=True)
        for p in [f for f in files if f != keep][KEEP_FILES - 1:]:
            p.unlink()
    except OSError:
        pass


__all__ = ["CACHE_ENV", "cache_dir", "cache_key", "load", "save"]


if __name__ == "__main__":  # python -m rigging.refcache: prepare the built-in reference's data
    import time

    from rigging.pipeline import prepare_reference

    t = time.perf_counter()
    how = prepare_reference()
    print(f"reference data in {cache_dir()}: " + ", ".join(f"{m} {h}" for m, h in how.items())
          + f" ({time.perf_counter() - t:.1f} s)")
