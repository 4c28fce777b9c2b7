"""Build the registration template of the built-in reference: the reference face as MakeHuman's
default human (CC0 data), written to ``rigging/data/template.npz``.

    python -m tools.build_template

Why. The reference rig is hm08's base mesh (DESIGN.md), the zero point of MakeHuman's shape
targets. MakeHuman never shows that mesh as a person: every human it makes carries its macro
targets (ethnicity x gender x age, whose weights always sum to one), and its default human is
gender 0.5, age 0.5 (25 years: all "young"), muscle and weight 0.5 (the empty "average" targets)
and the three ethnicities at a third each. Registered against the bare base mesh, the smooth-skin
feature points (cheeks, brows, upper-lip halfway points) kept the base mesh's proportions: on the
development faces their error was the same vector face after face (cheeks 4 % of the IOD too low,
upper-lip halfway points 3 % too high), i.e. the difference between the base mesh and a real face,
which no amount of geometry matching recovers on featureless skin.

What. The same vertices, triangles, FP anchors (triangle + barycentric) and weights as the
reference; only the vertex positions change, to the default human's. ``rigging.pipeline`` registers
every target against this template when the reference is the built-in one (the rig's meaning is
unchanged: the same FPs, anchored to the same hm08 triangles, and the same weights per vertex).
The default human is MakeHuman's own, not a fit to any evaluation set.

Children. The same default human at younger ages (MakeHuman's age slider: 0 is 1 year, 0.1875 is
11 years, 0.5 is 25 years, linear between; its "baby", "child" and "young" macros, whose
universal targets of average muscle and weight are empty), stored beside it
(:data:`AGE_TEMPLATES`). A child's face is not an adult's scaled: the eyes sit lower on a larger
cranium, the nose and jaw are small; registered
against the adult, 1-year-olds rigged at 5.6 % of the IOD (median FP error over 6 faces, max
10.3 %) and 6-year-olds at 2.8 %, against 2.3 % and 1.9 % against a template of their own age.
``rigging.frame.align_to_reference`` picks the template whose surface the target fits best.

Ethnicities. The default human mixes MakeHuman's three ethnicities at a third each; a face of one
ethnicity alone (its slider at 1) differs from it by a little, each in its own way (a flatter nose
bridge, fuller lips): registered against the mix, 60 asian targets rigged at 3.02 % of the IOD
(median), against 1.92 % with the asian default human forced. The same default human of each
ethnicity alone is stored too (:data:`ETHNIC_TEMPLATES`), and compared with the default one from
the same placement (``rigging.frame._pick_template``'s siblings).
"""
from __future__ import annotations

import json

import numpy as np

from rigging.reference import TEMPLATE_PATH, load_reference
from rigging.rig import fp_index
from tools import makehuman
from tools.evalfaces import ETHNICITIES, age_macros, check_ethnicity, morphed_base


#: The younger templates: name -> MakeHuman age slider value (see the module docstring).
AGE_TEMPLATES: dict[str, float] = {"age11": 0.1875, "age6": 0.09375, "age1": 0.0}


#: The one-ethnicity templates: the default human (25 years) with one of MakeHuman's ethnicities at
#: full weight instead of the three at a third each (see the module docstring).
ETHNIC_TEMPLATES: tuple[str, ...] = ETHNICITIES


def default_human_targets(age: float = 0.5, ethnicity: str | None = None) -> dict[str, float]:
    """Target path -> weight of MakeHuman's default human (see the module docstring) at MakeHuman's
    age slider value ``age`` (0.5: 25 years, the default), of the three ethnicities at a third each
    or of ``ethnicity`` alone."""
    if ethnicity is not None:
        check_ethnicity(ethnicity)
    w: dict[str, float] = {}

    def add(path: str, x: float) -> None:
        if x > 0:
            w[path] = w.get(path, 0.0) + x

    for a, wa in age_macros(age).items():
        for g in ("female", "male"):
            for e in ETHNICITIES:
                share = 1.0 / len(ETHNICITIES) if ethnicity is None else float(e == ethnicity)
                add(f"targets/macrodetails/{e}-{g}-{a}.target.gz", 0.5 * share * wa)
    # (The universal targets of average muscle and weight, the default's, are empty at every age.)
    return w


