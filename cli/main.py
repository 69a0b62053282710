"""`bin/chutescope`: the command line. Each subcommand (cli/commands/) is a thin call into the
job catalogue (core.jobs) or the Blender layer."""
from __future__ import annotations

import argparse
import sys

from ..core.errors import ChuteScopeError
from .commands import (bench, blend, calibrate, demo, export, fea, flatfield, products, reconstruct, rig, run, synth,
                       take, track)

# in the order `--help` lists them
COMMANDS = (take, rig, calibrate, flatfield, synth, blend, reconstruct, export, track, products, fea, bench)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="chutescope", description="Photogrammetric analysis of parachute tests.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
    from .dist import add_parser as add_dist_parser  # dist: per-platform extension zips

    add_dist_parser(sub)
    demo.add_parser(sub)
    run.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ChuteScopeError as exc:
        print(f"chutescope: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("chutescope: interrupted", file=sys.stderr)
        return 130
