"""`chutescope bench fea-read`: how fast and how lean a large LS-DYNA deck is read.

    main_bench(argv: list[str]) -> int       (argparse inside; prints the table)

A synthetic canopy-like shell deck (a spherical cap with a vent, 1000 nodes around, quads;
--nodes nodes, default 1,000,000) is written by lsdyna_deck.write_lsdyna_deck (fixed columns
8/16/16/16) to a temporary folder (or --workdir), then read:
 * deck parse: lsdyna_deck.read_lsdyna_deck alone; deck -> surface: fea_mesh.read_fea_mesh
   (parse + quad split + compaction);
 * the same mesh as a binary VTU read by meshio's reader, and by read_fea_mesh (--no-vtu skips).
Each is timed once without tracing (seconds, nodes/s); then run again under tracemalloc for the
peak of Python + numpy allocations during the call ("peak traced MB": numpy reports its buffers
to tracemalloc; file buffers inside the C runtime are not counted). The process's peak RSS
growth (resource.getrusage ru_maxrss, after minus before the untraced run) is shown too; it is 0
when an earlier step already reached a higher peak, so the traced peak is the figure to read.
"""
from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from ..meshes.fea_mesh import read_fea_mesh
from ..meshes.lsdyna_deck import read_lsdyna_deck, write_lsdyna_deck


def canopy_grid(n_nodes: int, cols: int = 1000, radius: float = 5.0):
    """(points (rows*cols, 3), quads (k, 4) 0-based) of a spherical cap with a vent."""
    cols = min(cols, max(3, int(np.sqrt(n_nodes))))
    rows = max(2, n_nodes // cols)
    th = np.linspace(0.15, 1.3, rows)
    ph = 2 * np.pi * np.arange(cols) / cols
    a, b = np.meshgrid(th, ph, indexing="ij")
    p = np.stack([radius * np.sin(a) * np.cos(b), radius * np.sin(a) * np.sin(b), radius * np.cos(a)], -1)
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols), indexing="ij")
    q = np.stack([i * cols + j, (i + 1) * cols + j, (i + 1) * cols + (j + 1) % cols,
                  i * cols + (j + 1) % cols], -1).reshape(-1, 4)
    return p.reshape(-1, 3), q


def _measure(fn):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    out = fn()
    seconds = time.perf_counter() - t0
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    del out
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return seconds, peak / 2 ** 20, rss_kb / 1024


def build_parser():
    p = argparse.ArgumentParser(prog="chutescope bench fea-read", description=__doc__.splitlines()[0])
    p.add_argument("--nodes", type=int, default=1_000_000)
    p.add_argument("--workdir", type=Path, default=None, help="keep the files here")
    p.add_argument("--no-vtu", action="store_true", help="skip the meshio VTU comparison")
    return p


def run_bench(args) -> list[dict]:
    if args.nodes < 9:
        raise SystemExit("--nodes must be at least 9")
    tmp = None
    if args.workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="fea_bench_")
        work = Path(tmp.name)
    else:
        work = args.workdir.expanduser()
        work.mkdir(parents=True, exist_ok=True)
    try:
        pts, quads = canopy_grid(args.nodes)
        n = len(pts)
        deck = work / f"canopy_{n}.k"
        t0 = time.perf_counter()
        write_lsdyna_deck(deck, np.arange(1, n + 1), pts, shells=quads + 1)
        write_s = time.perf_counter() - t0
        rows = []

        def add(name, path, fn, elements):
            s, traced, rss = _measure(fn)
            rows.append({"step": name, "nodes": n, "elements": elements,
                         "file_mb": path.stat().st_size / 2 ** 20, "seconds": s,
                         "peak_traced_mb": traced, "rss_growth_mb": rss, "nodes_per_s": n / s})

        add("deck parse", deck, lambda: read_lsdyna_deck(deck), len(quads))
        add("deck -> surface", deck, lambda: read_fea_mesh(deck), len(quads))
        if not args.no_vtu:
            import meshio
            from meshio._helpers import reader_map
            vtu = work / f"canopy_{n}.vtu"
            meshio.write(vtu, meshio.Mesh(pts, [("quad", quads)]))
            add("vtu meshio read", vtu, lambda: reader_map["vtu"](str(vtu)), len(quads))
            add("vtu -> surface", vtu, lambda: read_fea_mesh(vtu), len(quads))
        rows.append({"write_deck_s": write_s})
        return rows
    finally:
        if tmp is not None:
            tmp.cleanup()


def render_table(rows) -> str:
    head = f"{'step':<17}{'nodes':>10}{'elements':>10}{'file MB':>9}{'seconds':>9}" \
           f"{'peak traced MB':>16}{'RSS growth MB':>15}{'nodes/s':>12}"
    out = [head, "-" * len(head)]
    for r in rows:
        if "step" not in r:
            out.append(f"(writing the deck took {r['write_deck_s']:.2f} s)")
            continue
        out.append(f"{r['step']:<17}{r['nodes']:>10,}{r['elements']:>10,}{r['file_mb']:>9.1f}"
                   f"{r['seconds']:>9.2f}{r['peak_traced_mb']:>16.1f}{r['rss_growth_mb']:>15.1f}"
                   f"{r['nodes_per_s']:>12,.0f}")
    return "\n".join(out)


def main_bench(argv: list[str]) -> int:
    args = build_parser().parse_args(list(argv))
    print(render_table(run_bench(args)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main_bench(sys.argv[1:]))
