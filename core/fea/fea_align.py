"""Place an FEA canopy surface onto the measured canopy: axis step, then a weighted robust
surface fit ("icp").

    mesh_axis(mesh) -> (axis, vent, info)                the FEA canopy's own axis and vent
    axis_transform(mesh, vent_w, axis_w, *, axis=None, vent=None) -> 4x4 (FEA -> world)
    cloud_covariances(xyz, cameras, reproj_px, rig) -> (n, 3, 3)   per-point triangulation covariance
    line_of_sight_covariances(xyz, reproj_px, angle_deg) -> (n, 3, 3)   the same without a rig
    gore_period(mesh, axis, vent) -> {"order", "period_deg", ...}  the FEA canopy's N-fold symmetry
    fit_surface(frames, meshes, ...) -> dict            the fit itself, over one or several frame sets
    icp_refine(points_w, mesh, T_init, ...) -> (4x4, info)
    align_mesh(mesh, points_w, *, mode="icp", vent_w=None, axis_w=None, ...) -> Alignment
    align_window(meshes, frames, ...) -> (transforms per frame, fit info)   pooled frame sets

Every transform maps FEA coordinates (metres, as read by core/meshes/fea_mesh.py) to the take's world
frame (camera 1); the measured cloud is never moved.

Axis step. The FEA canopy's axis is the distinct principal axis of its surface: of the
area-weighted second moments of the triangle centroids about their area-weighted centroid,
a surface of revolution has two equal eigenvalues (across the axis) and one different (along
it); the axis is the eigenvector whose eigenvalue differs most from the mean of the other two.
It passes through that centroid. Its direction is turned toward the crown: the end of the
axis whose surface lies nearest the axis (the mean distance from the axis of the 20 % of the
surface area at each end; the skirt is the wide end). The vent is the point of the axis at
the crown-most axial coordinate of the surface (the vent edge of an open vent, the apex of a
closed crown). Both can be given instead (a half or quarter model, or a canopy that is not
nearly axisymmetric). The step maps the FEA vent onto the measured (smoothed) vent and the
FEA axis onto the measured canopy axis (pivot -> vent) by the smallest rotation; the rotation
about the axis is left as it is in the FEA file.

Surface fit ("icp" step). A correction of the axis step in the canonical frame (origin at the
FEA vent, z along the FEA axis): a rotation about the vent (tilt_x, tilt_y, twist), a shift of
the vent (lateral_x, lateral_y, axial), and a uniform offset of the FEA surface along its
normals (offset: the measured surface's signed distance from the FEA one, fitted so that a
normal offset of the FEA model is reported instead of being absorbed by the axial shift).
Pooled over several frame sets (align_window) each frame keeps its own axis step (its own
smoothed vent and axis) and the correction is shared, with a twist and an axial shift that may
drift linearly with the frame number (twist_rate, axial_rate: the smoothed vent's depth error
and the canopy's slow twist change within a window). Per measured point: its covariance C
(triangulation: a needle along the viewing ray, a few hundred times longer than wide at
1280x800), its correspondence where the line through it along C's long axis crosses the FEA
surface (the closest point would pair a band point displaced along the ray with the wrong part
of the band, or with the skirt's edge; without C it is the closest point), residual = signed
distance to that face's plane minus the offset, weight 1 / (m^T C m + 1 mm^2) (Mahalanobis along
the normal m), Tukey's biweight on the residual over a robust scale (MAD, re-estimated each
iteration: points on suspension lines and false matches get no weight); points without a
correspondence (beyond the skirt, in the vent or the gap) are left out. Gauss-Newton on the
fitted degrees of freedom; their covariance is the robust sandwich s^2 H^-1 G H^-1 of the final
normal equations.

Degrees of freedom (hold="auto"): the twist is fitted only when the FEA surface has gores
(gore_period: an N-fold harmonic of its radius), first searched on a grid over one gore angle,
then refined — the twist of an axisymmetric surface is not observable, and that of a gored one
only modulo the gore angle (reported); the gore scallops (±4 cm on the synthetic DGB) otherwise
read as a spurious offset. Tilt and lateral shift stay at the axis step unless the points fix
them better than 0.05 deg / 1 cm (a dense cloud does; a reconstructed triplet cloud of a few
hundred points per frame does not, while the vent track and pivot give the axis to a few
thousandths of a degree). The axial shift is fitted (axial="fit"), or held at the smoothed vent
(axial="vent") or at the measured skirt rim (axial="skirt", core/products/skirt_contour.py). The axial
drift rate is fitted when three or more frame sets are pooled; the twist rate only when asked
for (hold without it): over a window of +-5 frame sets the canopy twists by a few tenths of a
degree, and with an FEA shape that differs from the measured one (breathing) the twist rate
soaks up the shape change instead. A fitted DOF whose sigma exceeds 1 deg or 1 % of the FEA
diameter, or fewer inliers than 30 % of the points (10 per DOF), is refused with InputError: the
fit is not determined.

Anchors and the normal offset. With axial="fit" the offset is separated from the axial shift by
the shape: the crown's normals are along the axis, the band's across it, and the band's points,
seen nearly edge-on, are the best measured along their normals. axial="vent" compares with the
vents coincident: a normal offset of the FEA model moves its vent edge along the axis too, so the
crown then matches and only the band shows the offset. axial="skirt" holds the FEA skirt at the
measured rim, which core/products/skirt_contour.py places ~0.2 m up the band on the synthetic DGB: that
far off axially.

Residuals. After each step: RMS, mean and median |.| of the true signed point-to-surface
distance of the measured points (core/fea/fea_compare.py); for the fit, the fitted and held DOFs
with sigma, the robust scale (1 when the covariances describe the noise), inlier counts, and
per frame set the weighted robust mean signed distance with its sigma; between steps, the
rotation angle and the shift of the FEA vent.

Failure. A mesh that does not overlap the cloud is refused with InputError, never returned:
the measured points' median distance to the surface (before and after the fit) above 20 % of
the FEA diameter, too few inliers, a fit that is not determined, or (axis step) a measured
canopy whose radius differs from the FEA's by more than a factor 2 (wrong units).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .fea_compare import SurfaceQuery, canopy_frame_coordinates, transform_points
from .mesh_frame import (gore_profile, axis_transform, canonical_frame, fea_skirt_height, mesh_axis, mesh_diameter,
                         rotation_angle_deg)
from .surface_fit import FIT_ITERATIONS, FitFrame, TWIST_MODES, fit_surface, transform_for


FAR_FRACTION = 0.20       # median |distance| / FEA diameter above this: the mesh is far from the cloud


SIZE_RATIO = 2.0          # measured / FEA radius outside [1/2, 2]: wrong units or wrong model


AXIAL_ANCHORS = ("fit", "vent", "skirt")


SIGMA_FLOOR_PX_FRACTION = 0.5   # per-point matching noise: sqrt(reproj^2 + (this x median reproj)^2)


@dataclass
class Alignment:
    transform: np.ndarray                 # 4x4, FEA -> world
    mode: str
    steps: list = field(default_factory=list)   # per step: name, transform, residuals, change
    fea_axis: np.ndarray | None = None    # in FEA coordinates
    fea_vent: np.ndarray | None = None
    fea_diameter_m: float = float("nan")
    fit: dict | None = None               # the surface fit's report (fit_surface()["info"])

    def as_dict(self) -> dict:
        return {"mode": self.mode, "transform": np.asarray(self.transform).tolist(),
                "fea_axis": None if self.fea_axis is None else self.fea_axis.tolist(),
                "fea_vent_m": None if self.fea_vent is None else self.fea_vent.tolist(),
                "fea_diameter_m": self.fea_diameter_m, "steps": self.steps, "fit": self.fit}


def residuals(points_w, mesh, T, query: SurfaceQuery | None = None) -> dict:
    q = query if query is not None else SurfaceQuery(mesh, T)
    d, _ = q.signed_distance(points_w)
    a = np.abs(d)
    return {"rms_m": float(np.sqrt(np.mean(d ** 2))), "mean_signed_m": float(d.mean()),
            "median_abs_m": float(np.median(a)), "n_points": int(len(d))}


def check_near(res: dict, diameter: float, step: str, path) -> None:
    if not (res["median_abs_m"] <= FAR_FRACTION * diameter):
        raise InputError(
            f"the FEA mesh is far from the measured cloud after the {step} step: the points' median "
            f"distance to the surface is {res['median_abs_m']:.3g} m, more than "
            f"{100 * FAR_FRACTION:.0f} % of the FEA canopy's {diameter:.3g} m diameter", path=path,
            fix="check --units and that the mesh is the canopy in the take's world frame "
                "(or use --align axis / icp to place it from the vent track)")


def matching_sigma_px(reproj_px, floor_fraction: float = SIGMA_FLOOR_PX_FRACTION) -> np.ndarray:
    """Per-point matching noise (pixels, per image coordinate): the point's own RMS reprojection
    residual in quadrature with a floor of floor_fraction x the cloud's median one (a point whose
    residual is small by chance must not get an unbounded weight). On the 1280x800 synthetic
    take the triplet points' error along the ray grows with their residual as this predicts."""
    rp = np.asarray(reproj_px, float).reshape(-1)
    ok = np.isfinite(rp)
    med = float(np.median(rp[ok])) if ok.any() else 0.0
    floor = max(floor_fraction * med, 1e-3)
    return np.sqrt(np.where(ok, rp, med) ** 2 + floor ** 2)


