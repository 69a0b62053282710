"""`products`: every product the take's tracks and clouds allow."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..arguments import pairs, point


def _print_system_products(s: dict) -> None:
    print(f"system: {s['frames_ok']} of {s['frame_sets']} frame sets with canopy and payload; wind "
          f"{s['wind']['ve_mps']:+.2f} E {s['wind']['vn_mps']:+.2f} N m/s ({s['wind']['source']})")
    for name, f in s["swing_frequency"].items():
        if f["status"] == "ok":
            print(f"  swing {name}: {f['frequency_hz']:.4f} Hz ± {f['sigma_hz']:.5f} (period {f['period_s']:.3f} s)")
        else:
            print(f"  swing {name}: {f['status']}")
    t = s.get("truth")
    if t:
        errs = ", ".join(f"{n} {e:+.3f} %" for n, e in t["swing_frequency_error_percent"].items())
        print(f"against the synthetic truth: swing frequency {t['swing_frequency_hz']:.4f} Hz, errors {errs}; "
              f"plumb RMS {t['plumb_rms_deg']:.3f} deg, angle of attack RMS canopy {t['canopy_aoa_rms_deg']:.3f} deg, "
              f"payload {t['payload_aoa_rms_deg']:.3f} deg, groundspeed RMS canopy "
              f"{t['canopy_groundspeed_rms_m_s']:.3f} m/s, payload {t['payload_groundspeed_rms_m_s']:.3f} m/s")
    print(f"wrote {Path(s['files']['system']).parent}: system.csv, swing_image.csv, swing_frequency.csv, plots")


def _frames(value: str, take) -> list:
    from ...core.reconstruction.reconstruct_job import parse_frames

    return parse_frames(value, take.time_base.n_sets)


def _profile_window(value: str, take) -> list:
    return point(value.replace(":", ","), "--profile-window", 2)


def _off(value: bool, take) -> bool:
    return not value


# the options as the products job takes them: argument -> (group, key, its value from the argument
# and the take, None: as given). Only the options given on the command line go to the job (the
# products parser has no defaults: the job's Config has them), so that the job can refuse those
# that do not apply to the take's kind (core.jobs.check_products_options).
OPTIONS = {
    "frames": ("canopy", "frames", _frames),
    "pivot": ("canopy", "pivot", lambda v, take: point(v, "--pivot", 3)),
    "series": ("canopy", "series", lambda v, take: pairs(v, "--series")),
    "reference_profile": ("canopy", "reference_profile", None),
    "reference_units": ("canopy", "reference_units", None),
    "area_smooth_window": ("canopy", "area_smooth_window_s", None),
    "silhouette_window": ("canopy", "silhouette_window_s", None),
    "no_silhouette": ("canopy", "silhouette", _off),
    "profile_window": ("canopy", "profile_window_s", _profile_window),
    "profile_cloud": ("canopy", "profile_cloud", None),
    "velocity_points": ("canopy", "velocity_points", None),
    "klt_camera": ("canopy", "klt_camera", None),
    "cpd_dims": ("canopy", "cpd_dims", None),
    "cpd_span": ("canopy", "cpd_span", None),
    "no_velocity": ("canopy", "velocity", _off),
    "no_report": ("canopy", "report", _off),
    "wind": ("system", "wind", lambda v, take: point(v, "--wind", 2)),
    "wind_profile": ("system", "wind_profile", None),
    "derivative_window": ("system", "window_s", None),
}


def option_flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def products_config(args, take) -> dict:
    """The products job's config from the options given on the command line; InputError for
    those the take's kind has no use for, named as the user typed them."""
    from ...core.jobs import check_products_options

    given = {dest: value for dest, value in vars(args).items() if dest in OPTIONS}
    flags = {OPTIONS[dest][:2]: option_flag(dest) for dest in given}
    config = {"canopy": {}, "system": {}}
    check_products_options(take, [k for g, k in flags if g == "canopy"], [k for g, k in flags if g == "system"],
                           name=lambda group, key: flags[(group, key)])
    for dest, value in given.items():
        group, key, convert = OPTIONS[dest]
        config[group][key] = convert(value, take) if convert else value
    return config


