"""`fea`: an FEA canopy mesh aligned with the clouds and compared."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..arguments import point


def pool_arg(text: str):
    if text == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give auto or a whole number of frame sets") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text}: give auto or a whole number >= 0")
    return n


def cmd_fea(args) -> int:
    from ...core.jobs import run_job
    from ...core.reconstruction.reconstruct_job import parse_frames
    from ...core.footage.take import load_take

    take = load_take(args.take)
    frames = parse_frames(args.frames, take.time_base.n_sets) if args.frames else None
    s = run_job("fea", take, {"mesh": args.mesh, "units": args.units, "align": args.align, "frames": frames,
                              "pivot": point(args.pivot, "--pivot", 3) if args.pivot else None, "pool": args.pool,
                              "axial": args.axial, "fit_scale": args.fit_scale, "align_kind": args.align_points})
    w = s["window"]
    print(f"FEA {Path(args.mesh).name} ({args.units}), align {args.align}: {len(s['frames'])} frame sets"
          + (f", {len(s['failed'])} failed" if s["failed"] else ""))
    print(f"  signed distance of the triplet points (positive outward): mean {w['mean_signed_m']:+.4f} m, "
          f"std {w['std_m']:.4f}, RMS {w['rms_m']:.4f}, p05 {w['p05_m']:+.4f}, p50 {w['p50_m']:+.4f}, "
          f"p95 {w['p95_m']:+.4f} m over {w['n_points']} points")
    fit = (s.get("window_fit") or {}).get("fitted", {})
    if "offset" in fit:
        o = fit["offset"]
        print(f"  fitted normal offset of the measured surface from the FEA surface (positive outward): "
              f"{o['value']:+.4f} m ± {o['sigma']:.4f} (the robust, weighted reading; per frame in fit.csv)")
    for key, value in s["extent_differences_median"].items():
        print(f"  {key.replace('_', ' ')}: {value:+.3f}")
    for k, why in s["failed"].items():
        print(f"  frame {k}: {why}")
    print(f"wrote {s['comparison_csv']} and alignment.json")
    return 0


def add_parser(sub) -> None:
    fea = sub.add_parser("fea", help="align an FEA canopy mesh to the measured clouds and compare",
                         description="Reads an FEA canopy (meshio formats, LS-DYNA decks, CSV r,z profiles), aligns "
                                     "it to each frame set's triplet cloud (vent and canopy axis, then a weighted, "
                                     "robust fit along the lines of sight pooled over neighbouring frame sets, scale "
                                     "held) and writes TAKE/analysis/fea/comparison.csv, fit.csv, alignment.json and "
                                     "histogram.png. Not built yet: scaled alignment.")
    fea.add_argument("take", help="take folder or take.toml")
    fea.add_argument("--mesh", required=True, help="the FEA canopy file")
    fea.add_argument("--units", default="m", choices=["mm", "m", "in"], help="units of the mesh (default m)")
    fea.add_argument("--align", default="icp", choices=["none", "axis", "icp"],
                     help="none: the world frame as given; axis: vent and axis; icp: axis then ICP (default)")
    fea.add_argument("--frames", help="A:B[:STEP] frame sets (default: every frame set with a cloud)")
    fea.add_argument("--pivot", metavar="X,Y,Z", help="the canopy axis runs pivot -> vent (default: the tracking's pivot)")
    fea.add_argument("--fit-scale", action="store_true",
                     help="icp: also fit the FEA surface's size (a factor about its vent); held by default")
    fea.add_argument("--pool", type=pool_arg, default="auto", metavar="auto|N",
                     help="icp: frame sets on each side that share one fit; auto (default): each frame set alone, "
                          "pooled with 5 on each side only where alone its axial position is not determined to 3 cm")
    fea.add_argument("--axial", default="fit", choices=["fit", "vent", "skirt"],
                     help="icp: the axial position fitted (default), or held at the vent or the skirt")
    fea.add_argument("--align-points", default=None, choices=["triplet", "pairwise", "both"],
                     help="icp: the points the alignment fits (default: the compared triplet points)")
    fea.set_defaults(func=cmd_fea)