def cloud_covariances(xyz, cameras, reproj_px, rig) -> np.ndarray:
    """(n, 3, 3) world covariance (m^2) of each triangulated point: sigma_i^2 (J^T J)^-1 from the
    projection Jacobians of the cameras that see it (bit c of `cameras` = camera c of `rig`, as
    core/reconstruction/cloud_store.py stores it; core/reconstruction/cloud_accuracy.point_covariances), sigma_i from
    matching_sigma_px. Points seen by fewer than two cameras get NaN (left out by the fit)."""
    from ..reconstruction.cloud_accuracy import point_covariances

    X = np.asarray(xyz, float).reshape(-1, 3)
    bits = np.asarray(cameras, np.int64).reshape(-1)
    seen = np.stack([(bits >> v) & 1 for v in range(len(rig))], axis=1).astype(bool)
    out = np.full((len(X), 3, 3), np.nan)
    ok = (seen.sum(axis=1) >= 2) & np.all(np.isfinite(X), axis=1)
    if ok.any():
        out[ok] = point_covariances(X[ok], seen[ok], rig, 1.0)
    s = matching_sigma_px(reproj_px)
    return out * (s ** 2)[:, None, None]


def line_of_sight_covariances(xyz, reproj_px, angle_deg, viewpoint=(0.0, 0.0, 0.0),
                              focal_px: float = 1000.0) -> np.ndarray:
    """(n, 3, 3) covariance of points when the rig is not at hand: lateral sigma = matching
    sigma x range / focal_px, along the line of sight from `viewpoint` (camera 1 = the world
    origin) 1 / tan(triangulation angle) times that. Only the relative weights matter to the
    fit, whose scale is estimated from the residuals."""
    X = np.asarray(xyz, float).reshape(-1, 3)
    los = X - np.asarray(viewpoint, float)
    rng_m = np.linalg.norm(los, axis=1)
    los = los / np.maximum(rng_m, 1e-300)[:, None]
    lat = matching_sigma_px(reproj_px) * rng_m / focal_px
    ratio = 1.0 / np.tan(np.radians(np.clip(np.asarray(angle_deg, float).reshape(-1), 0.01, 89.0)))
    ll = los[:, :, None] * los[:, None, :]
    return (lat ** 2)[:, None, None] * (np.eye(3)[None] + (ratio ** 2 - 1)[:, None, None] * ll)


