"""``easyrig pose RIG.glb --offsets OFFSETS.json -o POSED.obj``: CPU skinning of a rig by FP offsets."""
from __future__ import annotations

import argparse

from rigging.errors import EasyrigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pose", help="pose a rig by moving its feature points (CPU skinning)",
                       description="Move FPs by [dx, dy, dz] (rig units) and write the skinned mesh.")
    p.add_argument("rig", metavar="RIG.glb")
    p.add_argument("--offsets", required=True, metavar="OFFSETS.json",
                   help='JSON object mapping FP name to [dx, dy, dz], e.g. {"chin": [0, -0.01, 0]}')
    p.add_argument("-o", "--output", required=True, metavar="POSED.obj", help="mesh to write (.obj, .ply, .stl, .off)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.cliutil import read_json
    from rigging.mesh import save_mesh
    from rigging.rig import fp_offsets_to_transforms
    from rigging.rigfile import read_rig
    from rigging.skinning import skin_rig

    offsets = read_json(args.offsets, "offsets")
    if not isinstance(offsets, dict):
        raise EasyrigError(f"{args.offsets}: offsets must be a JSON object mapping FP name to [dx, dy, dz]")
    rig = read_rig(args.rig)
    try:
        transforms = fp_offsets_to_transforms(offsets)
    except ValueError as exc:
        raise EasyrigError(f"{args.offsets}: {exc}") from None
    posed = skin_rig(rig, transforms)
    save_mesh((posed, rig.faces), args.output)
    print(f"wrote {args.output} ({len(posed)} vertices, {len(offsets)} FPs moved)")
    return 0
