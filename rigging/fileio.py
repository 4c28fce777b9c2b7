"""Atomic output files: write beside the target, then rename, so nothing is ever half-written."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

from rigging.errors import EasyrigError


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, suffix: str | None = None,
                  error: type[Exception] = EasyrigError) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    The temporary file gets the usual permissions (0666 less the umask), as a plain ``open`` would.
    ``error`` is raised, with a one-line message, when the folder is missing or not writable.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise error(f"{path}: the folder {parent} does not exist; create it or choose another output path")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp", dir=parent)
    except OSError as exc:
        raise error(f"{path}: cannot write in {parent} ({exc.strerror}); choose a writable folder") from None
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        try:
            os.replace(tmp_path, path)
        except OSError as exc:
            raise error(f"{path}: cannot write the file ({exc.strerror}); check the path and free space") from None
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, error: type[Exception] = EasyrigError) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_output`)."""
    with atomic_output(path, error=error) as tmp:
        try:
            tmp.write_bytes(data)
        except OSError as exc:
            raise error(f"{path}: cannot write the file ({exc.strerror}); check the path and free space") from None
