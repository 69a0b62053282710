"""`demo`: the main job on the built-in synthetic take: synthesize, check, run, build the scene."""
from __future__ import annotations

import sys
from pathlib import Path

from ...core.errors import ChuteScopeError
from .run import run_steps
from .take import print_take


def cmd_demo(args) -> int:
    """The main job on the built-in demo take: synthesize it, check the time base against its
    truth, run every step its kind calls for, and build the Blender scene with the results."""
    import time

    import numpy as np

    from ..blend_file import build_blend
    from ...core.synth.uplook import make_uplook_take
    from ...core.footage.take import load_take

    t0 = time.monotonic()
    out = Path(args.dir)
    take_dir = out / "take"
    if not (take_dir / "take.toml").is_file():
        make_uplook_take(take_dir, width=args.width, height=args.height, n_frames=args.frames, seed=args.seed)
        print(f"synthesized the demo take in {take_dir}")
    take = load_take(take_dir)
    take.validate()
    print_take(take)
    truth_dropped = take.root / "truth" / "dropped.csv"
    if truth_dropped.is_file():
        rows = np.genfromtxt(truth_dropped, delimiter=",", names=True, dtype=None, encoding=None)
        rows = np.atleast_1d(rows)
        found = {(t.name, int(s)) for t in take.time_base.timings for s in t.dropped_slots}
        true = {(str(r["camera"]), int(r["slot"])) for r in rows}
        print(f"resequencing: {len(found & true)}/{len(true)} dropped frames recovered, "
              f"{len(found - true)} false detections")
    failed = None
    if not args.no_run:
        try:
            run_steps(take, until=None, start=None)
        except ChuteScopeError as exc:   # the scene is still built with what the steps before made
            failed = exc
            print(f"chutescope: error: {exc}", file=sys.stderr)
    result = build_blend(take_dir, out / "scene.blend", results=True)
    print(f"wrote {result['blend']}: {len(result['cameras'])} cameras with footage, {result['n_sets']} frame sets")
    for line in result["imported"]:
        print(f"  {line}")
    for note in result["notes"]:
        print(f"  note: {note}")
    if take.paths.report.is_file():
        print(f"report: {take.paths.report}")
    print(f"demo took {time.monotonic() - t0:.0f} s")
    return 1 if failed else 0


def add_parser(sub) -> None:
    demo = sub.add_parser("demo", help="main job on the built-in synthetic take: synthesize, check, run every step, build the scene with the results")
    demo.add_argument("dir", nargs="?", default="demo", help="output folder (default ./demo)")
    demo.add_argument("--width", type=int, default=480)
    demo.add_argument("--height", type=int, default=300)
    demo.add_argument("--frames", type=int, default=40)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--no-run", action="store_true", help="only synthesize the take and build the scene")
    demo.set_defaults(func=cmd_demo)
