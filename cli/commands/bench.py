"""`bench`: benchmarks that print tables."""
from __future__ import annotations

import argparse

from ...core.errors import InputError


# name -> (module under core/bench, its entry): each prints its own table
BENCHES = {
    "reconstruct": ("reconstruct_bench", "main_bench"),
    "cpd": ("cpd_bench", "main_bench"),
    "velocity": ("velocity_accuracy", "main"),
    "fea-read": ("fea_read_bench", "main_bench"),
    "fea-align": ("fea_align_bench", "main_bench"),
    "accuracy": ("take_accuracy", "main_bench"),
    "features": ("features_bench", "main_bench"),
    "gui": ("gui_bench", "main_bench"),
    "flat-field": ("flat_field_matching", "main_bench"),
    "keys": None,
}


def cmd_bench(args) -> int:
    name = args.bench_args[0] if args.bench_args else None
    if name not in BENCHES:
        raise InputError("name the benchmark: " + ", ".join(f"`bench {n}`" for n in BENCHES)
                         + " (each with --help)")
    if name == "keys":
        return _bench_keys(args.bench_args[1:])
    import importlib

    module, entry = BENCHES[name]
    return getattr(importlib.import_module(f"...core.bench.{module}", __package__), entry)(args.bench_args[1:])


def _bench_keys(argv: list[str]) -> int:
    """Seconds to key an empty's track in Blender (location + 2 properties) per frame count."""
    try:
        from ...addon.bench_keys import bench_keying
    except ImportError as e:
        raise InputError(f"the bpy module is not available ({e})", fix="run tools/setup.sh (it installs bpy)") from None
    counts = [int(a) for a in argv] or [1000, 5000, 50000]
    print(f"{'frames':>8} {'seconds':>9} {'us/frame':>9}")
    for n in counts:
        r = bench_keying(n)
        print(f"{n:>8} {r['seconds']:>9.4f} {1e6 * r['seconds'] / n:>9.2f}")
    return 0


def add_parser(sub) -> None:
    bench = sub.add_parser("bench", help="benchmarks that print tables (bench NAME --help: "
                                         + "; ".join(BENCHES) + ")")
    bench.add_argument("bench_args", nargs=argparse.REMAINDER, metavar="|".join(BENCHES) + " [OPTIONS]")
    bench.set_defaults(func=cmd_bench)