def cmd_products(args) -> int:
    from ...core.runtime.frame_runner import ConsoleProgress
    from ...core.jobs import run_job
    from ...core.footage.take import load_take

    take = load_take(args.take)
    config = products_config(args, take)
    with ConsoleProgress("products", unit="step") as progress:
        out = run_job("products", take, config, progress)
    if out["system"]:
        _print_system_products(out["system"])
    if out["canopy_relative"]:
        print(f"wrote {out['canopy_relative']['plots'][0]}")
    if out["canopy"] is None:
        if out["report"]:
            print(f"wrote {out['report']}")
        return 0
    _print_canopy_products(out["canopy"])
    return 0


def _print_canopy_products(s: dict) -> None:
    p = s["products"]
    a = p["area"]
    print(f"area: {a['frames_ok']} of {len(s['frames'])} frame sets, "
          f"median {a['area_m2'].get('median', float('nan')):.2f} m^2, hull bias removed "
          f"{a['hull_bias_removed_percent'].get('median', float('nan')):.2f} % (median), "
          f"sigma {a['sigma_m2'].get('median', float('nan')):.2f} m^2 (propagated, with the rig's depth scale), "
          f"{a['sigma_mc_m2'].get('median', float('nan')):.2f} m^2 (Monte Carlo, the points' noise alone)")
    print(f"tilt: {p['tilt']['frames_ok']} frame sets; skirt contours: {p['skirt']['frames_ok']}; "
          f"profile: {p['profile'].get('n_frames', 0)} frame sets")
    for method in ("klt", "cpd"):
        if f"velocity_{method}" in p:
            print(f"velocity {method}: {p[f'velocity_{method}']['frames_ok']} frame pairs")
    for note in s["notes"]:
        print(f"  note: {note}")
    truth = s.get("truth")
    if truth:
        print("against the synthetic truth:")
        for label, key in (("area per frame", "estimate"), ("area smoothed", "smoothed"),
                           ("area silhouette", "silhouette"), ("area hull", "hull")):
            e = truth.get("area", {}).get(key, {})
            if e.get("n"):
                print(f"  {label}: mean {e['mean_percent']:+.2f} %, sd {e['std_percent']:.2f} %, "
                      f"max |error| {e['max_abs_percent']:.2f} %, within 2 %: {100 * e['within_2_percent']:.0f} % "
                      f"of {e['n']} frame sets")
        t = truth.get("tilt", {})
        if t.get("n"):
            print(f"  tilt: RMS {t['rms_deg']:.3f} deg, max |error| {t['max_abs_deg']:.3f} deg "
                  f"(within 0.2 deg: {100 * t['within_0.2_deg']:.0f} %)")
        for method, v in truth.get("velocity", {}).items():
            if not isinstance(v, dict):          # the comparison's error, e.g. {"error": "..."}
                print(f"  velocity {method}: {v}")
                continue
            for scope, e in (("all points", v), (f"within {v.get('near_surface', {}).get('within_m', 0.5)} m of "
                                                 "the true surface", v.get("near_surface", {}))):
                if e.get("points"):
                    line = (f"  velocity {method}, {scope}: RMS error {e['rms_error_m_s']:.3f} m/s "
                            f"(true median speed {e['true_median_speed_m_s']:.3f} m/s, {e['points']} points)")
                    if "rel_rms_error_m_s" in e:
                        line += (f"; vent subtracted: median speed {e['rel_median_speed_m_s']:.3f} m/s "
                                 f"(true {e['rel_true_median_speed_m_s']:.3f}), RMS error {e['rel_rms_error_m_s']:.3f} m/s")
                    print(line)
        sk = truth.get("skirt", {})
        if sk.get("n"):
            print(f"  skirt diameter: RMS error {sk['diameter_rms_error_m']:.3f} m (mean {sk['diameter_mean_error_m']:+.3f})")
    print(f"wrote {Path(s['products']['area']['file']).parent}" + (f" and {s['report']}" if s.get("report") else ""))


