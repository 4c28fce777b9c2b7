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
"""
from __future__ import annotations

import json

import numpy as np

from rigging.reference import TEMPLATE_PATH, load_reference
from tools import makehuman
from tools.evalfaces import ETHNICITIES


def default_human_targets() -> dict[str, float]:
    """Target path -> weight of MakeHuman's default human (see the module docstring)."""
    w = {}
    for e in ETHNICITIES:
        for g in ("female", "male"):
            w[f"targets/macrodetails/{e}-{g}-young.target.gz"] = 0.5 / len(ETHNICITIES)
    return w


def build() -> dict:
    ref = load_reference()
    base = makehuman.base_mesh()
    targets = default_human_targets()
    morphed = base.vertices.copy()
    for path in sorted(targets):
        idx, off = makehuman.read_target(path)
        np.add.at(morphed, idx, targets[path] * off)
    v = morphed[ref.vertex_ids] * makehuman.HM08_TO_METRES
    # The head centre (the root joint's pivot) follows the morph by the affine map that best
    # carries the reference's vertices onto the template's.
    a = np.c_[ref.vertices, np.ones(len(v))]
    m, *_ = np.linalg.lstsq(a, v, rcond=None)
    head = np.r_[ref.head_position, 1.0] @ m
    moved = np.linalg.norm(v - ref.vertices, axis=1) / ref.iod
    return {"vertices": v.astype(np.float32), "head_position": head, "targets": targets,
            "moved_iod": (float(np.median(moved)), float(moved.max()))}


def main() -> None:
    t = build()
    np.savez_compressed(TEMPLATE_PATH, vertices=t["vertices"], head_position=t["head_position"],
                        targets=json.dumps(t["targets"]),
                        credit="MakeHuman hm08 base mesh and macro targets, CC0 (makehumancommunity.org)")
    print(f"wrote {TEMPLATE_PATH}: {len(t['vertices'])} vertices, moved from the base mesh by median "
          f"{t['moved_iod'][0]:.3f}, max {t['moved_iod'][1]:.3f} IOD")


if __name__ == "__main__":
    main()
