"""`blend`: a .blend of a take with the bpy module."""
from __future__ import annotations



def cmd_blend(args) -> int:
    from ..blend_file import build_blend

    result = build_blend(args.take, args.output, footage=not args.no_footage)
    print(f"wrote {result['blend']}: {len(result['cameras'])} cameras, {result['n_sets']} frame sets")
    for note in result["notes"]:
        print(f"  note: {note}")
    return 0


def add_parser(sub) -> None:
    blend = sub.add_parser("blend", help="build a .blend of a take (cameras, footage, time base) with the bpy module")
    blend.add_argument("take", help="take folder or take.toml")
    blend.add_argument("-o", "--output", required=True, help="the .blend to write")
    blend.add_argument("--no-footage", action="store_true", help="cameras only, no background footage")
    blend.set_defaults(func=cmd_blend)