def measured_skirt_shift(frames, fea_axis, fea_vent, fea_skirt_z: float, viewpoint=(0.0, 0.0, 0.0)) -> dict:
    """Axial shift of the FEA vent that puts the FEA skirt on the measured rim: the skirt contour
    (core/products/skirt_contour.py) fitted to the frames' points in the canonical frame of their axis
    steps (z from the smoothed vent along the measured axis), minus the FEA skirt's height."""
    from ..products.skirt_contour import fit_skirt_contour, select_skirt_points

    H = canonical_frame(fea_axis, fea_vent)
    q, views = [], []
    for f in frames:
        A = np.linalg.inv(np.asarray(f.T_init, float) @ H)
        p = transform_points(A, np.asarray(f.points, float).reshape(-1, 3))
        q.append(p[np.all(np.isfinite(p), axis=1)])
        views.append(transform_points(A, np.asarray(viewpoint, float)))
    q = np.concatenate(q)
    view = np.mean(views, axis=0)
    mask = select_skirt_points(q, np.eye(3), np.zeros(3), viewpoint=view)
    contour = fit_skirt_contour(q[mask], np.eye(3), np.zeros(3), viewpoint=view)
    return {"shift_m": float(contour.height_m - fea_skirt_z), "measured_rim_z_m": float(contour.height_m),
            "fea_skirt_z_m": float(fea_skirt_z), "rim_points": int(mask.sum()), "rim_rms_m": float(contour.rms_m)}


