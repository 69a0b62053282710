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

FAR_FRACTION = 0.20       # median |distance| / FEA diameter above this: the mesh is far from the cloud
SIZE_RATIO = 2.0          # measured / FEA radius outside [1/2, 2]: wrong units or wrong model

DOFS = ("tilt_x", "tilt_y", "twist", "lateral_x", "lateral_y", "axial", "offset", "twist_rate", "axial_rate",
        "log_scale")
DOF_UNITS = {"tilt_x": "rad", "tilt_y": "rad", "twist": "rad", "lateral_x": "m", "lateral_y": "m",
             "axial": "m", "offset": "m", "twist_rate": "rad/frame", "axial_rate": "m/frame", "log_scale": "1"}
AXIAL_ANCHORS = ("fit", "vent", "skirt")
TWIST_MODES = ("auto", "hold", "fit")
TUKEY_C = 4.685           # Tukey biweight constant (95 % efficiency for Gaussian residuals)
MAD_TO_SIGMA = 1.4826
SIGMA_FLOOR_M = 1e-3      # added in quadrature to each point's normal sigma: the FEA surface's own tolerance
SIGMA_FLOOR_PX_FRACTION = 0.5   # per-point matching noise: sqrt(reproj^2 + (this x median reproj)^2)
TANGENT_ABS_FRACTION = 0.005    # without covariances: a closest point more than this x diameter ...
TANGENT_REL = 1.0               # ... and this x |normal distance| off the normal is on the surface's edge
RAY_REACH_SIGMAS = 6.0          # a point's correspondence is searched this many sigma along its error axis
MIN_INLIER_FRACTION = 0.3       # of the points, with a non-zero Tukey weight at convergence
MIN_INLIERS_PER_DOF = 10
MAX_SIGMA_ANGLE_DEG = 1.0       # a fitted rotation with a larger sigma is not determined
MAX_SIGMA_LENGTH_FRACTION = 0.01    # a fitted translation / offset sigma above this x diameter: not determined
AUTO_SIGMA_ANGLE_DEG = 0.05     # hold="auto": tilt kept at the axis step unless fitted this well
AUTO_SIGMA_LENGTH_M = 0.01      # hold="auto": lateral shift kept at the axis step unless fitted this well
TWIST_GRID = 12                 # twist search starts over one gore angle
FIT_ITERATIONS = 60
GRID_ITERATIONS = 8
MIN_RATE_FRAMES = 3             # rates are fitted from this many pooled frame sets
START_SIGMA_FACTOR = 5.0        # the determination check at the start allows this x the limits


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


def _tri(mesh):
    v = np.asarray(mesh.vertices, float)
    t = np.asarray(mesh.triangles, np.int64)
    cross = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    return v, t, v[t].mean(axis=1), area, cross


def mesh_diameter(mesh, axis=None, vent=None) -> float:
    """Twice the largest distance of a vertex from the canopy axis."""
    if axis is None or vent is None:
        axis, vent, _ = mesh_axis(mesh)
    _, r, _ = canopy_frame_coordinates(np.asarray(mesh.vertices, float), vent, axis)
    return 2 * float(r.max())


