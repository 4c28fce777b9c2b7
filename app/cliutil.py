"""Helpers every subcommand shares: atomic output files, progress bars, JSON reading."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

from rigging.errors import EasyrigError
from rigging.fileio import atomic_output

__all__ = ["atomic_output", "write_json_atomic", "read_json", "progress_bar", "tune_allocator"]

#: glibc's mallopt parameters (malloc.h) and the values :func:`tune_allocator` sets.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: Blocks up to this size come from the heap (glibc's largest allowed on 64 bits), not from a fresh
#: mapping each time ...
MMAP_THRESHOLD = 32 << 20
#: ... and up to this much freed memory at the heap's top is kept for the next allocation.
TRIM_THRESHOLD = 256 << 20


def tune_allocator() -> bool:
    """Keep freed memory for reuse instead of handing it back to the kernel at once (glibc only;
    ``EASYRIG_MALLOC_TUNING=0`` leaves the defaults). The rigging's numpy temporaries are of 0.1-30 MB
    and come and go hundreds of times per rig; by default glibc maps each of them afresh, so every
    one costs page faults. Measured on fresh ``easyrig rig`` processes (this machine, alternating):
    at 12k triangles 26k page faults -> 12k (load and rig 0.42-0.48 s -> 0.39-0.42 s; a second rig
    in the same process 8.5k faults -> 1.4k); at 200k the report's total 3.04-3.18 s -> 2.75-2.91 s.
    Memory held stays within the process's peak. Returns whether the settings took."""
    if os.environ.get("EASYRIG_MALLOC_TUNING", "1").strip() in ("0", "off"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(libc.mallopt(_M_TRIM_THRESHOLD,
                                                                                           TRIM_THRESHOLD))
    except (OSError, AttributeError):  # not glibc
        return False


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

    bar = tqdm(total=100, desc=desc, leave=False, bar_format="{desc} {bar} {n:.0f}%")

    def update(stage: str, fraction: float) -> None:
        bar.set_description_str(f"{desc}: {stage:<12}", refresh=False)
        bar.n = max(0.0, min(100.0, 100.0 * float(fraction)))
        bar.refresh()

    return update, bar.close
