"""Render the README picture: the reference face, shaded, posed with MakeHuman's mouth-open unit.

    python -m tools.readme_picture    # writes docs/reference_open_mouth.png
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

from rigging.reference import load_reference
from rigging.rig import fp_offsets_to_transforms
from shaders.renderer import render_rig_image
from tools import build_reference as br
from tools import makehuman as mh

OUT = Path(__file__).resolve().parent.parent / "docs" / "reference_open_mouth.png"


def main() -> int:
    rig = load_reference()
    disp = mh.target_displacement("targets/expression/units/caucasian/mouth-open.target.gz", len(mh.base_mesh().vertices))
    disp = disp[rig.vertex_ids][None] * mh.HM08_TO_METRES
    offsets = br.fp_displacements(disp, rig.faces, rig.fp_triangles, rig.fp_barycentric)[0]
    rest = render_rig_image(rig, None, size=(480, 540))
    posed = render_rig_image(rig, fp_offsets_to_transforms(offsets), size=(480, 540))
    OUT.parent.mkdir(exist_ok=True)
    Image.fromarray(np.hstack([rest, posed])).save(OUT)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
