"""`chutescope bench flat-field TAKE`: the reconstruction's own matches with and without the
flat-field correction, on the same frame sets and the same rig.

    main_bench(argv: list[str]) -> int       (argparse inside; prints the table)

Per camera pair the epipolar-guided matches of core.reconstruction.frame_reconstruction (ratio test, mutual best,
Sampson gate) and the cycle-consistent triplets, summed over every `--step`-th complete frame
set; the take needs its gain maps (`bin/chutescope flatfield TAKE`). With `--rig` the matching
uses that rig (e.g. a synthetic take's truth/cameras_true.toml) so that a drifted calibration's
gate does not mix into the comparison.
"""
from __future__ import annotations

import argparse

import numpy as np

from ..errors import InputError


def count_matches(take, rig, frames: list[int], flat_field: bool, options) -> tuple[dict, int, int]:
    """({pair name: matches}, triplets, frame sets used)."""
    from ..reconstruction.reconstruct_job import read_set_images
    from ..reconstruction.frame_reconstruction import frame_features, match_all_pairs
    from ..reconstruction.feature_tracks import build_tracks

    per_pair: dict[str, int] = {}
    triplets = used = 0
    for k in frames:
        images, full, missing = read_set_images(take, k, flat_field)
        if missing:
            continue
        ff = frame_features(images, full, rig, options.sift)
        pairs = match_all_pairs(ff, rig, options.match)
        for p in pairs:
            name = f"{rig[p.i].name}-{rig[p.j].name}"
            per_pair[name] = per_pair.get(name, 0) + len(p)
        triplets += len(build_tracks(pairs, [len(f) for f in ff.features]).features)
        used += 1
    return per_pair, triplets, used


def main_bench(argv: list[str]) -> int:
    from ..reconstruction.reconstruct_job import use_flat_field
    from ..reconstruction.frame_reconstruction import ReconstructOptions
    from ..geometry.rig_io import load_rig
    from ..footage.take import load_take

    ap = argparse.ArgumentParser(prog="chutescope bench flat-field", description=__doc__.split("\n\n")[0])
    ap.add_argument("take", help="take folder with gain maps (bin/chutescope flatfield TAKE)")
    ap.add_argument("--rig", help="rig file for the matching (default: the take's calibration)")
    ap.add_argument("--step", type=int, default=5, help="every STEP-th frame set (default 5)")
    args = ap.parse_args(argv)
    take = load_take(args.take)
    use_flat_field(take, "on")   # without gain maps every corrected frame would be missing, not zero
    rig = load_rig(args.rig) if args.rig else take.rig
    if [c.name for c in rig] != list(take.camera_names):
        raise InputError(f"the rig's cameras {[c.name for c in rig]} are not the take's {list(take.camera_names)}",
                         path=args.rig, fix="give the rig of this take")
    n_sets = take.time_base.frame_index.shape[1]
    complete = [k for k in range(0, n_sets, max(1, args.step)) if np.all(take.time_base.frame_index[:, k] >= 0)]
    options = ReconstructOptions()
    raw, raw_triplets, used = count_matches(take, rig, complete, False, options)
    corrected, cor_triplets, used_corrected = count_matches(take, rig, complete, True, options)
    if used_corrected != used:
        raise InputError(f"{used - used_corrected} frame set(s) could be read raw but not flat-field corrected",
                         path=take.file, fix="run `bin/chutescope flatfield TAKE` again")
    print(f"{used} frame sets, rig {args.rig or take.calibration}")
    print(f"{'':12} {'raw':>8} {'corrected':>10} {'ratio':>7}")
    for name in raw:
        print(f"{name:12} {raw[name]:>8} {corrected.get(name, 0):>10} {corrected.get(name, 0) / max(raw[name], 1):>7.3f}")
    print(f"{'triplets':12} {raw_triplets:>8} {cor_triplets:>10} {cor_triplets / max(raw_triplets, 1):>7.3f}")
    return 0
