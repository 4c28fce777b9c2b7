"""Build the built-in sample face: a MakeHuman variant that is not the reference (CC0).

    python -m tools.build_sample     # writes rigging/data/sample_face.obj and sample_face_truth.json

The sample is evaluation face seed :data:`SAMPLE_SEED`, re-tessellated (a connectivity of its own,
so the transfer has real work to do) and in centimetres, shifted off the origin: what a user's
export from a modelling tool looks like. Its ground-truth FPs ship beside it so the quick start can
print how far the automatic rig landed from them.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from rigging.mesh import save_mesh
from rigging.rig import FP_NAMES
from tools import evalfaces

#: Seed of the sample face (chosen once; not one of the benchmark seeds).
SAMPLE_SEED = 90210
SAMPLE_VARIANT = "retessellated/cm_shifted"
DATA = Path(__file__).resolve().parent.parent / "rigging" / "data"


def main() -> int:
    face = evalfaces.make_face(SAMPLE_SEED, units=())
    (sample,) = evalfaces.make_variants(face, seed=SAMPLE_SEED, variants=[SAMPLE_VARIANT])
    save_mesh((sample.vertices, sample.faces), DATA / "sample_face.obj")
    truth = {
        "credit": "MakeHuman hm08 variant (CC0), made by tools/build_sample.py",
        "seed": SAMPLE_SEED,
        "variant": SAMPLE_VARIANT,
        "units": "cm",
        "feature_points": {n: p.round(6).tolist() for n, p in zip(FP_NAMES, sample.fp_true)},
    }
    (DATA / "sample_face_truth.json").write_text(json.dumps(truth, indent=1))
    print(f"wrote {DATA / 'sample_face.obj'} ({len(sample.vertices)} vertices, {len(sample.faces)} triangles)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
