"""The built-in reference face rig (MakeHuman hm08, CC0), shipped as ``rigging/data/reference.glb``.

Built by ``python -m tools.build_reference`` (see that script for how the FPs and weights were
chosen). Units: metres; +Y up; the face looks toward +Z.
"""
from __future__ import annotations

import copy
import functools
import json
from pathlib import Path

import numpy as np

from rigging.rig import Rig
from rigging.rigfile import read_rig

#: Where the reference rig ships inside the package.
REFERENCE_PATH = Path(__file__).resolve().parent / "data" / "reference.glb"

CREDIT = (
    "Reference face: MakeHuman hm08 base mesh, weights and expression units, CC0 "
    "(Data Collection AB, Joel Palmius, Jonas Hauquier; makehumancommunity.org)."
)


@functools.lru_cache(maxsize=1)
def _cached() -> Rig:
    return read_rig(REFERENCE_PATH)


def load_reference() -> Rig:
    """A fresh copy of the reference rig (callers may modify it freely)."""
    return copy.deepcopy(_cached())


#: The registration template: the reference's vertices as MakeHuman's default human
#: (``tools/build_template.py``, which says why).
TEMPLATE_PATH = REFERENCE_PATH.with_name("template.npz")


#: The registration templates, by the name of their arrays in :data:`TEMPLATE_PATH`: the default
#: human (25 years) first, then the same human at 11, 6 and 1 year, then of one ethnicity alone
#: (:data:`ETHNIC_TEMPLATE_NAMES`; ``tools/build_template.py``).
ETHNIC_TEMPLATE_NAMES = ("african", "asian", "caucasian")
TEMPLATE_NAMES = ("", "age11", "age6", "age1", *ETHNIC_TEMPLATE_NAMES)


def _template(name: str = "") -> Rig:
    """The registration template ``name`` (of :data:`TEMPLATE_NAMES`), one object per process."""
    return _load_template(name)  # (the cache keyed on the name alone: _template() is _template(""))


@functools.lru_cache(maxsize=None)
def _load_template(name: str) -> Rig:
    ref = _cached()
    sfx = f"_{name}" if name else ""
    with np.load(TEMPLATE_PATH) as z:
        v = z["vertices" + sfx].astype(np.float64)
        head = z["head_position" + sfx].astype(np.float64)
    tri = ref.faces[ref.fp_triangles]
    fp = np.einsum("fk,fkd->fd", ref.fp_barycentric, v[tri])
    if name in ETHNIC_TEMPLATE_NAMES:
        what = f"MakeHuman default human, {name}"
    else:
        years = name.removeprefix("age")
        what = "MakeHuman default human" + (f" at {years} year{'s' * (years != '1')}" if name else "")
    return Rig(vertices=v, faces=ref.faces, fp_positions=fp, head_position=head, joints=ref.joints,
               weights=ref.weights, fp_triangles=ref.fp_triangles, fp_barycentric=ref.fp_barycentric,
               vertex_ids=ref.vertex_ids, extras={**ref.extras, "registration_template": what})


def is_builtin(rig: Rig) -> bool:
    """Whether ``rig`` is the built-in reference (or a copy of it, read back from a rig file)."""
    ref = _cached()
    return (rig is ref or (rig.vertices.shape == ref.vertices.shape and rig.faces.shape == ref.faces.shape
                           and np.array_equal(rig.faces, ref.faces)
                           and np.allclose(rig.vertices, ref.vertices, rtol=0.0, atol=1e-6)
                           and np.allclose(rig.fp_positions, ref.fp_positions, rtol=0.0, atol=1e-6)
                           and np.array_equal(rig.joints, ref.joints)
                           and np.allclose(rig.weights, ref.weights, rtol=0.0, atol=1e-6)))


def registration_rig(rig: Rig) -> Rig:
    """The rig to register targets against: for the built-in reference, the same rig on MakeHuman's
    default human (:data:`TEMPLATE_PATH`: same triangles, FP anchors and weights, the vertices
    moved); any other reference as it is. One shared object per process (callers must not modify it)."""
    return _template() if is_builtin(rig) else rig


def registration_templates(rig: Rig) -> tuple[Rig, ...]:
    """The rigs a target may be registered against: for the built-in reference, its registration
    rig (:func:`registration_rig`) and the same at the younger ages and of one ethnicity alone, in
    the order of :data:`TEMPLATE_NAMES` (same triangles, FP anchors and weights); any other
    reference alone. Shared objects, as
    :func:`registration_rig`'s."""
    return tuple(_template(n) for n in TEMPLATE_NAMES) if is_builtin(rig) else (rig,)


def registration_template(name: str) -> Rig:
    """The built-in reference's registration rig ``name`` (of :data:`TEMPLATE_NAMES`; "" is
    :func:`registration_rig`'s), a shared object as theirs."""
    if name not in TEMPLATE_NAMES:
        raise ValueError(f"no registration template {name!r}; there are {TEMPLATE_NAMES}")
    return _template(name)


def is_ethnic_template(rig: Rig) -> bool:
    """Whether ``rig`` is one of the built-in reference's one-ethnicity registration rigs
    (:data:`ETHNIC_TEMPLATE_NAMES`)."""
    return any(rig is _template(n) for n in ETHNIC_TEMPLATE_NAMES)


def is_registration_template(rig: Rig) -> bool:
    """Whether ``rig`` is one of the built-in reference's registration rigs (:func:`registration_templates`)."""
    return any(rig is _template(n) for n in TEMPLATE_NAMES)


#: The built-in sample face (a MakeHuman variant, CC0; tools/build_sample.py) and its true FPs.
SAMPLE_PATH = REFERENCE_PATH.with_name("sample_face.obj")
SAMPLE_TRUTH_PATH = REFERENCE_PATH.with_name("sample_face_truth.json")

#: FP motion of MakeHuman's 34 caucasian expression units on the reference (tools/build_reference.py).
EXPRESSION_UNITS_PATH = REFERENCE_PATH.with_name("expression_units.json")


@functools.lru_cache(maxsize=1)
def _units() -> tuple[tuple[str, ...], np.ndarray]:
    data = json.loads(EXPRESSION_UNITS_PATH.read_text())
    names = tuple(data["expressions"])
    return names, np.array([data["expressions"][n] for n in names], dtype=np.float64)


def expression_units() -> tuple[tuple[str, ...], np.ndarray]:
    """Names and (34, 30, 3) float64 FP displacements (metres) of MakeHuman's expression units.

    Each is the motion of the reference's FP anchors under the unit at full strength; scale by a
    target's IOD over the reference's to drive another face.
    """
    names, units = _units()
    return names, units.copy()
