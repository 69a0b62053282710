"""`bench`: benchmarks that print tables."""
from __future__ import annotations

import argparse

from ...core.errors import InputError


def cmd_bench(args) -> int:
    names = ("reconstruct", "cpd", "velocity", "fea-read", "keys", "gui", "flat-field")
    if not args.bench_args or args.bench_args[0] not in names:
        raise InputError("name the benchmark: `bench reconstruct [OPTIONS]`, `bench cpd [OPTIONS]`, "
                         "`bench velocity TAKE [OPTIONS]`, `bench fea-read [OPTIONS]`, `bench keys`, "
                         "`bench gui [OPTIONS]` or `bench flat-field TAKE [OPTIONS]`")
    if args.bench_args[0] == "gui":
        from ...core.bench.gui_bench import main_bench as gui_bench

        return gui_bench(args.bench_args[1:])
    if args.bench_args[0] == "keys":
        return _bench_keys(args.bench_args[1:])
    if args.bench_args[0] == "flat-field":
        from ...core.bench.flat_field_matching import main_bench as flat_field_bench

        return flat_field_bench(args.bench_args[1:])
    if args.bench_args[0] == "cpd":
        from ...core.bench.cpd_bench import main_bench as cpd_bench

        return cpd_bench(args.bench_args[1:])
    if args.bench_args[0] == "fea-read":
        from ...core.bench.fea_read_bench import main_bench as fea_read_bench

        return fea_read_bench(args.bench_args[1:])
    if args.bench_args[0] == "velocity":
        from ...core.bench.velocity_accuracy import main as velocity_bench

        return velocity_bench(args.bench_args[1:])
    from ...core.bench.reconstruct_bench import main_bench

    return main_bench(args.bench_args[1:])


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
    bench = sub.add_parser("bench", help="benchmarks that print tables (bench reconstruct --help; bench cpd --help; "
                                               "bench velocity --help; bench fea-read --help; bench keys; "
                                               "bench gui --help; bench flat-field --help)")
    bench.add_argument("bench_args", nargs=argparse.REMAINDER,
                       metavar="reconstruct|cpd|velocity|fea-read|keys|gui|flat-field [OPTIONS]")
    bench.set_defaults(func=cmd_bench)
