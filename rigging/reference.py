"""The built-in reference face rig (MakeHuman hm08, CC0), shipped as ``rigging/data/reference.glb``.

Built by ``python -m tools.build_reference`` (see that script for how the FPs and weights were
chosen). Units: metres; +Y up; the face looks toward +Z.
"""
from __future__ import annotations

import copy
import functools
from pathlib import Path

from rigging.rig import Rig

#: Where the reference rig ships inside the package.
REFERENCE_PATH = Path(__file__).resolve().parent / "data" / "reference.glb"

CREDIT = (
    "Reference face: MakeHuman hm08 base mesh, weights and expression units, CC0 "
    "(Data Collection AB, Joel Palmius, Jonas Hauquier; makehumancommunity.org)."
)


@functools.lru_cache(maxsize=1)
def _cached() -> Rig:
    from rigging.rigfile import read_rig

    return read_rig(REFERENCE_PATH)


def load_reference() -> Rig:
    """A fresh copy of the reference rig (callers may modify it freely)."""
    return copy.deepcopy(_cached())