def mesh_axis(mesh):
    """(axis, vent, info) of the FEA canopy in its own coordinates (module docstring)."""
    v, t, c, area, _ = _tri(mesh)
    if area.sum() <= 0:
        raise InputError("the FEA surface has no area", path=getattr(mesh, "source", None))
    w = area / area.sum()
    centroid = w @ c
    q = c - centroid
    cov = (q * w[:, None]).T @ q
    evals, evecs = np.linalg.eigh(cov)
    distinct = [abs(evals[i] - np.mean(np.delete(evals, i))) for i in range(3)]
    i = int(np.argmax(distinct))
    axis = evecs[:, i]
    others = np.delete(evals, i)
    symmetry = float(abs(others[0] - others[1]) / max(others.max(), 1e-300))
    h = q @ axis
    r = np.linalg.norm(q - np.outer(h, axis), axis=1)
    order = np.argsort(h)
    cum = np.cumsum(w[order])
    low, high = order[cum <= 0.2], order[cum >= 0.8]
    r_low = float(np.average(r[low], weights=w[low])) if len(low) else 0.0
    r_high = float(np.average(r[high], weights=w[high])) if len(high) else 0.0
    if r_low < r_high:       # the crown is the narrow end
        axis, h = -axis, -h
    hv = (v - centroid) @ axis
    vent = centroid + axis * float(hv.max())
    info = {"centroid_m": centroid.tolist(), "eigenvalues_m2": evals.tolist(),
            "axisymmetry": 1.0 - symmetry, "end_radii_m": sorted([r_low, r_high])}
    return axis, vent, info


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        p = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        p = p - a * (p @ a)
        p /= np.linalg.norm(p)
        return 2 * np.outer(p, p) - np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def rotation_angle_deg(R) -> float:
    R = np.asarray(R, float)[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _homogeneous(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def axis_transform(mesh, vent_w, axis_w, *, axis=None, vent=None) -> np.ndarray:
    """4x4 FEA -> world putting the FEA vent on `vent_w` and the FEA axis along `axis_w`."""
    vent_w = np.asarray(vent_w, float).reshape(-1)
    axis_w = np.asarray(axis_w, float).reshape(-1)
    if vent_w.shape != (3,) or axis_w.shape != (3,) or not np.all(np.isfinite(np.r_[vent_w, axis_w])) \
            or np.linalg.norm(axis_w) == 0:
        raise InputError("the measured vent and canopy axis must be finite 3-vectors",
                         fix="track the vent first (`bin/chutescope track TAKE --target vent`)")
    if axis is None or vent is None:
        a, p, _ = mesh_axis(mesh)
        axis = a if axis is None else axis
        vent = p if vent is None else vent
    R = rotation_between(axis, axis_w)
    return _homogeneous(R, vent_w - R @ np.asarray(vent, float))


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


def sample_surface(mesh, T, spacing: float, max_points: int = 400_000, seed: int = 0):
    """(points, normals): area-uniform samples of the transformed surface, about one per
    spacing^2, with their face normals."""
    v, t, _, area, cross = _tri(mesh)
    v = transform_points(T, v)
    R = np.asarray(T, float)[:3, :3]
    n_face = (cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)) @ R.T
    n = int(np.clip(area.sum() / spacing ** 2, 20_000, max_points))
    rng = np.random.default_rng(seed)
    f = rng.choice(len(t), size=n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    tri = v[t[f]]
    p = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + w[:, None] * (tri[:, 2] - tri[:, 0])
    # the corner vertices too, so that small meshes are covered exactly
    return np.concatenate([p, v]), np.concatenate([n_face[f], _vertex_normals(v, t, cross @ R.T)])


def _vertex_normals(v, t, cross):
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, t[:, k], cross)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)



# ---------------------------------------------------------------- point covariances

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


# ---------------------------------------------------------------- the FEA surface's own features

def canonical_frame(fea_axis, fea_vent) -> np.ndarray:
    """4x4 canonical -> FEA: origin at the FEA vent, z along the FEA axis (toward the crown),
    x the FEA file's x axis made normal to it (y when the axis is near x). The fitted
    corrections are expressed in it."""
    z = np.asarray(fea_axis, float).reshape(3)
    z = z / np.linalg.norm(z)
    x = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    return _homogeneous(np.stack([x, np.cross(z, x), z], axis=1), np.asarray(fea_vent, float).reshape(3))


_GORE_CACHE: dict = {}