def transform_change(T0, T1, vent_fea) -> dict:
    D = T1 @ np.linalg.inv(T0)
    D[:3, :3] /= np.cbrt(np.linalg.det(D[:3, :3]))     # a fitted size (--fit-scale) is not a rotation
    p = np.asarray(vent_fea, float)
    return {"rotation_deg": rotation_angle_deg(D),
            "vent_shift_m": float(np.linalg.norm(transform_points(T1, p) - transform_points(T0, p)))}


def _check_options(axial, twist):
    if axial not in AXIAL_ANCHORS:
        raise InputError(f"unknown axial anchor {axial!r}", fix="choose " + ", ".join(AXIAL_ANCHORS))
    if twist not in TWIST_MODES:
        raise InputError(f"unknown twist mode {twist!r}", fix="choose " + ", ".join(TWIST_MODES))


def _fit_options(meshes, frames, fea_axis, fea_vent, axial, twist, viewpoint):
    """(axial_m, twist_period, anchor report) for fit_surface from the user's options."""
    anchor = {"axial": axial, "twist": twist}
    period = None
    if twist != "hold":
        g = gore_profile(meshes[0], fea_axis, fea_vent)
        anchor["gores"] = g
        if g["order"]:
            period = 2 * np.pi / g["order"]
    axial_m = None
    if axial == "vent":
        axial_m = 0.0
    elif axial == "skirt":
        sk = measured_skirt_shift(frames, fea_axis, fea_vent, fea_skirt_height(meshes[0], fea_axis, fea_vent),
                                  viewpoint)
        axial_m = sk["shift_m"]
        anchor["skirt"] = sk
    return axial_m, period, anchor


