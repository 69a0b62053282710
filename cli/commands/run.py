"""`run`: every job the take's kind calls for, in order (core.jobs.run_pipeline)."""
from __future__ import annotations



def _step_line(name: str, s) -> str:
    """One line on what a pipeline step did."""
    if not isinstance(s, dict):
        return f"{name}: done"
    if name == "reconstruct":
        return (f"{name}: {s['frames_done']} frame sets reconstructed, {s['frames_skipped']} already finished, "
                f"{len(s['frames_failed'])} failed; pose correction {s['pose_correction'].get('status')}")
    if name in ("track-vent",):
        return f"{name}: {s['frames_ok']} of {s['frame_sets']} frame sets triangulated"
    if name == "track-system":
        return name + ": " + ", ".join(f"{b} {v['frames_ok']} of {s['frame_sets']}" for b, v in s["bodies"].items())
    if name == "track-canopy-relative":
        return f"{name}: " + ", ".join(f"{k} {v}" for k, v in sorted(s.get("counts", {}).items()))
    if name == "canopy-products":
        a = s["products"]["area"]
        return (f"{name}: area in {a['frames_ok']} of {len(s['frames'])} frame sets, median "
                f"{a['area_m2'].get('median', float('nan')):.2f} m^2")
    if name == "system-products":
        return f"{name}: {s['frames_ok']} of {s['frame_sets']} frame sets with canopy and payload"
    if name == "fea":
        return f"{name}: {len(s['frames'])} frame sets compared, RMS {s['window']['rms_m']:.4f} m"
    if name == "report":
        return f"{name}: {s['report']}"
    return f"{name}: done"


def run_steps(take, *, until, start) -> dict:
    from ...core.runtime.frame_runner import ConsoleProgress
    from ...core.jobs import pipeline_steps, run_pipeline, take_kind

    print(f"{take_kind(take)} take: " + " -> ".join(pipeline_steps(take)))
    with ConsoleProgress("run", unit="step") as progress:
        return run_pipeline(take, until=until, start=start, progress=progress,
                            on_step=lambda name, s: print(_step_line(name, s), flush=True))


def cmd_run(args) -> int:
    from ...core.footage.take import load_take

    take = load_take(args.take)
    run_steps(take, until=args.until, start=args.start)
    return 0


def add_parser(sub) -> None:
    run = sub.add_parser("run", help="every step the take calls for, in order (resumable)",
                         description="Run every job the take's kind calls for, in order: uplook cameras: reconstruct "
                                     "(pose correction and clouds), track-vent, canopy-products, fea (when take.toml "
                                     "names a [fea] mesh), report; ground gimbal cameras: track-system, "
                                     "system-products, report; the payload's upward camera: track-canopy-relative, "
                                     "canopy-relative-products, report. Each step keeps what it finished: a run "
                                     "again resumes.")
    run.add_argument("take", help="take folder or take.toml")
    run.add_argument("--until", metavar="STEP", help="stop after this step")
    run.add_argument("--from", dest="start", metavar="STEP", help="start at this step")
    run.set_defaults(func=cmd_run)
