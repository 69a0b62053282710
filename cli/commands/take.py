"""`take init` and `take info`: create a take from existing footage, check one and print it."""
from __future__ import annotations

import json

from ..arguments import pairs


def cmd_take_init(args) -> int:
    from ...core.footage.take import create_take

    take = create_take(args.dir, calibration=args.calibration, sources=pairs(args.source, "--source"),
                       timestamps=pairs(args.timestamps, "--timestamps"), fps=args.fps,
                       offsets_s=pairs(args.offset, "--offset", float), name=args.name,
                       calibration_format=args.calibration_format, calibration_units=args.units,
                       overwrite=args.force)
    print(f"wrote {take.file}")
    return print_take(take)


def print_take(take) -> int:
    tb = take.time_base
    s = tb.summary()
    print(f"take {take.name}: {len(take.cameras)} cameras, {s['n_sets']} frame sets at {s['fps']:g} fps "
          f"({s['fps_source']}), {s['complete_sets']} complete")
    for cam, info in zip(take.rig, s["cameras"]):
        hfov, vfov = cam.fov_deg()
        src = take.sources[cam.name]
        print(f"  {cam.name}: {src.kind} {src.width}x{src.height}, {info['recorded_frames']} frames, "
              f"{info['dropped_frames']} dropped {info['dropped_slots'][:10]}, fov {hfov:.2f}x{vfov:.2f} deg, "
              f"sync residual max {1e6 * (info['max_residual_s'] or 0):.1f} us")
    for note in s["notes"]:
        print(f"  note: {note}")
    return 0


def cmd_take_info(args) -> int:
    from ...core.footage.take import load_take

    take = load_take(args.take)
    take.validate()
    if args.json:
        print(json.dumps(take.time_base.summary(), indent=2))
        return 0
    return print_take(take)


def add_parser(sub) -> None:
    take = sub.add_parser("take", help="create or inspect a take").add_subparsers(dest="take_cmd", required=True,
                                                                                 metavar="ACTION")
    init = take.add_parser("init", help="create DIR/take.toml from existing footage and calibration",
                           description="Create a take from existing files; footage is not copied. Everything "
                                       "is opened and checked before take.toml is written.")
    init.add_argument("dir", help="take folder (created if needed)")
    init.add_argument("--calibration", required=True, help="rig calibration (Anipose calibration.toml, OpenCV "
                                                          "YAML/XML, COLMAP text folder, Caliscope camera_array.toml)")
    init.add_argument("--calibration-format", choices=["anipose", "opencv", "colmap", "caliscope"],
                      help="format of --calibration (default: from the file)")
    init.add_argument("--units", default="m", choices=["m", "cm", "mm", "in"],
                      help="unit of the calibration's translations (default m)")
    init.add_argument("--source", action="append", metavar="NAME=PATH", required=True,
                      help="frame source of camera NAME: a video file, an image folder or a glob; repeat per camera")
    init.add_argument("--timestamps", action="append", metavar="NAME=CSV",
                      help="per-frame timestamps of camera NAME (CSV with header frame,time_s)")
    init.add_argument("--offset", action="append", metavar="NAME=SECONDS", help="constant time offset of NAME")
    init.add_argument("--fps", type=float, help="frame rate of the common time base")
    init.add_argument("--name", help="take name (default: the folder name)")
    init.add_argument("--force", action="store_true", help="replace an existing take.toml")
    init.set_defaults(func=cmd_take_init)
    info = take.add_parser("info", help="check a take and print its cameras and time base")
    info.add_argument("take", help="take folder or take.toml")
    info.add_argument("--json", action="store_true", help="print the time-base summary as JSON")
    info.set_defaults(func=cmd_take_info)