def icp_refine(points_w, mesh, T_init, *, covariances=None, diameter: float | None = None, fea_axis=None,
               fea_vent=None, hold="auto", axial: str = "fit", twist: str = "auto",
               iterations: int = FIT_ITERATIONS, viewpoint=(0.0, 0.0, 0.0), path=None):
    """(T, info): T (FEA -> world) refining T_init by the weighted robust surface fit of the
    measured points (covariances: (n, 3, 3) world, or None for equal weights) onto the FEA
    surface (module docstring). Raises InputError when the mesh is far from the points, too few
    of them are inliers, or the fit is not determined."""
    _check_options(axial, twist)
    pts = np.asarray(points_w, float).reshape(-1, 3)
    if len(pts) < 20:
        raise InputError(f"only {len(pts)} measured points to align the FEA mesh to (need 20)", path=path,
                         fix="choose frames with a reconstructed cloud")
    if fea_axis is None or fea_vent is None:
        a, p, _ = mesh_axis(mesh)
        fea_axis = a if fea_axis is None else fea_axis
        fea_vent = p if fea_vent is None else fea_vent
    if diameter is None:
        diameter = mesh_diameter(mesh, fea_axis, fea_vent)
    before = residuals(pts, mesh, T_init)
    check_near(before, diameter, "initial", path)
    frames = [FitFrame(points=pts, covariances=covariances, T_init=np.asarray(T_init, float))]
    axial_m, period, anchor = _fit_options([mesh], frames, fea_axis, fea_vent, axial, twist, viewpoint)
    fit = fit_surface(frames, [mesh], fea_axis=fea_axis, fea_vent=fea_vent, diameter=diameter, hold=hold,
                      axial_m=axial_m, twist=twist, twist_period=period, iterations=iterations, path=path)
    T = transform_for(fit, T_init)
    after = residuals(pts, mesh, T)
    check_near(after, diameter, "ICP", path)
    return T, {"before": before, "after": after, "fit": {**fit["info"], "anchor": anchor}}


def align_mesh(mesh, points_w, *, mode: str = "icp", vent_w=None, axis_w=None, fea_axis=None,
               fea_vent=None, T_init=None, covariances=None, hold="auto", axial: str = "fit",
               twist: str = "auto", path=None) -> Alignment:
    """Alignment of the FEA `mesh` to the measured world points. mode: "none" (T_init, default
    identity: the mesh is in the world frame as given), "axis" (vent and axis) or "icp" (axis,
    then the surface fit; without vent_w/axis_w it starts from T_init). covariances, hold,
    axial, twist: see icp_refine / fit_surface."""
    if mode not in ("none", "axis", "icp"):
        raise InputError(f"unknown alignment {mode!r}", fix="choose none, axis or icp")
    _check_options(axial, twist)
    pts = np.asarray(points_w, float).reshape(-1, 3)
    if len(pts) == 0:
        raise InputError("no measured points to compare the FEA mesh with", path=path,
                         fix="choose frames with a reconstructed cloud")
    out, T = initial_alignment(mesh, pts, mode, vent_w, axis_w, fea_axis, fea_vent, T_init, path)
    if mode == "icp":
        T2, icp = icp_refine(pts, mesh, T, covariances=covariances, diameter=out.fea_diameter_m,
                             fea_axis=out.fea_axis, fea_vent=out.fea_vent, hold=hold, axial=axial, twist=twist,
                             path=path)
        out.steps.append({"step": "icp", "transform": T2.tolist(), "residual": icp["after"],
                          "change": transform_change(T, T2, out.fea_vent), "fit": brief_report(icp["fit"])})
        out.fit = icp["fit"]
        T = T2
    out.transform = T
    return out


