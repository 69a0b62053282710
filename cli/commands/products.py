"""`products`: every product the take's tracks and clouds allow."""
from __future__ import annotations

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


def cmd_products(args) -> int:
    from dataclasses import asdict

    from ...core.runtime.frame_runner import ConsoleProgress
    from ...core.jobs import run_job
    from ...core.products.products_job import ProductsConfig
    from ...core.reconstruction.reconstruct_job import parse_frames
    from ...core.footage.take import load_take

    take = load_take(args.take)
    window = None
    if args.profile_window:
        window = point(args.profile_window.replace(":", ","), "--profile-window", 2)
    canopy = ProductsConfig(
        frames=parse_frames(args.frames, take.time_base.n_sets) if args.frames else None,
        pivot=point(args.pivot, "--pivot", 3) if args.pivot else None,
        series=pairs(args.series, "--series"), reference_profile=args.reference_profile,
        reference_units=args.reference_units,
        profile_window_s=window, profile_cloud=args.profile_cloud, velocity=not args.no_velocity,
        velocity_points=args.velocity_points, klt_camera=args.klt_camera, cpd_dims=args.cpd_dims,
        cpd_span=args.cpd_span,
        area_smooth_window_s=args.area_smooth_window, silhouette=not args.no_silhouette,
        silhouette_window_s=args.silhouette_window, report=not args.no_report)
    system = {"window_s": args.derivative_window, "wind": point(args.wind, "--wind", 2) if args.wind else None,
              "wind_profile": args.wind_profile}
    with ConsoleProgress("products", unit="step") as progress:
        out = run_job("products", take, {"canopy": asdict(canopy), "system": system}, progress)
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
    prd = sub.add_parser("products", help="projected area, tilt, velocities, skirt contours, profile, swing, plumb "
                                          "angle, angle of attack, report",
                         description="The canopy data products from the take's clouds and vent track, and the "
                                     "canopy-payload system products from the canopy and payload tracks of ground "
                                     "cameras: one CSV per product under TAKE/analysis/products/, PNG plots, and "
                                     "TAKE/analysis/report.html.")
    prd.add_argument("take", help="take folder or take.toml")
    prd.add_argument("--frames", help="A:B[:STEP] frame sets (default: every frame set with a cloud)")
    prd.add_argument("--pivot", metavar="X,Y,Z", help="world point the canopy swings about, e.g. the line "
                                                      "confluence (default: the tracking's pivot)")
    prd.add_argument("--series", action="append", metavar="NAME=CSV",
                     help="a time series (CSV time_s,value, e.g. the load) to set against the area; repeatable")
    prd.add_argument("--reference-profile", metavar="FILE",
                     help="reference canopy profile: CSV r,z in metres, or an FEA canopy mesh (axis along its z)")
    prd.add_argument("--reference-units", default="m", choices=["m", "mm", "in"], help="units of a reference mesh")
    prd.add_argument("--area-smooth-window", type=float, default=0.04, metavar="SECONDS",
                     help="area_smooth_m2: robust local quadratic over this window (default 0.04; 0: none)")
    prd.add_argument("--silhouette-window", type=float, default=0.1, metavar="SECONDS",
                     help="area_silhouette_m2: the cloud's level over this window (default 0.1)")
    prd.add_argument("--no-silhouette", action="store_true",
                     help="skip area_silhouette_m2 (it reads every camera's image of every frame set)")
    prd.add_argument("--profile-window", metavar="T0:T1", help="seconds of the take the profile collects")
    prd.add_argument("--profile-cloud", default="triplet", choices=["triplet", "pairwise"])
    prd.add_argument("--velocity-points", default="skirt", choices=["skirt", "all"],
                     help="points given a velocity (default: the skirt, as the paper)")
    prd.add_argument("--klt-camera", help="camera whose images KLT tracks (default: the first)")
    prd.add_argument("--cpd-dims", type=int, default=2, choices=[2, 3], help="CPD in the plane (2) or in 3D")
    prd.add_argument("--cpd-span", type=int, default=1, metavar="N",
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
