"""Run the Khronos glTF-Validator (npm package ``gltf-validator``) on a file and return its report.

The package is a JavaScript library; this module runs it with ``node`` from a cache folder:

    npm install --prefix ~/.cache/easyrig/node gltf-validator

``EASYRIG_CACHE`` moves the cache (default ``~/.cache/easyrig``), as for tools/makehuman.py.
Run as a script, it prints the report of each file given and exits with 1 if any has errors or
warnings.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

#: The validator's severities: 0 error, 1 warning, 2 info, 3 hint.
ERROR, WARNING, INFO, HINT = 0, 1, 2, 3

_SCRIPT = r"""
const fs = require('fs');
const validator = require(process.argv[1]);
const data = fs.readFileSync(process.argv[2]);
validator.validateBytes(new Uint8Array(data), {uri: process.argv[2], maxIssues: 0})
  .then((report) => { process.stdout.write(JSON.stringify(report)); })
  .catch((error) => { process.stderr.write(String(error)); process.exit(3); });
"""


class ValidatorUnavailable(RuntimeError):
    """node or the gltf-validator package is not installed; the message says how to install it."""


def node_prefix() -> Path:
    """The npm prefix folder the validator is installed under."""
    cache = Path(os.environ.get("EASYRIG_CACHE", Path.home() / ".cache" / "easyrig"))
    return cache / "node"


def validator_package() -> Path:
    """Path of the installed ``gltf-validator`` package; ValidatorUnavailable when missing."""
    if shutil.which("node") is None:
        raise ValidatorUnavailable("node is not on PATH; install Node.js (Debian: apt-get install nodejs npm)")
    package = node_prefix() / "node_modules" / "gltf-validator"
    if not (package / "package.json").is_file():
        raise ValidatorUnavailable(
            f"the gltf-validator npm package is not installed under {node_prefix()}; "
            f"run: npm install --prefix {node_prefix()} gltf-validator"
        )
    return package


def validator_available() -> bool:
    """True when node and the gltf-validator package are both installed."""
    try:
        validator_package()
    except ValidatorUnavailable:
        return False
    return True


def validate_glb(path: str | os.PathLike, *, timeout: float = 120.0) -> dict[str, Any]:
    """The validator's JSON report of a .glb or .gltf file.

    The report's ``issues`` holds ``numErrors``, ``numWarnings``, ``numInfos``, ``numHints`` and a
    ``messages`` list (``code``, ``message``, ``severity``, ``pointer``).

    Raises
    ------
    ValidatorUnavailable
        When node or the package is missing.
    FileNotFoundError
        When ``path`` does not exist.
    RuntimeError
        When the validator cannot run on the file (not glTF at all, or node failed).
    """
    package = validator_package()
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such file to validate")
    proc = subprocess.run(
        ["node", "-e", _SCRIPT, str(package), str(p)],
        capture_output=True, text=True, timeout=timeout, check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{p}: gltf-validator failed (exit {proc.returncode}): {proc.stderr.strip()[:500]}")
    return json.loads(proc.stdout)


def problems(report: dict[str, Any], *, max_severity: int = WARNING) -> list[str]:
    """``"CODE at POINTER: message"`` for every issue at ``max_severity`` or worse (default: warnings)."""
    return [
        f"{m['code']} at {m.get('pointer', '?')}: {m['message']}"
        for m in report.get("issues", {}).get("messages", [])
        if m["severity"] <= max_severity
    ]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args:
        sys.stderr.write("usage: python -m tools.gltf_validate FILE.glb [...]\n")
        return 2
    status = 0
    for name in args:
        report = validate_glb(name)
        issues = report["issues"]
        sys.stdout.write(f"{name}: {issues['numErrors']} errors, {issues['numWarnings']} warnings, "
                         f"{issues['numInfos']} infos, {issues['numHints']} hints\n")
        for line in problems(report, max_severity=HINT):
            sys.stdout.write(f"  {line}\n")
        if issues["numErrors"] or issues["numWarnings"]:
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