def initial_alignment(mesh, pts, mode, vent_w, axis_w, fea_axis, fea_vent, T_init, path):
    """(Alignment with the initial and axis steps, the transform after them)."""
    a, p, info = mesh_axis(mesh)
    a = a if fea_axis is None else np.asarray(fea_axis, float) / np.linalg.norm(fea_axis)
    p = p if fea_vent is None else np.asarray(fea_vent, float)
    diameter = mesh_diameter(mesh, a, p)
    T = np.eye(4) if T_init is None else np.asarray(T_init, float)
    out = Alignment(transform=T, mode=mode, fea_axis=a, fea_vent=p, fea_diameter_m=diameter)
    res = residuals(pts, mesh, T)
    out.steps.append({"step": "initial", "transform": T.tolist(), "residual": res})
    if mode == "none":
        check_near(res, diameter, "initial (--align none)", path)
        return out, T
    if mode == "axis" or vent_w is not None:
        if vent_w is None or axis_w is None:
            raise InputError("the axis alignment needs the measured vent position and canopy axis", path=path,
                             fix="track the vent (`bin/chutescope track TAKE --target vent`) or use --align none")
        T1 = axis_transform(mesh, vent_w, axis_w, axis=a, vent=p)
        # size check: the measured canopy's radius about the measured axis against the FEA's
        _, r_meas, _ = canopy_frame_coordinates(pts, vent_w, axis_w)
        r_fea = 0.5 * diameter
        r_m = float(np.percentile(r_meas, 99))
        if not (r_fea / SIZE_RATIO <= r_m <= r_fea * SIZE_RATIO):
            raise InputError(
                f"the measured canopy is {2 * r_m:.3g} m across, the FEA canopy {diameter:.3g} m: not the same "
                "canopy at this scale", path=path, fix="check --units (mm, m, in) of the mesh")
        res = residuals(pts, mesh, T1)
        out.steps.append({"step": "axis", "transform": T1.tolist(), "residual": res, "change": transform_change(T, T1, p),
                          "fea_axis_info": info})
        T = T1
        if mode == "axis":
            check_near(res, diameter, "axis", path)
    return out, T


def brief_report(info: dict) -> dict:
    """The fit's report without the per-frame list and the correlation matrix."""
    return {k: v for k, v in info.items() if k not in ("per_frame", "correlation")}


def align_window(meshes, frames, *, fea_axis=None, fea_vent=None, hold="auto", axial: str = "fit",
                 twist: str = "auto", ref_frame=None, viewpoint=(0.0, 0.0, 0.0), fit_scale: bool = False, path=None):
    """(transforms, info): one surface fit pooled over several frame sets. frames: FitFrame
    each with its own T_init (the axis step from its smoothed vent and axis) and mesh index into
    `meshes` (one mesh, or one per FEA step). The correction is shared (with the twist and axial
    drift rates when three or more frame sets are pooled): transforms[frame] is each frame's
    FEA -> world. Raises InputError when the meshes are far from the points or the fit is not
    determined."""
    _check_options(axial, twist)
    if fit_scale and axial == "skirt":
        # the anchor puts the unscaled FEA skirt on the rim; scaled about the vent it moves off it
        raise InputError("a fitted scale and the skirt anchor do not go together", path=path,
                         fix="use axial='fit' or 'vent' with --fit-scale, or hold the scale")
    meshes = list(meshes)
    frames = list(frames)
    if not frames:
        raise InputError("no frame sets to align the FEA mesh to", path=path,
                         fix="choose frames with a reconstructed cloud and a tracked vent")
    if fea_axis is None or fea_vent is None:
        a, p, _ = mesh_axis(meshes[0])
        fea_axis = a if fea_axis is None else fea_axis
        fea_vent = p if fea_vent is None else fea_vent
    diameter = mesh_diameter(meshes[0], fea_axis, fea_vent)
    n = sum(len(np.asarray(f.points).reshape(-1, 3)) for f in frames)
    if n < 20:
        raise InputError(f"only {n} measured points to align the FEA mesh to (need 20)", path=path,
                         fix="choose frames with a reconstructed cloud")
    near = [residuals(f.points, meshes[f.mesh], f.T_init) for f in frames]
    med = float(np.median([r["median_abs_m"] for r in near]))
    check_near({"median_abs_m": med}, diameter, "initial", path)
    axial_m, period, anchor = _fit_options(meshes, frames, fea_axis, fea_vent, axial, twist, viewpoint)
    fit = fit_surface(frames, meshes, fea_axis=fea_axis, fea_vent=fea_vent, diameter=diameter, hold=hold,
                      axial_m=axial_m, twist=twist, twist_period=period, ref_frame=ref_frame, fit_scale=fit_scale,
                      path=path)
    transforms = {f.frame: transform_for(fit, f.T_init, f.frame) for f in frames}
    return transforms, {**fit["info"], "anchor": anchor, "fea_diameter_m": diameter}
