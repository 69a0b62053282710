"""`rig convert` and `rig info`: rig calibrations between formats, and their figures (paper Table 4)."""
from __future__ import annotations



def cmd_rig_convert(args) -> int:
    from ...core.geometry.rig_io import load_rig, save_rig

    rig = load_rig(args.input, format=args.from_format, units=args.units)
    out = save_rig(rig, args.output, format=args.to_format)
    print(f"wrote {out} ({len(rig)} cameras)")
    return 0


def cmd_rig_info(args) -> int:
    from ...core.geometry.rig_io import load_rig

    rig = load_rig(args.calibration, format=args.format, units=args.units)
    for cam, rel in zip(rig, rig.relative_to_first()):
        h, v = cam.fov_deg()
        print(f"{cam.name}: {cam.width}x{cam.height} fx={cam.fx:.3f} fy={cam.fy:.3f} cx={cam.cx:.3f} "
              f"cy={cam.cy:.3f} hFOV={h:.2f} vFOV={v:.2f} d1={rel['distance_m']:.4f} m "
              f"theta1={rel['angle_deg']:.2f} deg")
    return 0


def add_parser(sub) -> None:
    rig = sub.add_parser("rig", help="read, convert and inspect rig calibrations").add_subparsers(
        dest="rig_cmd", required=True, metavar="ACTION")
    conv = rig.add_parser("convert", help="convert a calibration between formats")
    conv.add_argument("input")
    conv.add_argument("output", help="file (.toml Anipose, .yaml/.xml OpenCV) or folder (COLMAP text)")
    conv.add_argument("--from", dest="from_format", choices=["anipose", "opencv", "colmap", "caliscope"])
    conv.add_argument("--to", dest="to_format", choices=["anipose", "opencv", "colmap"])
    conv.add_argument("--units", default="m", choices=["m", "cm", "mm", "in"], help="unit of the input's translations")
    conv.set_defaults(func=cmd_rig_convert)
    rinfo = rig.add_parser("info", help="print intrinsics, fields of view and baselines (paper Table 4)")
    rinfo.add_argument("calibration")
    rinfo.add_argument("--format", choices=["anipose", "opencv", "colmap", "caliscope"])
    rinfo.add_argument("--units", default="m", choices=["m", "cm", "mm", "in"])
    rinfo.set_defaults(func=cmd_rig_info)
