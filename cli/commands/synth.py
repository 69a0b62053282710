"""`synth uplook|ground|payload-camera`: synthetic takes with ground truth."""
from __future__ import annotations



def cmd_synth_uplook(args) -> int:
    from ...core.synth.uplook import make_uplook_take

    path = make_uplook_take(args.dir, width=args.width, height=args.height, n_frames=args.frames, fps=args.fps,
                            seed=args.seed, drops_per_camera=args.drops, noise=not args.no_noise,
                            calibration_placements=args.calibration_placements, flat_cards=args.flat_cards,
                            suspension_lines=not args.no_lines, fea_mesh=args.fea_mesh)
    print(f"wrote {path}")
    return 0


def cmd_synth_ground(args) -> int:
    from ...core.synth.ground_cameras import make_ground_take

    path = make_ground_take(args.dir, n_cameras=args.cameras, width=args.width, height=args.height, fps=args.fps,
                            duration_s=args.duration, seed=args.seed, second_parachute=args.second_parachute,
                            lose_camera=args.lose_camera, gimbal_short_s=args.gimbal_short, noise=not args.no_noise)
    print(f"wrote {path}")
    return 0


def cmd_synth_payload_camera(args) -> int:
    from ...core.synth.payload_camera import make_payload_camera_take

    path = make_payload_camera_take(args.dir, width=args.width, height=args.height, n_frames=args.frames, fps=args.fps,
                                    seed=args.seed, glare=not args.no_glare, occlusion=not args.no_occlusion,
                                    noise=not args.no_noise)
    print(f"wrote {path}")
    return 0


def add_parser(sub) -> None:
    synth = sub.add_parser("synth", help="synthetic takes with ground truth").add_subparsers(
        dest="synth_cmd", required=True, metavar="KIND")
    up = synth.add_parser("uplook", help="the ASPIRE three-camera uplook take of a disk-gap-band canopy")
    up.add_argument("dir", help="output folder (must not exist or be empty)")
    up.add_argument("--width", type=int, default=480, help="image width in pixels (aspect 3840:2400 kept by --height)")
    up.add_argument("--height", type=int, default=300)
    up.add_argument("--frames", type=int, default=40, help="number of frame slots")
    up.add_argument("--fps", type=float, default=250.0)
    up.add_argument("--seed", type=int, default=0)
    up.add_argument("--drops", type=int, default=2, help="dropped frames per camera")
    up.add_argument("--no-noise", action="store_true", help="no sensor noise")
    up.add_argument("--calibration-placements", type=int, default=0,
                    help="also render this many dot-board placements as calibration footage (default 0)")
    up.add_argument("--flat-cards", type=int, default=4, help="gray and white flat-field cards each (default 4)")
    up.add_argument("--no-lines", action="store_true",
                    help="leave out the suspension lines and gap radials (an unoccluded vent, for measuring trackers)")
    up.add_argument("--fea-mesh", action="store_true",
                    help="also write fea/dgb_canopy.stl, the canopy's design shape, named in take.toml's [fea] "
                         "(so `run` compares the clouds with it)")
    up.set_defaults(func=cmd_synth_uplook)
    gr = synth.add_parser("ground", help="gimbal ground cameras tracking a descending canopy and payload (paper 000)")
    gr.add_argument("dir", help="output folder (must not exist or be empty)")
    gr.add_argument("--cameras", type=int, default=3, help="3 or 4 ground cameras (default 3)")
    gr.add_argument("--width", type=int, default=640)
    gr.add_argument("--height", type=int, default=480)
    gr.add_argument("--fps", type=float, default=10.0)
    gr.add_argument("--duration", type=float, default=60.0, help="seconds of video (default 60)")
    gr.add_argument("--seed", type=int, default=0)
    gr.add_argument("--second-parachute", action="store_true", help="a second canopy in view early in the take")
    gr.add_argument("--lose-camera", metavar="NAME:T0:T1", help="that camera's gimbal loses the system from T0 to T1 s")
    gr.add_argument("--gimbal-short", type=float, default=0.0, metavar="S",
                    help="gimbal files end this many seconds before the video")
    gr.add_argument("--no-noise", action="store_true", help="no sensor or encoder noise")
    gr.set_defaults(func=cmd_synth_ground)
    pc = synth.add_parser("payload-camera", help="the payload's upward camera watching a red/green canopy (paper 000)")
    pc.add_argument("dir", help="output folder (must not exist or be empty)")
    pc.add_argument("--width", type=int, default=600)
    pc.add_argument("--height", type=int, default=400)
    pc.add_argument("--frames", type=int, default=72)
    pc.add_argument("--fps", type=float, default=30.0)
    pc.add_argument("--seed", type=int, default=0)
    pc.add_argument("--no-glare", action="store_true", help="no sun glare frames")
    pc.add_argument("--no-occlusion", action="store_true", help="no riser occlusion frames")
    pc.add_argument("--no-noise", action="store_true", help="no sensor noise")
    pc.set_defaults(func=cmd_synth_payload_camera)
