"""`chutescope bench reconstruct`: our per-frame reconstruction against pycolmap's generic
pipeline, on the same synthetic frames, with the same (TRUE) cameras.

    main_bench(argv: list[str]) -> int       (argparse inside; prints the table)

For every size (default 1280x800 and 3840x2400) a synthetic ASPIRE uplook take is generated
(core/synth/uplook.py, no dropped frames, so frame set k is slot k and its true canopy is
truth/canopy/k.ply), or reused from --workdir. Then, each in a FRESH spawned process:

 * ours: core.reconstruction.frame_reconstruction.reconstruct_frame_set on every frame set, its own stage timings
   (features, matching, triplets, triangulation, cleaning);
 * pycolmap: core.bench.pycolmap_reference.run_pycolmap_reference on the same frames, converted
   to 8 bits by the linear stretch of tests/core/reconstruction/test_pycolmap_reference.py ([0.04, 0.54] of
   full scale to 0..255, the sky saturates), which suits pycolmap better than our own
   conversion: it gives pycolmap 37 % (1280x800) and 41 % (3840x2400) more accurate points of
   track length 3, and 5 % and 30 % more accurate points in all, than features.to_8bit with
   gamma 0.5 (ours), which --reference-8bit gamma selects. Its stages are
   features, matching (with geometric verification) and triangulation (COLMAP's point
   triangulator with the poses fixed, its own filtering included); triplets and cleaning have
   no separate counterpart there.

Both use the TRUE rig (truth/cameras_true.toml): the take's calibration.toml carries the pose
drift that the pose correction stage removes, and this bench measures the per-frame work only.
Raw frames are used (no flat-field correction), for both.

Figures per size and pipeline, per frame set (the mean over the frame sets):
 * seconds per stage; the time ratio is ours / pycolmap of the sum of the stages (reading the
   frames, pycolmap's PNG writing and our conversions of its results are not counted);
 * peak memory: resource.getrusage(RUSAGE_SELF).ru_maxrss of the spawned process (whole
   process: Python, numpy, OpenCV, COLMAP's C++ heap), and the same after the imports and
   opening the take (which decodes a frame), before the first frame set is read;
 * features per image, matches per pair (ours: epipolar-guided matches; pycolmap: verified
   inlier matches), triplets per frame (ours: tracks of 3 or more views, closed cycles and tracks kept
   from inconsistent components included, before cleaning; pycolmap: points with a track of 3 or
   more images);
 * cloud points: ours pairwise (one point per pairwise match: a 3-view track gives 3 of them)
   and triplet; pycolmap all points (one per track) and those of track length >= 3;
 * accuracy: the distance of each point to the TRUE canopy mesh of its slot (open3d
   RaycastingScene.compute_distance): median and 95th percentile, and the number of
   "accurate" points within the tolerance = the depth change of half a pixel of disparity at
   the 45 m convergence distance, 0.5 z^2 / (f b) (f in pixels of the size, b = mean
   baseline). Points on the suspension lines, riser and bridle are not on the mesh: they are
   in the p95, hardly in the median.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ..errors import InputError
from .arguments import number, sizes

STAGES = ("features", "matching", "triplets", "triangulation", "cleaning")
REFERENCE_STAGES = ("features", "matching", "triangulation")
DEFAULT_SIZES = "1280x800,3840x2400"
CONVERGENCE_M = 45.0
TOLERANCE_PX = 0.5
STRETCH_LO, STRETCH_SPAN = 0.04, 0.5   # --reference-8bit stretch (tests/core/reconstruction/test_pycolmap_reference.py)


# ---- arguments ---------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="chutescope bench reconstruct",
        description="Per-frame reconstruction (features, matching, triplets, triangulation, cleaning) on "
                    "synthetic uplook frames, against pycolmap's generic pipeline on the same frames.")
    p.add_argument("--sizes", type=sizes, default=sizes(DEFAULT_SIZES), metavar="WxH[,WxH...]",
                   help=f"image sizes (default {DEFAULT_SIZES})")
    p.add_argument("--frames", type=number(int, minimum=1), default=1, metavar="N",
                   help="frame sets per size (default 1; synthesizing a 3840x2400 take of one frame set "
                        "takes ~6 min on 2 cores, reuse it with --workdir)")
    p.add_argument("--workdir", type=Path, metavar="DIR",
                   help="keep the synthetic takes and pycolmap's files here and reuse takes found there "
                        "(default: a temporary folder, removed afterwards)")
    p.add_argument("--no-reference", action="store_true", help="skip the pycolmap reference")
    p.add_argument("--reference-8bit", choices=("stretch", "gamma"), default="stretch",
                   help=f"8-bit conversion for pycolmap: stretch = linear [{STRETCH_LO}, "
                        f"{STRETCH_LO + STRETCH_SPAN}] of full scale (default, pycolmap's best); "
                        "gamma = ours (features.to_8bit, gamma 0.5)")
    p.add_argument("--reference-threads", type=number(int, minimum=1), default=os.cpu_count() or 2, metavar="N",
                   help="pycolmap's num_threads (default: the CPU count)")
    p.add_argument("--reference-max-features", type=number(int, minimum=1), default=None, metavar="N",
                   help="pycolmap's SIFT max_num_features (default: pycolmap's, 8192)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic takes (default 0)")
    p.add_argument("--json", type=Path, metavar="PATH", help="also write the figures as JSON")
    return p


# ---- synthetic takes ------------------------------------------------------------------------
def _take_dir(workdir: Path, size: tuple[int, int], frames: int, seed: int) -> Path:
    return workdir / f"uplook_{size[0]}x{size[1]}_f{frames}_s{seed}"


def _generate(take_dir: str, width: int, height: int, frames: int, seed: int) -> float:
    from ..synth.uplook import make_uplook_take

    t0 = time.perf_counter()
    make_uplook_take(take_dir, width=width, height=height, n_frames=frames, seed=seed, drops_per_camera=0,
                     flat_cards=1)
    return time.perf_counter() - t0


def _check_reusable(take_dir: Path, size, frames: int, seed: int) -> None:
    truth = take_dir / "truth" / "truth.toml"
    if not (take_dir / "take.toml").is_file() or not truth.is_file():
        raise InputError("the folder exists but holds no complete synthetic take", path=take_dir,
                         fix="remove it, or give another --workdir")
    par = tomllib.loads(truth.read_text(encoding="utf-8")).get("parameters", {})
    want = {"width": size[0], "height": size[1], "n_frames": frames, "seed": seed, "drops_per_camera": 0}
    bad = {k: par.get(k) for k, v in want.items() if par.get(k) != v}
    if bad:
        raise InputError(f"the synthetic take there was made with {bad}, not {want}", path=truth,
                         fix="remove the folder, or give another --workdir")


def _spawn():
    return ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn"))


def ensure_take(workdir: Path, size, frames: int, seed: int, log) -> tuple[Path, float | None]:
    """The take's folder, generated (in a spawned process) unless a matching one is there;
    returns (folder, seconds spent generating or None when reused)."""
    d = _take_dir(workdir, size, frames, seed)
    if d.exists():
        _check_reusable(d, size, frames, seed)
        log(f"reusing {d}")
        return d, None
    log(f"synthesizing {size[0]}x{size[1]}, {frames} frame set(s) -> {d}")
    with _spawn() as pool:
        seconds = pool.submit(_generate, str(d), size[0], size[1], frames, seed).result()
    log(f"  {seconds:.1f} s")
    return d, seconds


# ---- the pipelines, each run in a fresh process ----------------------------------------------
def _maxrss_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _load(take_dir: Path, frames: int):
    from ..geometry.rig_io import load_rig
    from ..footage.take import load_take

    take = load_take(take_dir)
    rig = load_rig(take_dir / "truth" / "cameras_true.toml", format="anipose")
    from ..geometry.camera import Rig

    rig = Rig([rig[n] for n in take.camera_names], source=rig.source)
    sets = []
    for k in range(frames):
        fs = take.time_base.frame_set(k)
        if not fs.complete:
            raise InputError(f"frame set {k} lacks camera(s)", path=take.file, frame=k,
                             fix="use a take synthesized with drops_per_camera=0")
        sets.append(fs)
    return take, rig, sets


def read_set_images(take, fs) -> tuple[dict, dict]:
    images = {n: take.read_frame(n, i) for n, i in fs.frames.items()}
    return images, {n: float(take.sources[n].full_scale) for n in fs.frames}


def run_ours(take_dir: str, frames: int) -> dict:
    """Our reconstruct_frame_set on frame sets 0..frames-1 with the TRUE rig."""
    from ..reconstruction.frame_reconstruction import ReconstructOptions, reconstruct_frame_set

    take, rig, sets = _load(Path(take_dir), frames)
    options = ReconstructOptions()
    rss_imports = _maxrss_mib()
    per_set = []
    for fs in sets:
        images, full = read_set_images(take, fs)
        t0 = time.perf_counter()
        fc = reconstruct_frame_set(images, full, rig, options)
        wall = time.perf_counter() - t0
        m = fc.meta
        per_set.append({
            "frame_set": fs.index,
            "stages_s": {s: float(m["timing_s"][f"{s}_s"]) for s in STAGES},
            "wall_s": wall,
            "n_features": {k: int(v) for k, v in m["n_features"].items()},
            "n_matches": {k: int(v) for k, v in m["n_matches"].items()},
            "n_triplets": int(m["n_tracks"]),
            "share_of_pairwise_in_triplets": float(m["share_of_pairwise_in_triplets"]),
            "points": {kind: fc.clouds[kind].xyz.copy() for kind in ("pairwise", "triplet")},
            "reproj_px": {kind: fc.clouds[kind].reproj_px.copy() for kind in ("pairwise", "triplet")},
        })
        del images, fc
    return {"per_set": per_set, "rss_imports_mib": rss_imports, "rss_peak_mib": _maxrss_mib()}


def _to_8bit_reference(frame, full_scale: float, mode: str):
    from ..reconstruction.features import to_8bit

    if mode == "gamma":
        return to_8bit(frame, full_scale, gamma=0.5)
    f = np.asarray(frame, dtype=np.float32) / float(full_scale)
    return np.clip((f - STRETCH_LO) / STRETCH_SPAN * 255 + 0.5, 0, 255).astype(np.uint8)


def run_reference(take_dir: str, frames: int, workdir: str, mode: str, threads: int,
                  max_features: int | None) -> dict:
    """run_pycolmap_reference on the same frame sets, each in workdir/set_NNNNNN."""
    import pycolmap

    from .pycolmap_reference import run_pycolmap_reference

    pycolmap.logging.minloglevel = 2  # COLMAP's INFO log would flood the table
    take, rig, sets = _load(Path(take_dir), frames)
    rss_imports = _maxrss_mib()
    per_set = []
    for fs in sets:
        raw, full = read_set_images(take, fs)
        images8 = {n: _to_8bit_reference(raw[n], full[n], mode) for n in raw}
        del raw
        out = Path(workdir) / f"set_{fs.index:06d}"
        if out.exists():
            shutil.rmtree(out)  # the reference refuses a workdir with a database from an earlier run
        t0 = time.perf_counter()
        r = run_pycolmap_reference(images8, rig, out, max_features=max_features, num_threads=threads)
        wall = time.perf_counter() - t0
        per_set.append({
            "frame_set": fs.index,
            "stages_s": {s: float(r["timings"][s]) for s in REFERENCE_STAGES},
            "wall_s": wall,
            "total_s": float(r["timings"]["total"]),
            "n_features": {k: int(v) for k, v in r["n_features"].items()},
            "n_matches": {f"{a}-{b}": int(v) for (a, b), v in r["n_matches"].items()},
            "n_triplets": int((r["track_length"] >= 3).sum()),
            "points": {"all": np.asarray(r["points_xyz"], float),
                       "track3": np.asarray(r["points_xyz"], float)[r["track_length"] >= 3]},
            "reproj_px": {"all": np.asarray(r["reproj_px"], float),
                          "track3": np.asarray(r["reproj_px"], float)[r["track_length"] >= 3]},
        })
        del images8, r
    return {"per_set": per_set, "rss_imports_mib": rss_imports, "rss_peak_mib": _maxrss_mib()}


# ---- accuracy ----------------------------------------------------------------------------
def _tolerance_m(take_dir: Path) -> float:
    """Depth change of TOLERANCE_PX of disparity at the convergence distance."""
    from ..geometry.rig_io import load_rig

    rig = load_rig(take_dir / "truth" / "cameras_true.toml", format="anipose")
    f = float(np.mean([math.sqrt(c.fx * c.fy) for c in rig]))
    centres = [c.center for c in rig]
    b = float(np.mean([np.linalg.norm(a - c) for i, a in enumerate(centres) for c in centres[i + 1:]]))
    return TOLERANCE_PX * CONVERGENCE_M ** 2 / (f * b)


def _distances(take_dir: Path, per_set: list[dict]) -> dict[str, np.ndarray]:
    """Per cloud kind, the distances of all frame sets' points to their slot's true canopy."""
    import open3d as o3d

    out: dict[str, list] = {}
    for s in per_set:
        mesh = o3d.io.read_triangle_mesh(str(take_dir / "truth" / "canopy" / f"{s['frame_set']:06d}.ply"))
        if len(mesh.triangles) == 0:
            raise InputError("the true canopy mesh is empty or unreadable",
                             path=take_dir / "truth" / "canopy" / f"{s['frame_set']:06d}.ply")
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        for kind, X in s["points"].items():
            d = scene.compute_distance(o3d.core.Tensor(np.asarray(X, np.float32).reshape(-1, 3))).numpy()
            out.setdefault(kind, []).append(d.astype(float))
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}


def _summary(result: dict, take_dir: Path, stages, tol_m: float) -> dict:
    per_set = result["per_set"]
    n = len(per_set)
    stage_s = {s: float(np.mean([p["stages_s"][s] for p in per_set])) for s in stages}
    dist = _distances(take_dir, per_set)
    clouds = {}
    for kind, d in dist.items():
        reproj = np.concatenate([np.asarray(p["reproj_px"][kind], float) for p in per_set])
        clouds[kind] = {
            "points_per_set": float(len(d) / n),
            "accurate_points_per_set": float(np.count_nonzero(d <= tol_m) / n),
            "median_distance_m": float(np.median(d)) if len(d) else None,
            "p95_distance_m": float(np.percentile(d, 95)) if len(d) else None,
            "median_reproj_px": float(np.nanmedian(reproj)) if len(reproj) else None,
        }
    n_feat = [v for p in per_set for v in p["n_features"].values()]
    n_match = [v for p in per_set for v in p["n_matches"].values()]
    out = {
        "frame_sets": [p["frame_set"] for p in per_set],
        "stages_s": stage_s,
        "total_s": float(sum(stage_s.values())),
        "wall_s": float(np.mean([p["wall_s"] for p in per_set])),
        "peak_rss_mib": float(result["rss_peak_mib"]),
        "rss_before_first_frame_mib": float(result["rss_imports_mib"]),
        "features_per_image": float(np.mean(n_feat)),
        "matches_per_pair": float(np.mean(n_match)),
        "matches_by_pair": {k: float(np.mean([p["n_matches"][k] for p in per_set])) for k in per_set[0]["n_matches"]},
        "triplets_per_set": float(np.mean([p["n_triplets"] for p in per_set])),
        "clouds": clouds,
    }
    if "total_s" in per_set[0]:
        out["reference_total_s"] = float(np.mean([p["total_s"] for p in per_set]))
    if "share_of_pairwise_in_triplets" in per_set[0]:
        out["share_of_pairwise_in_triplets"] = float(np.mean([p["share_of_pairwise_in_triplets"]
                                                              for p in per_set]))
    return out


def _ratio(a, b):
    if a is None or b is None or not b:
        return None
    return float(a) / float(b)


# ---- the table -----------------------------------------------------------------------------
def _fmt(v, kind: str) -> str:
    if v is None:
        return "-"
    if kind == "s":
        return f"{v:.3f}" if v < 10 else f"{v:.1f}"
    if kind == "n":
        return f"{v:,.0f}" if abs(v) >= 10 else f"{v:.1f}"
    if kind == "m":
        return f"{v:.3f}"
    if kind == "x":
        return f"{v:.2f}x"
    if kind == "mib":
        return f"{v:,.0f}"
    if kind == "px":
        return f"{v:.3f}"
    return str(v)


def render_table(report: dict) -> str:
    """The report as a plain-text table: a column group per size (ours, pycolmap, ratio)."""
    sizes = report["sizes"]
    with_ref = report["reference"] is not None
    rows: list[tuple[str, list[str] | None]] = []

    def row(label, get_ours, get_ref, kind):
        cells = []
        for e in sizes:
            a = get_ours(e["ours"])
            cells.append(_fmt(a, kind))
            if with_ref:
                b = get_ref(e["pycolmap"]) if get_ref is not None and e.get("pycolmap") else None
                cells += [_fmt(b, kind), _fmt(_ratio(a, b), "x")]
        rows.append((label, cells))

    def both(key):  # the same key in both summaries
        return (lambda o: o[key]), (lambda r: r[key])

    rows.append(("seconds per frame set", None))
    for st in STAGES:
        row(f"  {st}", lambda o, st=st: o["stages_s"][st],
            (lambda r, st=st: r["stages_s"][st]) if st in REFERENCE_STAGES else None, "s")
    row("  total (sum of stages)", *both("total_s"), "s")
    rows.append(("memory", None))
    row("  peak RSS, MiB", *both("peak_rss_mib"), "mib")
    row("  RSS before 1st frame, MiB", *both("rss_before_first_frame_mib"), "mib")
    rows.append(("per frame set", None))
    row("  features per image", *both("features_per_image"), "n")
    row("  matches per pair", *both("matches_per_pair"), "n")
    row("  triplets per frame set", *both("triplets_per_set"), "n")
    for kind_o, kind_r, label_r in (("pairwise", "all", "all"), ("triplet", "track3", "track>=3")):
        rows.append((f"cloud: ours {kind_o}" + (f"  /  pycolmap {label_r}" if with_ref else ""), None))
        for label, key, fmt in (("points", "points_per_set", "n"),
                                ("accurate points (<= tol)", "accurate_points_per_set", "n"),
                                ("median distance to canopy, m", "median_distance_m", "m"),
                                ("p95 distance to canopy, m", "p95_distance_m", "m"),
                                ("median reprojection, px", "median_reproj_px", "px")):
            row(f"  {label}", lambda o, k=kind_o, key=key: o["clouds"][k][key],
                lambda r, k=kind_r, key=key: r["clouds"][k][key], fmt)

    group = 3 if with_ref else 1
    sub = ["ours", "pycolmap", "ours/pycolmap"][:group]
    heads = []
    for e in sizes:
        heads.append(f"{e['width']}x{e['height']}, tol {e['tolerance_m']:.2f} m")
    widths = [len(h) for _ in sizes for h in sub]
    label_w = max(len("metric"), *(len(label) for label, _ in rows))
    for _, cells in rows:
        for i, c in enumerate(cells or []):
            widths[i] = max(widths[i], len(c))
    for g, head in enumerate(heads):  # a size's heading spans its columns
        span = sum(widths[g * group:(g + 1) * group]) + 2 * (group - 1)
        widths[(g + 1) * group - 1] += max(0, len(head) - span)

    def line(label, cells):
        groups = ["  ".join(c.rjust(widths[g * group + i]) for i, c in enumerate(cells[g * group:(g + 1) * group]))
                  for g in range(len(sizes))]
        return label.ljust(label_w) + "    " + "    ".join(groups)

    spans = [sum(widths[g * group:(g + 1) * group]) + 2 * (group - 1) for g in range(len(sizes))]
    out = [report["title"],
           " " * label_w + "    " + "    ".join(h.center(w) for h, w in zip(heads, spans)),
           line("metric", sub * len(sizes))]
    out.append("-" * len(out[-1]))
    out += [label if cells is None else line(label, cells) for label, cells in rows]
    return "\n".join(out + report["notes"])


# ---- main ----------------------------------------------------------------------------------
def _plain(obj):
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def run_bench(args, log=lambda s: print(s, file=sys.stderr, flush=True)) -> dict:
    temp = None
    if args.workdir is None:
        temp = Path(tempfile.mkdtemp(prefix="chutescope-bench-"))
        workdir = temp
    else:
        workdir = args.workdir.expanduser()
        if workdir.exists() and not workdir.is_dir():
            raise InputError("--workdir is not a folder", path=workdir, fix="give a folder")
        workdir.mkdir(parents=True, exist_ok=True)
    try:
        entries = []
        for size in args.sizes:
            take_dir, gen_s = ensure_take(workdir, size, args.frames, args.seed, log)
            tol = _tolerance_m(take_dir)
            log(f"ours on {size[0]}x{size[1]} ...")
            with _spawn() as pool:
                ours = pool.submit(run_ours, str(take_dir), args.frames).result()
            entry = {"width": size[0], "height": size[1], "take": str(take_dir), "generate_s": gen_s,
                     "tolerance_m": tol, "ours": _summary(ours, take_dir, STAGES, tol), "pycolmap": None}
            log(f"  {entry['ours']['total_s']:.2f} s per frame set")
            if not args.no_reference:
                log(f"pycolmap on {size[0]}x{size[1]} ...")
                ref_dir = workdir / f"pycolmap_{size[0]}x{size[1]}"
                with _spawn() as pool:
                    ref = pool.submit(run_reference, str(take_dir), args.frames, str(ref_dir), args.reference_8bit,
                                      args.reference_threads, args.reference_max_features).result()
                entry["pycolmap"] = _summary(ref, take_dir, REFERENCE_STAGES, tol)
                o, r = entry["ours"], entry["pycolmap"]
                entry["ratios"] = {
                    "time_ours_over_pycolmap": _ratio(o["total_s"], r["total_s"]),
                    **{f"{s}_time_ours_over_pycolmap": _ratio(o["stages_s"][s], r["stages_s"][s])
                       for s in REFERENCE_STAGES},
                    "points_pairwise_over_all": _ratio(o["clouds"]["pairwise"]["points_per_set"],
                                                       r["clouds"]["all"]["points_per_set"]),
                    "points_triplet_over_track3": _ratio(o["clouds"]["triplet"]["points_per_set"],
                                                         r["clouds"]["track3"]["points_per_set"]),
                    "accurate_pairwise_over_all": _ratio(o["clouds"]["pairwise"]["accurate_points_per_set"],
                                                         r["clouds"]["all"]["accurate_points_per_set"]),
                    "accurate_triplet_over_track3": _ratio(o["clouds"]["triplet"]["accurate_points_per_set"],
                                                           r["clouds"]["track3"]["accurate_points_per_set"]),
                    "accurate_triplet_over_all": _ratio(o["clouds"]["triplet"]["accurate_points_per_set"],
                                                        r["clouds"]["all"]["accurate_points_per_set"]),
                }
                log(f"  {r['total_s']:.2f} s per frame set")
            entries.append(entry)
    finally:
        if temp is not None:
            shutil.rmtree(temp, ignore_errors=True)
    import cv2

    synth = ", ".join(f"{e['width']}x{e['height']} " + ("reused" if e["generate_s"] is None else
                                                         f"{e['generate_s']:.0f} s") for e in entries)
    eight_bit = ("features.to_8bit gamma 0.5 (as ours)" if args.reference_8bit == "gamma" else
                 f"linear stretch [{STRETCH_LO:.2f}, {STRETCH_LO + STRETCH_SPAN:.2f}] of full scale")
    notes = [
        "",
        f"synthetic takes: {synth} (not in the figures).",
        "ours: core.reconstruction.frame_reconstruction.reconstruct_frame_set; pycolmap: core.bench.pycolmap_reference (SIFT "
        "extraction, exhaustive matching + geometric verification, point triangulator with fixed poses).",
        "Both with the TRUE cameras (truth/cameras_true.toml), on the same raw frames (no flat field); each "
        "pipeline and size in a fresh spawned process.",
        f"pycolmap 8-bit input: {eight_bit}; "
        f"num_threads {args.reference_threads}; max features "
        f"{args.reference_max_features or 'default (8192)'}. Ours: OpenCV threads {cv2.getNumThreads()}.",
        "Time: sum of the stages (frame reading, PNG writing and result conversion not counted). "
        "Peak RSS: getrusage ru_maxrss of the process (whole process).",
        "ours pairwise = one point per pairwise match (a 3-view track counts 3 times); pycolmap all = one point "
        "per track of >= 2 images.",
        f"accurate: distance to the true canopy mesh <= tol = depth change of {TOLERANCE_PX} px disparity at "
        f"{CONVERGENCE_M:.0f} m; points on lines/riser are off the mesh (in p95).",
    ]
    title = (f"chutescope bench reconstruct: synthetic ASPIRE uplook take (seed {args.seed}), "
             f"{args.frames} frame set(s) per size, figures per frame set")
    return {"title": title, "sizes": entries, "reference": None if args.no_reference else {
        "eight_bit": args.reference_8bit, "threads": args.reference_threads,
        "max_features": args.reference_max_features}, "notes": notes,
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}}


def main_bench(argv: list[str]) -> int:
    """`chutescope bench reconstruct [options]`: prints the table, returns 0."""
    args = build_parser().parse_args(list(argv))
    report = run_bench(args)
    print(render_table(report), flush=True)
    if args.json is not None:
        path = args.json.expanduser()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(_plain(report), indent=2) + "\n", encoding="utf-8")
        print(f"wrote {path}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main_bench(sys.argv[1:]))