def _gores(mesh, fea_axis, fea_vent) -> dict:
    """gore_period, remembered for the last few surfaces (a sliding-window run asks per frame)."""
    v = np.asarray(mesh.vertices, float)
    key = (v.shape, hash(v[:: max(1, len(v) // 256)].tobytes()), hash(np.asarray(mesh.triangles)[:64].tobytes()),
           np.asarray(fea_axis, float).round(12).tobytes(), np.asarray(fea_vent, float).round(9).tobytes())
    if key not in _GORE_CACHE:
        if len(_GORE_CACHE) > 32:
            _GORE_CACHE.clear()
        _GORE_CACHE[key] = gore_period(mesh, fea_axis, fea_vent)
    return dict(_GORE_CACHE[key])


def gore_period(mesh, fea_axis, fea_vent, max_order: int = 400) -> dict:
    """The rotational symmetry of the FEA surface about its axis: the order N whose azimuthal
    harmonic of the radius deviation (from the median radius at the same axial position, over
    random area samples: a regular vertex grid would alias high orders) is strongest. Returns
    {"order": N or None, "amplitude_m", "period_deg"}; order None when no harmonic reaches 1 mm
    and 5x the median one (an axisymmetric surface: its twist about the axis is not observable)."""
    H = canonical_frame(fea_axis, fea_vent)
    n_vertices = len(np.asarray(mesh.vertices))
    v, _ = sample_surface(mesh, np.linalg.inv(H), spacing=1e9, max_points=20_000, seed=1)
    v = v[:len(v) - n_vertices]
    r = np.hypot(v[:, 0], v[:, 1])
    th = np.arctan2(v[:, 1], v[:, 0])
    edges = np.quantile(v[:, 2], np.linspace(0, 1, 21))
    band = np.clip(np.searchsorted(edges, v[:, 2]) - 1, 0, 19)
    dev = np.zeros_like(r)
    for k in range(20):
        m = band == k
        if m.any():
            dev[m] = r[m] - np.median(r[m])
    orders = np.arange(1, max_order + 1)
    amp = np.empty(len(orders))
    for i0 in range(0, len(orders), 50):       # blocks: bounded memory
        ph = np.outer(th, orders[i0:i0 + 50])
        amp[i0:i0 + 50] = 2 * np.hypot(dev @ np.cos(ph), dev @ np.sin(ph)) / len(r)
    best = int(np.argmax(amp))
    a = float(amp[best])
    ok = a > 1e-3 and a > 5 * float(np.median(amp))
    order = int(orders[best]) if ok else None
    return {"order": order, "amplitude_m": a, "period_deg": 360.0 / order if order else None}


def _boundary_vertices(triangles) -> np.ndarray:
    t = np.asarray(triangles, np.int64)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return np.unique(uniq[count == 1])


def fea_skirt_height(mesh, fea_axis, fea_vent) -> float:
    """Axial coordinate (canonical frame: 0 at the vent, negative toward the skirt) of the FEA
    skirt: the mean of the boundary vertices at the skirt end (within 1 % of the diameter of
    the lowest boundary vertex)."""
    H = canonical_frame(fea_axis, fea_vent)
    v = transform_points(np.linalg.inv(H), np.asarray(mesh.vertices, float))
    b = _boundary_vertices(mesh.triangles)
    if len(b) == 0:
        raise InputError("the FEA surface has no open edge: no skirt to anchor to",
                         path=getattr(mesh, "source", None), fix="use axial='vent' or 'fit'")
    z = v[b, 2]
    d = 2 * float(np.hypot(v[:, 0], v[:, 1]).max())
    return float(z[z <= z.min() + 0.01 * d].mean())


# ---------------------------------------------------------------- the weighted surface fit

@dataclass
class FitFrame:
    """One frame set's measured points for the surface fit: world points, their (n, 3, 3)
    position covariances (world, m^2; None: equal weights and closest-point correspondences),
    the FEA -> world transform the fit starts from (the axis step), its frame set number (for
    the rates) and which of the meshes it is compared with."""

    points: np.ndarray
    covariances: np.ndarray | None
    T_init: np.ndarray
    frame: int | None = None
    mesh: int = 0


class _Prepared:
    """A frame's points, covariances and error axes in the canonical frame of its start."""

    def __init__(self, f: FitFrame, H, ref_frame):
        A = np.linalg.inv(np.asarray(f.T_init, float) @ H)       # world -> canonical
        self.A = A
        pts = np.asarray(f.points, float).reshape(-1, 3)
        self.q = transform_points(A, pts)
        ok = np.all(np.isfinite(self.q), axis=1)
        self.C = None
        if f.covariances is not None:
            C = np.asarray(f.covariances, float).reshape(-1, 3, 3)
            if len(C) != len(pts):
                raise InputError(f"{len(C)} covariances for {len(pts)} points", fix="give one 3x3 per point")
            R = A[:3, :3]
            ok &= np.all(np.isfinite(C.reshape(len(C), -1)), axis=1)
            C = np.where(ok[:, None, None], C, np.eye(3))
            self.C = np.einsum("ij,njk,lk->nil", R, C, R)
            w, v = np.linalg.eigh(self.C)
            self.ray = v[:, :, -1]                          # largest error axis
            self.reach = float(max(RAY_REACH_SIGMAS * np.sqrt(max(float(np.max(w[:, -1])), 0.0)), 1.0))
        self.ok = ok
        self.mesh = f.mesh
        self.frame = f.frame
        self.dt = 0.0 if (f.frame is None or ref_frame is None) else float(f.frame - ref_frame)


class _SurfaceRays:
    """Closest points and line crossings on one surface (canonical coordinates)."""

    def __init__(self, mesh, transform):
        import open3d as o3d

        self.q = SurfaceQuery(mesh, transform)
        self.face_normals = self.q.face_normals
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor((self.q.vertices - self.q.center).astype(np.float32)),
                                  o3d.core.Tensor(self.q.triangles.astype(np.uint32)))
        self._o3d = o3d

    def closest(self, points):
        return self.q.closest(points)

    def along(self, points, directions, max_m):
        """(t, face): the nearest crossing of the surface by the line through each point along
        its direction, either way (t signed along the direction); face -1 without one within
        max_m."""
        o3d = self._o3d
        p = np.asarray(points, float) - self.q.center
        best_t = np.full(len(p), np.inf)
        best_f = np.full(len(p), -1, np.int64)
        for sign in (1.0, -1.0):
            ans = self._scene.cast_rays(o3d.core.Tensor(np.hstack([p, sign * directions]).astype(np.float32)))
            th = ans["t_hit"].numpy().astype(float)
            fid = ans["primitive_ids"].numpy().astype(np.int64)
            better = np.isfinite(th) & (th <= max_m) & (th < np.abs(best_t))
            best_t[better] = sign * th[better]
            best_f[better] = fid[better]
        return np.where(best_f >= 0, best_t, np.nan), best_f


def _frame_motion(R, t, rates, dt):
    """The correction of a frame dt frame sets from the reference: twist and axial drift."""
    if dt == 0.0 or (rates[0] == 0.0 and rates[1] == 0.0):
        return R, t
    from ..geometry.rotation import rot_z
    return rot_z(rates[0] * dt) @ R, t + np.array([0.0, 0.0, rates[1] * dt])


def _evaluate(preps, queries, state, diameter, floor_m):
    """Per point (all frames concatenated): residual r = signed distance - offset, signed
    distance d, normal sigma, the lever R c and normal m of its correspondence on the moved
    surface, the on-surface flag, frame index and dt (module docstring)."""
    R0, t0, b, rates, log_s = state
    k = float(np.exp(log_s))                  # the FEA surface scaled by k about its vent
    out = {k_: [] for k_ in ("r", "d", "sigma", "Rc", "m", "on", "frame", "dt")}
    for i, p in enumerate(preps):
        R, t = _frame_motion(R0, t0, rates, p.dt)
        qs = (p.q - t) @ R / k                # into the unmoved canonical surface's coordinates
        sq = queries[p.mesh]
        if p.C is None:
            c, face = sq.closest(qs)
            n = sq.face_normals[face]
            e = qs - c
            d = np.einsum("ij,ij->i", e, n)
            tan = np.linalg.norm(e - d[:, None] * n, axis=1)
            on = p.ok & (tan <= np.maximum(TANGENT_ABS_FRACTION * diameter, TANGENT_REL * np.abs(d)))
            var = np.ones(len(qs))
            m = n @ R.T
        else:
            ray = p.ray @ R
            th, face = sq.along(qs, ray, p.reach)
            on = p.ok & (face >= 0)
            face = np.where(on, face, 0)
            c = qs + np.nan_to_num(th)[:, None] * ray
            n = sq.face_normals[face]
            d = np.einsum("ij,ij->i", qs - c, n)
            m = n @ R.T
            var = np.einsum("ni,nij,nj->n", m, p.C, m) + floor_m ** 2
        d = k * d                             # metres of the world, not of the unscaled surface
        out["r"].append(d - b)
        out["d"].append(d)
        out["sigma"].append(np.sqrt(np.maximum(var, 1e-300)))
        out["Rc"].append(k * (c @ R.T))
        out["m"].append(m)
        out["on"].append(on)
        out["frame"].append(np.full(len(qs), i))
        out["dt"].append(np.full(len(qs), p.dt))
    return {k: np.concatenate(v) for k, v in out.items()}


def _jacobian(ev, free):
    lever = -np.cross(ev["Rc"], ev["m"])
    J = np.concatenate([lever, -ev["m"], -np.ones((len(ev["r"]), 1)),
                        (ev["dt"] * lever[:, 2])[:, None], (-ev["dt"] * ev["m"][:, 2])[:, None],
                        -np.einsum("ij,ij->i", ev["Rc"], ev["m"])[:, None]], axis=1)
    return J[:, free] / ev["sigma"][:, None]


def _scale(z, on) -> float:
    return max(MAD_TO_SIGMA * float(np.median(np.abs(z[on]))), 1e-12) if on.any() else float("nan")


def _not_determined(free, path, why):
    return InputError(f"the FEA alignment is not determined by the measured points ({why}: "
                      + ", ".join(DOFS[i] for i in free) + ")", path=path,
                      fix="hold more degrees of freedom (the twist of an axisymmetric canopy; the axial "
                          "position: axial='vent'), or pool more frames")


def _solve(preps, queries, state, free, diameter, floor_m, iterations, path, scale=None):
    """IRLS Gauss-Newton from `state` = (R, t, offset, rates, log size factor) over the `free` DOFS. scale: a
    fixed robust scale (None: re-estimated each iteration). Returns (state, scale, history,
    converged)."""
    from ..geometry.rotation import rotation_from_rodrigues

    R, t, b, rates, log_s = state
    rates = np.array(rates, float)
    history, converged, s = [], False, scale
    for it in range(iterations):
        ev = _evaluate(preps, queries, (R, t, b, rates, log_s), diameter, floor_m)
        on = ev["on"]
        if on.sum() < len(free) + 3:
            break
        z = ev["r"] / ev["sigma"]
        if scale is None:
            s = _scale(z, on)
        w, _, _ = _tukey(z / s)
        w = np.where(on, w, 0.0)
        Jt = _jacobian(ev, free)
        try:
            delta = -np.linalg.solve((Jt * w[:, None]).T @ Jt, (Jt * w[:, None]).T @ z)
        except np.linalg.LinAlgError:
            raise _not_determined(free, path, "singular normal equations") from None
        if not np.all(np.isfinite(delta)):
            raise _not_determined(free, path, "singular normal equations")
        full = np.zeros(len(DOFS))
        full[free] = delta
        R = rotation_from_rodrigues(full[:3]) @ R
        t = t + full[3:6]
        b = b + full[6]
        rates = rates + full[7:9]
        log_s = log_s + full[9]
        step = float(max(np.linalg.norm(full[:3]) * 0.5 * diameter, np.linalg.norm(full[3:6]), abs(full[6]),
                         abs(full[9]) * 0.5 * diameter))
        history.append({"iteration": it, "scale": float(s), "inliers": int((w > 0).sum()), "step_m": step})
        if step < 1e-5 * max(diameter, 1.0) and it > 0:
            converged = True
            break
    return (R, t, b, rates, log_s), s, history, converged


def _tukey(u, c=TUKEY_C):
    a = np.abs(u) / c
    inside = a < 1
    w = np.where(inside, (1 - a ** 2) ** 2, 0.0)
    return w, u * w, np.where(inside, (1 - a ** 2) * (1 - 5 * a ** 2), 0.0)


def _rho(ev, s) -> np.ndarray:
    """Tukey loss per point (1 beyond c); NaN for points without a correspondence."""
    a = np.minimum(np.abs(ev["r"] / ev["sigma"] / s) / TUKEY_C, 1.0)
    return np.where(ev["on"], 1 - (1 - a ** 2) ** 3, np.nan)


def _twist_search(preps, queries, state, free, twist_period, diameter, floor_m, path):
    """The best start of the twist over one period: TWIST_GRID starts, each fitted with the
    twist held (and tilt, lateral shift and rates held), compared by their mean Tukey loss at a
    common scale over the points that have a correspondence in every start (the surface's
    extent changes with the twist; a point lost by one start must not count for it)."""
    from ..geometry.rotation import rot_z

    R0, t0, b0, rates0, log_s0 = state
    keep = [i for i in free if DOFS[i] in ("axial", "offset")]
    trials = []
    for a in np.arange(TWIST_GRID) * (twist_period / TWIST_GRID):
        st = (rot_z(a) @ R0, t0.copy(), b0, np.array(rates0, float), log_s0)
        if keep:
            st, s, _, _ = _solve(preps, queries, st, keep, diameter, floor_m, GRID_ITERATIONS, path)
        else:
            s = None
        trials.append((a, st, _evaluate(preps, queries, st, diameter, floor_m), s))
    scales = [s if s is not None else _scale(ev["r"] / ev["sigma"], ev["on"]) for _, _, ev, s in trials]
    s_ref = float(np.median(scales))
    losses = np.array([_rho(ev, s_ref) for _, _, ev, _ in trials])
    common = np.all(np.isfinite(losses), axis=0)
    if not common.any():
        common = np.ones(losses.shape[1], bool)
    costs = np.nanmean(np.where(common[None], losses, np.nan), axis=1)
    best = int(np.nanargmin(costs))
    return trials[best][1], {"period_deg": float(np.degrees(twist_period)),
                             "start_deg": float(np.degrees(trials[best][0])),
                             "costs": [float(c) for c in costs], "n_common": int(common.sum())}


def _covariance(ev, free, s):
    on = ev["on"]
    z = ev["r"] / ev["sigma"]
    w, psi, dpsi = (np.where(on, a, 0.0) for a in _tukey(z / s))
    Jt = _jacobian(ev, free)
    n_in = int((w > 0).sum())
    p = len(free)
    cov = None
    try:
        Hi = np.linalg.inv((Jt * dpsi[:, None]).T @ Jt)
        cov = s ** 2 * Hi @ ((Jt * (psi ** 2)[:, None]).T @ Jt) @ Hi * n_in / max(n_in - p, 1)
        if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
            cov = None
    except np.linalg.LinAlgError:
        cov = None
    if cov is None:           # the information matrix of the final weights
        try:
            cov = s ** 2 * np.linalg.inv((Jt * w[:, None]).T @ Jt)
        except np.linalg.LinAlgError:
            cov = np.full((p, p), np.inf)
    return cov, w


def _values(state) -> np.ndarray:
    from ..geometry.rotation import rodrigues_from_rotation

    R, t, b, rates, log_s = state
    return np.r_[np.asarray(rodrigues_from_rotation(R), float).reshape(3), t, b, rates, log_s]


def fit_surface(frames, meshes, *, fea_axis, fea_vent, diameter: float, hold="auto", axial_m: float | None = None,
                twist: str = "auto", twist_period: float | None = None, ref_frame=None,
                iterations: int = FIT_ITERATIONS, floor_m: float = SIGMA_FLOOR_M, fit_scale: bool = False,
                path=None) -> dict:
    """Weighted robust surface fit (module docstring) of one correction shared by `frames`
    (FitFrame, each from its own T_init) onto `meshes` (each frame's FitFrame.mesh indexes it).

    hold: "auto" (module docstring) or the names of the DOFS to keep at their start (0). axial_m:
    None to fit the axial shift, else the vent's shift along the axis to hold it at (an anchor:
    0 = the axis step's smoothed vent). twist: "auto" (fitted when twist_period is given, else
    held), "hold" or "fit". twist_period (radians, the gore angle of gore_period): the twist
    is first searched over one period when it is fitted. ref_frame: the frame
    set the rates are counted from (default: the middle of the frames'). Returns {"R", "t",
    "offset", "rates", "size_factor", "H", "cov", "info"}: the correction y = k R c + t of canonical
    surface points (k = size_factor, 1 unless fit_scale)
    c for the reference frame set (transform_for(fit, T_init, frame) for any frame), and the
    report: fitted DOFs with value and sigma, held DOFs, correlation, robust scale, inliers, and
    per frame set the weighted robust mean signed distance with its sigma. Raises InputError when
    the fit is not determined or too few points are inliers."""
    frames = list(frames)
    if not frames:
        raise InputError("no frame sets to fit the FEA surface to", fix="choose frames with a reconstructed cloud")
    H = canonical_frame(fea_axis, fea_vent)
    Hinv = np.linalg.inv(H)
    numbered = [f.frame for f in frames if f.frame is not None]
    if ref_frame is None and numbered:
        ref_frame = int(np.round(np.median(numbered)))
    distinct = len(set(numbered))
    if twist not in TWIST_MODES:
        raise InputError(f"unknown twist mode {twist!r}", fix="choose " + ", ".join(TWIST_MODES))
    if isinstance(hold, str):
        if hold != "auto":
            raise InputError(f"unknown hold {hold!r}", fix="give 'auto' or a list of " + ", ".join(DOFS))
        auto = True
        base = {"tilt_x", "tilt_y", "lateral_x", "lateral_y", "twist_rate"}
    else:
        auto = False
        base = set(hold)
        unknown = sorted(base - set(DOFS))
        if unknown:
            raise InputError(f"unknown degree(s) of freedom {unknown}", fix="hold some of " + ", ".join(DOFS))
    if twist == "hold" or (twist == "auto" and not twist_period):
        base.add("twist")
    elif twist == "fit":
        base.discard("twist")
    if axial_m is not None:
        base.add("axial")
    if not fit_scale:          # the FEA model's size is its own unless the user asks
        base.add("log_scale")
    if distinct < MIN_RATE_FRAMES:
        base |= {"twist_rate", "axial_rate"}
    if "twist" in base:
        base.add("twist_rate")
    if "axial" in base:
        base.add("axial_rate")
    queries = [_SurfaceRays(m, Hinv) for m in meshes]
    preps = [_Prepared(f, H, ref_frame) for f in frames]
    n_all = int(sum(len(p.q) for p in preps))
    start = (np.eye(3), np.array([0.0, 0.0, axial_m if axial_m is not None else 0.0]), 0.0, np.zeros(2), 0.0)
    free_of = lambda held: [i for i, name in enumerate(DOFS) if name not in held]
    free = free_of(base)
    if not free:
        raise InputError("every degree of freedom is held: nothing to fit", fix="hold fewer of " + ", ".join(DOFS))
    search = None
    if "twist" not in base and twist_period:
        start, search = _twist_search(preps, queries, start, free, twist_period, diameter, floor_m, path)
    auto_held = {}
    if auto:
        # which of tilt and lateral shift the points fix better than the axis step: fit all, read sigma
        trial = free_of(base - {"tilt_x", "tilt_y", "lateral_x", "lateral_y"})
        try:
            st, s, _, _ = _solve(preps, queries, start, trial, diameter, floor_m, iterations, path)
            cov, _ = _covariance(_evaluate(preps, queries, st, diameter, floor_m), trial, s)
            sig = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.full(len(trial), np.inf)
        except InputError:
            sig = np.full(len(trial), np.inf)
        keep = set()
        for j, i in enumerate(trial):
            name = DOFS[i]
            if name in ("tilt_x", "tilt_y", "lateral_x", "lateral_y"):
                limit = np.radians(AUTO_SIGMA_ANGLE_DEG) if name.startswith("tilt") else AUTO_SIGMA_LENGTH_M
                if sig[j] <= limit:
                    keep.add(name)
                else:
                    auto_held[name] = float(sig[j])
        # tilt and lateral shift go together (a tilt about the vent moves the skirt sideways)
        if {"tilt_x", "tilt_y"} & set(auto_held):
            keep -= {"tilt_x", "tilt_y"}
        if {"lateral_x", "lateral_y"} & set(auto_held):
            keep -= {"lateral_x", "lateral_y"}
        free = free_of(base - keep)
    # an undetermined DOF makes Gauss-Newton wander off: read the sigmas at the start first
    # (with START_SIGMA_FACTOR x the limits: the start may still be far from the fit)
    ev0 = _evaluate(preps, queries, start, diameter, floor_m)
    cov0, _ = _covariance(ev0, free, _scale(ev0["r"] / ev0["sigma"], ev0["on"]))
    sig0 = np.sqrt(np.clip(np.diag(cov0), 0, None)) if np.all(np.isfinite(cov0)) else np.full(len(free), np.inf)
    _check_sigmas({DOFS[i]: {"sigma": float(sig0[j]), "unit": DOF_UNITS[DOFS[i]]} for j, i in enumerate(free)},
                  diameter, path, " at the start", factor=START_SIGMA_FACTOR)
    state, s, history, converged = _solve(preps, queries, start, free, diameter, floor_m, iterations, path)
    ev = _evaluate(preps, queries, state, diameter, floor_m)
    s = _scale(ev["r"] / ev["sigma"], ev["on"])
    cov, w = _covariance(ev, free, s)
    values = _values(state)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.full(len(free), np.inf)
    fitted = {DOFS[i]: {"value": float(values[i]), "sigma": float(sig[j]), "unit": DOF_UNITS[DOFS[i]]}
              for j, i in enumerate(free)}
    held = {DOFS[i]: {"value": float(values[i]), "unit": DOF_UNITS[DOFS[i]]}
            for i in range(len(DOFS)) if i not in free}
    for name, sg in auto_held.items():
        held[name]["auto_sigma"] = sg
    sd = np.sqrt(np.outer(sig, sig))
    corr = (cov / np.where(sd > 0, sd, 1.0)).tolist() if np.all(np.isfinite(cov)) else None
    on = ev["on"]
    per_frame = [_residual_summary(ev, w, s, ev["frame"] == i, pr.frame) for i, pr in enumerate(preps)]
    info = {"dofs_fitted": [DOFS[i] for i in free], "dofs_held": list(held), "fitted": fitted, "held": held,
            "hold": "auto" if auto else sorted(base), "correlation": corr, "scale": s, "converged": converged,
            "iterations": len(history), "ref_frame": ref_frame, "frames": numbered,
            "n_points": n_all, "n_on_surface": int(on.sum()), "n_inliers": int((w > 0).sum()),
            "inlier_fraction": int((w > 0).sum()) / max(n_all, 1), "weighted": any(pr.C is not None for pr in preps),
            "twist_search": search, "window": _residual_summary(ev, w, s, np.ones(len(w), bool), None),
            "per_frame": per_frame}
    _check_determined(info, diameter, len(free), path)
    R, t, b, rates, log_s = state
    return {"R": R, "t": t, "offset": b, "rates": rates, "size_factor": float(np.exp(log_s)), "H": H, "cov": cov,
            "info": info}


def transform_for(fit: dict, T_init, frame=None) -> np.ndarray:
    """FEA -> world of a frame set from a fit_surface result and that frame's T_init."""
    dt = 0.0 if (frame is None or fit["info"]["ref_frame"] is None) else float(frame - fit["info"]["ref_frame"])
    R, t = _frame_motion(fit["R"], fit["t"], fit["rates"], dt)
    H = fit["H"]
    return np.asarray(T_init, float) @ H @ _homogeneous(fit.get("size_factor", 1.0) * R, t) @ np.linalg.inv(H)


def _residual_summary(ev, w, s, k, frame) -> dict:
    d, r, sigma, on = ev["d"][k], ev["r"][k], ev["sigma"][k], ev["on"][k]
    wk = w[k]
    inl = wk > 0
    out = {"n_points": int(len(d)), "n_on_surface": int(on.sum()), "n_inliers": int(inl.sum())}
    if frame is not None:
        out = {"frame": int(frame), **out}
    if inl.any():
        ww = wk[inl] / sigma[inl] ** 2
        out.update({"weighted_mean_signed_m": float(np.sum(ww * d[inl]) / ww.sum()),
                    "weighted_mean_sigma_m": float(s * np.sqrt(np.sum(ww * wk[inl])) / ww.sum()),
                    "inlier_rms_m": float(np.sqrt(np.mean(r[inl] ** 2))),
                    "inlier_median_abs_m": float(np.median(np.abs(r[inl]))),
                    "normalised_rms": float(np.sqrt(np.mean((r[inl] / sigma[inl]) ** 2)))})
    return out


def _check_determined(info, diameter, p, path) -> None:
    _check_sigmas(info["fitted"], diameter, path)
    n_in, n_all = info["n_inliers"], info["n_points"]
    need = max(20, MIN_INLIERS_PER_DOF * p)
    if n_in < need or n_in < MIN_INLIER_FRACTION * n_all:
        raise InputError(
            f"the FEA surface fit kept only {n_in} of {n_all} measured points as inliers (need {need} and "
            f"{100 * MIN_INLIER_FRACTION:.0f} %): the mesh is far from the cloud or a different shape", path=path,
            fix="check --units and the mesh, pool more frames, or compare with --align axis")


def _check_sigmas(fitted: dict, diameter, path, when: str = "", factor: float = 1.0) -> None:
    bad = []
    for name, f in fitted.items():
        if name.endswith("_rate"):
            continue
        limit = factor * (np.radians(MAX_SIGMA_ANGLE_DEG) if f["unit"] == "rad"
                          else MAX_SIGMA_LENGTH_FRACTION * (diameter if f["unit"] == "m" else 1.0))
        if not (f["sigma"] <= limit):
            shown = {"rad": f"{np.degrees(f['sigma']):.3g} deg", "m": f"{f['sigma']:.3g} m"}.get(
                f["unit"], f"{100 * f['sigma']:.3g} %")
            bad.append(f"{name} (sigma {shown}{when})")
    if bad:
        raise InputError(
            "the FEA alignment is not determined by the measured points: " + ", ".join(bad) +
            f" exceed{'s' if len(bad) == 1 else ''} the limits ({factor * MAX_SIGMA_ANGLE_DEG:g} deg, "
            f"{100 * factor * MAX_SIGMA_LENGTH_FRACTION:g} % of the {diameter:.3g} m diameter, "
            f"{100 * factor * MAX_SIGMA_LENGTH_FRACTION:g} % of the size)", path=path,
            fix="hold those degrees of freedom (the axial position: axial='vent'), pool more frames, "
                "or use --align axis")


# ---------------------------------------------------------------- steps and the public entry points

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
        g = _gores(meshes[0], fea_axis, fea_vent)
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
