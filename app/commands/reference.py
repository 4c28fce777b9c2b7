"""``easyrig reference -o REF.glb``: export the built-in reference rig."""
from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reference", help="export the built-in reference rig (MakeHuman hm08, CC0)",
                       description="Write the built-in reference face rig to a glTF binary file.")
    p.add_argument("-o", "--output", required=True, metavar="REF.glb", help="rig file to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rigging.reference import load_reference
    from rigging.rigfile import write_rig

    rig = load_reference()
    write_rig(rig, args.output)
    print(f"wrote the reference rig ({len(rig.vertices)} vertices, 31 joints) to {args.output}")
    return 0
