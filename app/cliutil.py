"""Helpers every subcommand shares: atomic output files, progress bars, JSON reading."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

from rigging.errors import EasyrigError
from rigging.fileio import atomic_output

__all__ = ["atomic_output", "write_json_atomic", "read_json", "progress_bar"]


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
