"""`export`: the clouds as PLY files."""
from __future__ import annotations



def cmd_export(args) -> int:
    from ...core.jobs import run_job
    from ...core.reconstruction.reconstruct_job import parse_frames
    from ...core.footage.take import load_take

    take = load_take(args.take)
    frames = parse_frames(args.frames, take.time_base.n_sets) if args.frames else None
    s = run_job("export", take, {"out_dir": args.clouds, "frames": frames})
    print(f"wrote {len(s['files'])} PLY files to {args.clouds}")
    return 0


def add_parser(sub) -> None:
    exp = sub.add_parser("export", help="write reconstructed clouds as PLY files")
    exp.add_argument("take", help="take folder or take.toml")
    exp.add_argument("--clouds", required=True, metavar="DIR",
                     help="output folder: frame_NNNNNN_pairwise.ply and frame_NNNNNN_triplet.ply per frame set")
    exp.add_argument("--frames", help="only these frame sets (A:B[:STEP])")
    exp.set_defaults(func=cmd_export)
