"""`chutescope bench cpd`: our non-rigid CPD (core/products/cpd.py) against pycpd's DeformableRegistration
on the same synthetic problems with a known deformation.

    main_bench(argv: list[str]) -> int       (argparse inside; prints the table)

Problems (synthetic_problem, also used by tests/core/products/test_cpd.py), per dimension D and seed:
 * source: --points points, uniform on a 4 m radius disk (D = 2) or on a canopy-like spherical
   cap (radius 5 m, 70 degree half-angle, 45 m from the origin; D = 3: a surface, as a canopy
   cloud is);
 * true displacement: a drift of 3 % of the source's RMS radius (its RMS distance to its centroid)
   plus four Gaussian bumps of width 0.6 RMS radius and amplitude 7 % of it, centred on random
   source points;
 * target: source + displacement + Gaussian noise of sigma = --noise x RMS radius per coordinate,
   plus --outliers x points uniform outliers in the bounding box (10 % larger), shuffled.

Both pipelines get the same beta, lambda (pycpd's alpha) and w. Ours normalises internally
(each set centred, one common scale: see core/products/cpd.py) and beta/lambda are in those units; pycpd
does not normalise, so it gets the same normalised sets and its result is mapped back, which
makes the parameters mean the same thing. pycpd keeps its defaults: tolerance 1e-3 on the change
of sigma2 (normalised units) and max_iterations 100; it is reported as stopped early when its
last iteration still changed sigma2 by more than EARLY_SIGMA2_CHANGE of its value (it stopped on
its tolerance, not at the fixed point).

Figures per problem and pipeline:
 * seconds: the whole call (ours: normalisation, kernel factor and EM; pycpd: its constructor,
   which builds the dense kernel, and register()), and seconds per iteration;
 * iterations and the stop reason;
 * displacement error: RMS over the source points of |estimated - true displacement|;
 * noise floor: sigma sqrt(D), the RMS length of the noise vectors, i.e. the error of taking
   each source point's own noisy target point as its position (perfect correspondence);
   below 1 the smooth deformation averages the noise out;
 * final sigma2 (input units, m^2) and sqrt(sigma2) / noise sigma (1 when the mixture's
   variance has settled on the noise);
 * the time ratio ours / pycpd.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

import numpy as np

from ..products.cpd import register_nonrigid
from .arguments import number

DRIFT = 0.03                 # fractions of the source's RMS radius
BUMP_AMPLITUDE = 0.07
BUMP_WIDTH = 0.6
N_BUMPS = 4
EARLY_SIGMA2_CHANGE = 0.01   # relative sigma2 change of the last iteration that means "not converged"


# ---- problems ------------------------------------------------------------------------------
@dataclass
class SyntheticProblem:
    target: np.ndarray              # (N, D): deformed source + noise (+ outliers), shuffled
    source: np.ndarray              # (M, D)
    true_displacement: np.ndarray   # (M, D)
    noise: float                    # noise sigma per coordinate, input units (m)
    rms_radius: float               # of the source, m

    @property
    def noise_floor(self) -> float:
        """RMS length of the noise vectors: sigma sqrt(D)."""
        return self.noise * math.sqrt(self.source.shape[1])

    def displacement_error(self, displacement: np.ndarray) -> float:
        """RMS over the source points of |displacement - true displacement|."""
        return float(np.sqrt(np.mean(np.sum((displacement - self.true_displacement) ** 2, axis=1))))


def synthetic_problem(n_points: int, dims: int, noise: float, seed: int, outliers: float = 0.0) -> SyntheticProblem:
    """The problem of the module docstring; noise and outliers are fractions (of the RMS radius,
    of n_points)."""
    rng = np.random.default_rng(seed)
    if dims == 2:
        r = 4.0 * np.sqrt(rng.random(n_points))
        a = rng.uniform(0, 2 * np.pi, n_points)
        source = np.column_stack([r * np.cos(a), r * np.sin(a)]) + [3.0, -2.0]
    elif dims == 3:  # uniform on the cap: cos(polar angle) uniform
        c = rng.uniform(math.cos(math.radians(70)), 1.0, n_points)
        a = rng.uniform(0, 2 * np.pi, n_points)
        s = np.sqrt(1 - c * c)
        source = 5.0 * np.column_stack([s * np.cos(a), s * np.sin(a), c]) + [2.0, -1.0, 45.0]
    else:
        raise ValueError(f"dims must be 2 or 3, got {dims}")
    rms_radius = float(np.sqrt(np.mean(np.sum((source - source.mean(axis=0)) ** 2, axis=1))))
    drift = rng.normal(size=dims)
    displacement = np.tile(DRIFT * rms_radius * drift / np.linalg.norm(drift), (n_points, 1))
    centres = source[rng.choice(n_points, N_BUMPS, replace=False)]
    amplitudes = rng.normal(size=(N_BUMPS, dims))
    amplitudes *= (BUMP_AMPLITUDE * rms_radius / np.linalg.norm(amplitudes, axis=1))[:, None]
    d2 = np.sum((source[:, None, :] - centres[None, :, :]) ** 2, axis=2)
    displacement += np.exp(-d2 / (2 * (BUMP_WIDTH * rms_radius) ** 2)) @ amplitudes
    sigma = noise * rms_radius
    target = source + displacement + rng.normal(scale=sigma, size=source.shape)
    n_out = int(round(outliers * n_points))
    if n_out:
        lo, hi = target.min(axis=0), target.max(axis=0)
        pad = 0.05 * (hi - lo)
        target = np.vstack([target, rng.uniform(lo - pad, hi + pad, size=(n_out, dims))])
    target = target[rng.permutation(len(target))]
    return SyntheticProblem(target=target, source=source, true_displacement=displacement, noise=sigma,
                            rms_radius=rms_radius)


# ---- the pipelines -------------------------------------------------------------------------
def _figures(problem: SyntheticProblem, moved: np.ndarray, seconds: float, iterations: int, sigma2: float,
             converged: bool, reason: str) -> dict:
    err = problem.displacement_error(moved - problem.source)
    return {"seconds": seconds, "seconds_per_iteration": seconds / max(iterations, 1), "iterations": iterations,
            "displacement_error_m": err, "error_over_noise_floor": err / problem.noise_floor,
            "sigma2_m2": sigma2, "sigma_over_noise": math.sqrt(sigma2) / problem.noise,
            "converged": converged, "reason": reason}


def run_ours(problem: SyntheticProblem, beta: float, lam: float, w: float) -> dict:
    r = register_nonrigid(problem.target, problem.source, beta=beta, lam=lam, w=w)
    out = _figures(problem, r.moved, r.seconds, r.iterations, r.sigma2, r.converged, r.reason)
    out["kernel_rank"] = r.kernel_rank
    return out


def run_pycpd(problem: SyntheticProblem, beta: float, lam: float, w: float) -> dict:
    """pycpd on the sets normalised as ours does (same beta/lambda meaning), defaults otherwise."""
    from pycpd import DeformableRegistration

    x, y = problem.target, problem.source
    x_mean, y_mean = x.mean(axis=0), y.mean(axis=0)
    scale = math.sqrt((np.sum((x - x_mean) ** 2) + np.sum((y - y_mean) ** 2)) / (len(x) + len(y)))
    t0 = time.perf_counter()
    reg = DeformableRegistration(X=(x - x_mean) / scale, Y=(y - y_mean) / scale, alpha=lam, beta=beta, w=w)
    moved, _ = reg.register()
    seconds = time.perf_counter() - t0
    change = float(reg.diff / reg.sigma2)   # the last iteration's |d sigma2| relative to sigma2
    if reg.diff <= reg.tolerance:
        early = change > EARLY_SIGMA2_CHANGE
        reason = (f"|d sigma2| {reg.diff:.2g} <= tol {reg.tolerance:g} after {reg.iteration} iterations"
                  + (f"; STOPPED EARLY: sigma2 still changing {100 * change:.2g} %/iteration" if early else ""))
    else:
        early = True
        reason = f"max_iterations {reg.max_iterations} reached (|d sigma2| {reg.diff:.2g})"
    out = _figures(problem, moved * scale + x_mean, seconds, reg.iteration, reg.sigma2 * scale * scale,
                   not early, reason)
    out["stopped_early"] = early
    return out


# ---- the table -----------------------------------------------------------------------------
COLUMNS = (("pipeline", "pipeline", "s"), ("D", "dims", "d"), ("points", "points", "d"),
           ("noise", "noise", "g"), ("seed", "seed", "d"), ("seconds", "seconds", ".2f"),
           ("s/iter", "seconds_per_iteration", ".3f"), ("iter", "iterations", "d"),
           ("disp err m", "displacement_error_m", ".5f"), ("floor m", "noise_floor_m", ".5f"),
           ("err/floor", "error_over_noise_floor", ".3f"), ("sigma2 m^2", "sigma2_m2", ".3e"),
           ("sigma/noise", "sigma_over_noise", ".3f"), ("stop", "reason", "s"))


def render_table(report: dict) -> str:
    rows = [[format(run[key], fmt) for _, key, fmt in COLUMNS] for run in report["runs"]]
    heads = [h for h, _, _ in COLUMNS]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(heads)]

    def line(cells):  # the last column (stop reason) is left-aligned and unpadded
        return "  ".join(c.rjust(wd) for c, wd in zip(cells[:-1], widths)) + "  " + cells[-1]

    out = [report["title"], line(heads), "-" * (sum(widths[:-1]) + 2 * len(widths) + len(heads[-1]))]
    out += [line(r) for r in rows]
    if report["ratios"]:
        out += ["", "time ours / pycpd:"]
        out += [f"  D={r['dims']} noise {r['noise']:g} seed {r['seed']}: {r['seconds']:.3f}x "
                f"({r['seconds_per_iteration']:.3f}x per iteration)" for r in report["ratios"]]
    return "\n".join(out + report["notes"])


# ---- arguments and main --------------------------------------------------------------------
def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of whole numbers") from None
    if not values:
        raise argparse.ArgumentTypeError("give at least one value")
    return values


def _dims(text: str) -> list[int]:
    values = _int_list(text)
    if any(v not in (2, 3) for v in values):
        raise argparse.ArgumentTypeError(f"dimensions must be 2 or 3, got {text!r}")
    return values


def _fractions(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None
    if not values or any(not 0 <= v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"give fractions in [0, 1), got {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="chutescope bench cpd",
        description="Non-rigid CPD (core/products/cpd.py) against pycpd's DeformableRegistration on synthetic 2D/3D "
                    "sets with a known smooth deformation: time, iterations and displacement error.")
    fraction, positive = number(float, minimum=0, below=1), number(float, above=0)
    p.add_argument("--points", type=number(int, minimum=10), default=2000,
                   help="source points (default 2000; the target has as many, plus the outliers)")
    p.add_argument("--dims", type=_dims, default=[2, 3], metavar="D[,D]", help="dimensions (default 2,3)")
    p.add_argument("--noise", type=_fractions, default=[0.005], metavar="F[,F...]",
                   help="noise sigma per coordinate as a fraction of the source's RMS radius (default 0.005)")
    p.add_argument("--seeds", type=_int_list, default=[0], metavar="S[,S...]", help="problem seeds (default 0)")
    p.add_argument("--outliers", type=fraction, default=0.0, metavar="F",
                   help="uniform outliers added to the target, as a fraction of --points (default 0)")
    p.add_argument("--w", type=fraction, default=0.0, metavar="F", help="outlier weight w, both (default 0)")
    p.add_argument("--beta", type=positive, default=2.0, help="kernel width, normalised units (default 2)")
    p.add_argument("--lam", type=positive, default=2.0, help="regularisation lambda, pycpd's alpha (default 2)")
    p.add_argument("--no-reference", action="store_true",
                   help="skip pycpd (it needs O(M^3) time and an N x M x D array: impractical beyond ~5k points)")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the figures as JSON")
    return p


def run_bench(args, log=lambda s: print(s, file=sys.stderr, flush=True)) -> dict:
    runs, ratios = [], []
    for dims in args.dims:
        for noise in args.noise:
            for seed in args.seeds:
                problem = synthetic_problem(args.points, dims, noise, seed, args.outliers)
                common = {"dims": dims, "points": args.points, "seed": seed, "noise": noise,
                          "noise_floor_m": problem.noise_floor}
                log(f"D={dims} noise {noise:g} seed {seed}: ours ...")
                ours = {"pipeline": "ours", **common, **run_ours(problem, args.beta, args.lam, args.w)}
                runs.append(ours)
                if args.no_reference:
                    continue
                log(f"D={dims} noise {noise:g} seed {seed}: pycpd ...")
                ref = {"pipeline": "pycpd", **common, **run_pycpd(problem, args.beta, args.lam, args.w)}
                runs.append(ref)
                ratios.append({"dims": dims, "seed": seed, "noise": noise,
                               "seconds": ours["seconds"] / ref["seconds"],
                               "seconds_per_iteration": ours["seconds_per_iteration"] / ref["seconds_per_iteration"]})
    notes = [
        "",
        f"beta {args.beta:g}, lambda {args.lam:g}, w {args.w:g} (normalised units: each set centred, one common "
        f"scale = RMS radius of both); outliers {args.outliers:g} x points; noise sigma = noise x RMS radius.",
        "floor = noise sigma x sqrt(D), the RMS length of the noise vectors; err = RMS |estimated - true "
        "displacement| over the source points.",
        "ours: core.products.cpd.register_nonrigid defaults (tol 1e-6 on the relative objective change, max_iter 150, "
        "low-rank kernel to trace error 1e-8)"
        + (f"; kernel ranks {sorted({r['kernel_rank'] for r in runs if r['pipeline'] == 'ours'})}." if runs else "."),
    ]
    if not args.no_reference:
        notes.append(f"pycpd {version('pycpd')}: DeformableRegistration with its defaults (tolerance 1e-3 on "
                     "|d sigma2|, max_iterations 100), full-rank kernel, given the same normalised sets; STOPPED "
                     f"EARLY: its last iteration changed sigma2 by more than {100 * EARLY_SIGMA2_CHANGE:g} %.")
    notes.append(f"one process, {os.cpu_count()} CPU(s), numpy {np.__version__}.")
    extra = round(args.outliers * args.points)
    title = (f"chutescope bench cpd: non-rigid CPD, {args.points} source vs {args.points} target points"
             + (f" + {extra} outliers" if extra else ""))
    return {"title": title, "runs": runs, "ratios": ratios, "notes": notes,
            "parameters": {"beta": args.beta, "lam": args.lam, "w": args.w, "outliers": args.outliers},
            "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0], "numpy": np.__version__}}


def main_bench(argv: list[str]) -> int:
    """`chutescope bench cpd [options]`: prints the table, returns 0."""
    args = build_parser().parse_args(list(argv))
    report = run_bench(args)
    print(render_table(report), flush=True)
    if args.json is not None:
        path = args.json.expanduser()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {path}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main_bench(sys.argv[1:]))