def build(age: float = 0.5, ethnicity: str | None = None) -> dict:
    ref = load_reference()
    targets = default_human_targets(age, ethnicity)
    v = morphed_base(targets)[ref.vertex_ids] * makehuman.HM08_TO_METRES
    # The head centre (the root joint's pivot) follows the morph by the affine map that best
    # carries the reference's vertices onto the template's.
    a = np.c_[ref.vertices, np.ones(len(v))]
    m, *_ = np.linalg.lstsq(a, v, rcond=None)
    head = np.r_[ref.head_position, 1.0] @ m
    moved = np.linalg.norm(v - ref.vertices, axis=1) / ref.iod
    return {"vertices": v.astype(np.float32), "head_position": head, "targets": targets,
            "moved_iod": (float(np.median(moved)), float(moved.max()))}


#: The younger templates are stored moved onto the default human by the similarity that best
#: carries their face (the vertices within this distance of an FP, in IOD) onto its: a child's head
#: is smaller and its face lower, and the frame search refits the default human's placement of a
#: target against them (the rig's frame is the target's own, so this changes nothing else).
ALIGN_RADIUS_IOD = 1.0


def aligned_to(t: dict, adult: dict) -> dict:
    """Template ``t`` (:func:`build`) moved by the similarity fitting its face onto ``adult``'s."""
    from rigging.rbf import fit_similarity

    ref = load_reference()
    tri = ref.faces[ref.fp_triangles]
    fp = np.einsum("fk,fkd->fd", ref.fp_barycentric, adult["vertices"].astype(np.float64)[tri])
    iod = float(np.linalg.norm(fp[fp_index("eye_outer_l")] - fp[fp_index("eye_outer_r")]))
    d = np.linalg.norm(adult["vertices"][:, None, :] - fp[None], axis=2).min(1)
    face = d < ALIGN_RADIUS_IOD * iod
    sim = fit_similarity(t["vertices"][face].astype(np.float64), adult["vertices"][face].astype(np.float64))
    v = sim(t["vertices"].astype(np.float64))
    moved = np.linalg.norm(v - adult["vertices"], axis=1)[face] / iod
    return {**t, "vertices": v.astype(np.float32), "head_position": sim(t["head_position"][None])[0],
            "moved_iod": (float(np.median(moved)), float(moved.max()))}


def main() -> None:
    t = build()
    arrays = {"vertices": t["vertices"], "head_position": t["head_position"], "targets": json.dumps(t["targets"])}
    print(f"default human: {len(t['vertices'])} vertices, moved from the base mesh by median "
          f"{t['moved_iod'][0]:.3f}, max {t['moved_iod'][1]:.3f} IOD")
    others = [(f"{name} (age slider {age})", name, {"age": age}) for name, age in AGE_TEMPLATES.items()]
    others += [(name, name, {"ethnicity": name}) for name in ETHNIC_TEMPLATES]
    for label, name, how in others:
        a = aligned_to(build(**how), t)
        arrays.update({f"vertices_{name}": a["vertices"], f"head_position_{name}": a["head_position"],
                       f"targets_{name}": json.dumps(a["targets"])})
        print(f"{label}: {a['moved_iod'][0]:.3f} IOD from the default human (median, moved onto it), "
              f"max {a['moved_iod'][1]:.3f}")
    np.savez_compressed(TEMPLATE_PATH, **arrays, ages=json.dumps(AGE_TEMPLATES),
                        ethnicities=json.dumps(list(ETHNIC_TEMPLATES)),
                        credit="MakeHuman hm08 base mesh and macro targets, CC0 (makehumancommunity.org)")
    print(f"wrote {TEMPLATE_PATH}")


if __name__ == "__main__":
    main()
