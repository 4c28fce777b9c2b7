"""Helpers every subcommand shares: atomic output files, progress bars, JSON reading."""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

from rigging.errors import EasyrigError


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    Nothing half-written is ever left at ``path`` (DESIGN.md: write to a temporary file, then rename).
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise EasyrigError(f"{path}: the folder {parent} does not exist; create it or choose another output path")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=parent)
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the usual mode
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_json_atomic(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically."""
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2))


def read_json(path: str | os.PathLike, what: str) -> Any:
    """Read a JSON file, turning every failure into a one-line EasyrigError."""
    p = Path(path)
    if not p.is_file():
        raise EasyrigError(f"{p}: {what} file not found; check the path")
    try:
        return json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EasyrigError(f"{p}: {what} file is not valid JSON ({exc}); fix or regenerate it") from None


def progress_bar(desc: str, *, quiet: bool = False) -> tuple[Callable[[str, float], None], Callable[[], None]]:
    """A (callback, close) pair: ``callback(stage, fraction)`` drives a tqdm bar on stderr."""
    if quiet:
        return (lambda stage, fraction: None), (lambda: None)
    from tqdm import tqdm

    bar = tqdm(total=100, desc=desc, unit="%", leave=False, bar_format="{desc}: {bar} {n:.0f}% {postfix}")

    def update(stage: str, fraction: float) -> None:
        bar.n = max(0.0, min(100.0, 100.0 * float(fraction)))
        bar.set_postfix_str(stage, refresh=True)

    return update, bar.close