def add_parser(sub) -> None:
    # no defaults (argparse.SUPPRESS): an option not given is not in the namespace, and the job's
    # Config has the defaults; so an option given where the take's kind has no use for it is refused
    prd = sub.add_parser("products", help="projected area, tilt, velocities, skirt contours, profile, swing, plumb "
                                          "angle, angle of attack, report",
                         description="The canopy data products from the take's clouds and vent track, and the "
                                     "canopy-payload system products from the canopy and payload tracks of ground "
                                     "cameras: one CSV per product under TAKE/analysis/products/, PNG plots, and "
                                     "TAKE/analysis/report.html. The canopy products' options apply to uplook "
                                     "takes, the ground cameras' to ground gimbal camera takes: given for another "
                                     "kind of take, they are refused.",
                         argument_default=argparse.SUPPRESS)
    prd.add_argument("take", help="take folder or take.toml")
    prd.add_argument("--frames", help="A:B[:STEP] frame sets (default: every frame set with a cloud)")
    prd.add_argument("--pivot", metavar="X,Y,Z", help="world point the canopy swings about, e.g. the line "
                                                      "confluence (default: the tracking's pivot)")
    prd.add_argument("--series", action="append", metavar="NAME=CSV",
                     help="a time series (CSV time_s,value, e.g. the load) to set against the area; repeatable")
    prd.add_argument("--reference-profile", metavar="FILE",
                     help="reference canopy profile: CSV r,z in metres, or an FEA canopy mesh (axis along its z)")
    prd.add_argument("--reference-units", choices=["m", "mm", "in"], help="units of a reference mesh (default m)")
    prd.add_argument("--area-smooth-window", type=float, metavar="SECONDS",
                     help="area_smooth_m2: robust local quadratic over this window (default 0.04; 0: none)")
    prd.add_argument("--silhouette-window", type=float, metavar="SECONDS",
                     help="area_silhouette_m2: the cloud's level over this window (default 0.1)")
    prd.add_argument("--no-silhouette", action="store_true",
                     help="skip area_silhouette_m2 (it reads every camera's image of every frame set)")
    prd.add_argument("--profile-window", metavar="T0:T1", help="seconds of the take the profile collects")
    prd.add_argument("--profile-cloud", choices=["triplet", "pairwise"],
                     help="the cloud the profile collects (default triplet: the accurate points, as the paper)")
    prd.add_argument("--velocity-points", choices=["skirt", "all"],
                     help="points given a velocity (default: the skirt, as the paper)")
    prd.add_argument("--klt-camera", help="camera whose images KLT tracks (default: the first)")
    prd.add_argument("--cpd-dims", type=int, choices=[2, 3], help="CPD in the plane (2, the default) or in 3D")
    prd.add_argument("--cpd-span", type=int, metavar="N",
                     help="CPD registers frame set k onto k+N (default 1: consecutive clouds); the velocity is "
                          "the pair's mean. The clouds' noise is the same at any N, the motion grows with N")
    prd.add_argument("--no-velocity", action="store_true", help="skip the velocities (the slowest product)")
    prd.add_argument("--no-report", action="store_true", help="write the products without report.html")
    prd.add_argument("--wind", metavar="VE,VN", help="ground cameras: constant wind, m/s east and north (default: the "
                                                     "mean groundspeed of canopy and payload, as the paper)")
    prd.add_argument("--wind-profile", metavar="CSV", help="ground cameras: wind by height, columns z_m,ve_mps,vn_mps")
    prd.add_argument("--derivative-window", type=float, metavar="SECONDS",
                     help="ground cameras: the smoothing differentiator's window (default: half the swing period)")
    prd.set_defaults(func=cmd_products)
