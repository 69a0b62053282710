"""The canopy's side profile as a probability density of z per r (paper 001, Sec. VI.C,
Figs. 19-20), and its comparison with a reference (e.g. FEA-derived) profile.

    profile_samples(xyz, R, origin)              -> (r, z)
    profile_pdf(r, z, r_edges, z_edges)          -> ProfilePDF
    read_reference_profile(csv_path)             -> (r, z)
    compare_profile(pdf, ref_r, ref_z)           -> dict

r is the distance from the frame's z axis and z the coordinate along it. The paper takes
r = sqrt((X - x_c)^2 + (Y - y_c)^2) about the vent centre in the camera coordinate system:
pass R = Rig.rig_frame()[0] and origin = the vent centre for that. With the canopy frame
(skirt_contour.canopy_frame) the axis is the canopy's own, so a tilted canopy is not smeared.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .skirt_contour import canopy_coordinates


def profile_samples(xyz, R, origin) -> tuple[np.ndarray, np.ndarray]:
    """(r, z) of world points in the frame (R, origin): r = distance from its z axis,
    z = coordinate along it (module docstring for the choice of frame)."""
    local = canopy_coordinates(xyz, R, origin)
    return np.hypot(local[:, 0], local[:, 1]), local[:, 2].copy()


@dataclass
class ProfilePDF:
    """Histogram of z per r bin, normalized per r bin: probability[i] is P(z bin | r bin i)
    and sums to 1 over the z bins of every r bin holding samples (all zeros where none)."""

    r_edges: np.ndarray
    z_edges: np.ndarray
    probability: np.ndarray   # (n_r, n_z)
    counts: np.ndarray        # (n_r,) samples per r bin inside the z range
    mode_z: np.ndarray        # (n_r,) centre of the most probable z bin, NaN without samples
    median_z: np.ndarray      # (n_r,) median z of the bin's samples, NaN without samples

    @property
    def r_centres(self) -> np.ndarray:
        return 0.5 * (self.r_edges[1:] + self.r_edges[:-1])

    @property
    def z_centres(self) -> np.ndarray:
        return 0.5 * (self.z_edges[1:] + self.z_edges[:-1])


def _check_edges(name: str, edges) -> np.ndarray:
    e = np.asarray(edges, dtype=float)
    if e.ndim != 1 or e.size < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
        raise InputError(f"{name} must be at least 2 finite, strictly increasing bin edges, got {e.tolist()}",
                         fix=f"give e.g. {name}=numpy.arange(0, 7.5, 0.25)")
    return e


def profile_pdf(r, z, r_edges, z_edges) -> ProfilePDF:
    """The per-r-bin normalized histogram of z (ProfilePDF) of samples (r, z); samples outside
    the edges or not finite are left out."""
    r = np.asarray(r, dtype=float).ravel()
    z = np.asarray(z, dtype=float).ravel()
    if r.shape != z.shape:
        raise InputError(f"r and z must have the same length, got {r.size} and {z.size}",
                         fix="pass the two arrays profile_samples returns")
    r_edges, z_edges = _check_edges("r_edges", r_edges), _check_edges("z_edges", z_edges)
    inside = (np.isfinite(r) & np.isfinite(z) & (r >= r_edges[0]) & (r <= r_edges[-1])
              & (z >= z_edges[0]) & (z <= z_edges[-1]))
    r, z = r[inside], z[inside]
    hist = np.histogram2d(r, z, bins=(r_edges, z_edges))[0]
    counts = hist.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        probability = np.where(counts[:, None] > 0, hist / counts[:, None], 0.0)
    has = counts > 0
    z_centres = 0.5 * (z_edges[1:] + z_edges[:-1])
    mode_z = np.where(has, z_centres[np.argmax(hist, axis=1)], np.nan)
    # median per r bin: sort by (bin, z), then the middle element(s) of each bin's run
    n_r = len(r_edges) - 1
    r_bin = np.clip(np.searchsorted(r_edges, r, side="right") - 1, 0, n_r - 1)
    z_sorted = z[np.lexsort((z, r_bin))]
    n = np.bincount(r_bin, minlength=n_r)
    start = np.cumsum(n) - n
    median_z = np.full(n_r, np.nan)
    median_z[has] = 0.5 * (z_sorted[start[has] + (n[has] - 1) // 2] + z_sorted[start[has] + n[has] // 2])
    return ProfilePDF(r_edges=r_edges, z_edges=z_edges, probability=probability, counts=counts.astype(np.int64),
                      mode_z=mode_z, median_z=median_z)


def read_reference_profile(csv_path) -> tuple[np.ndarray, np.ndarray]:
    """(r, z) of a reference profile from a CSV with the header `r,z` (metres), r >= 0 and
    strictly increasing, at least two rows; blank lines are skipped."""
    path = Path(csv_path)
    fix = "write a header line r,z then one r,z pair per line, metres, r >= 0 and strictly increasing"
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = [(i, row) for i, row in enumerate(csv.reader(fh), start=1) if any(c.strip() for c in row)]
    except OSError as e:
        raise InputError(f"cannot read the reference profile: {e.strerror or e}", path=path, fix=fix) from e
    except UnicodeDecodeError as e:
        raise InputError("the reference profile is not a text file", path=path, fix=fix) from e
    if not rows or [c.strip().lower() for c in rows[0][1]] != ["r", "z"]:
        got = ",".join(rows[0][1]) if rows else "an empty file"
        raise InputError(f"line {rows[0][0] if rows else 1}: expected the header r,z, got {got!r}", path=path, fix=fix)
    values = []
    for line, row in rows[1:]:
        if len(row) != 2:
            raise InputError(f"line {line}: expected 2 values r,z, got {len(row)}: {','.join(row)!r}",
                             path=path, fix=fix)
        try:
            r, z = float(row[0]), float(row[1])
        except ValueError:
            raise InputError(f"line {line}: {','.join(row)!r} is not two numbers", path=path, fix=fix) from None
        if not (math.isfinite(r) and math.isfinite(z)):
            raise InputError(f"line {line}: r,z must be finite, got {r},{z}", path=path, fix=fix)
        if r < 0:
            raise InputError(f"line {line}: r = {r} is negative", path=path, fix=fix)
        if values and r <= values[-1][1]:
            raise InputError(f"line {line}: r = {r} does not increase (previous r = {values[-1][1]} on line "
                             f"{values[-1][0]})", path=path, fix=fix)
        values.append((line, r, z))
    if len(values) < 2:
        raise InputError(f"the reference profile has {len(values)} data rows, at least 2 are needed",
                         path=path, fix=fix)
    data = np.array([(r, z) for _, r, z in values])
    return data[:, 0], data[:, 1]


def compare_profile(pdf: ProfilePDF, ref_r, ref_z, *, location: str = "median") -> dict:
    """Per r bin, the measured z (`location`: the bin's median, or its mode, the most probable
    z bin: the ridge of the PDF, which points on suspension lines below the canopy do not pull
    down as they pull the median) minus the reference z (linearly interpolated; bins outside
    the reference's r range or without samples are not compared), and over the compared bins
    the RMS and mean of that difference and its standard deviation about the mean (the shape
    difference left after a vertical alignment, as the paper's qualitative one).

    Returns {"r_m", "measured_z_m", "reference_z_m", "difference_m", "compared"} (per bin arrays)
    and {"rms_m", "mean_m", "shape_rms_m", "n_bins"}."""
    if location not in ("median", "mode"):
        raise InputError(f"location {location!r}: give median or mode")
    ref_r = np.asarray(ref_r, dtype=float).ravel()
    ref_z = np.asarray(ref_z, dtype=float).ravel()
    if ref_r.shape != ref_z.shape or ref_r.size < 2 or np.any(np.diff(ref_r) <= 0):
        raise InputError("the reference profile needs matching r and z arrays of at least 2 points with r "
                         "strictly increasing", fix="read it with read_reference_profile")
    r = pdf.r_centres
    within = (r >= ref_r[0]) & (r <= ref_r[-1])
    reference = np.where(within, np.interp(r, ref_r, ref_z), np.nan)
    measured = pdf.median_z if location == "median" else pdf.mode_z
    difference = measured - reference
    compared = np.isfinite(difference)
    if not compared.any():
        raise InputError(f"no r bin holds both samples and the reference: the reference covers r = {ref_r[0]:g} to "
                         f"{ref_r[-1]:g} m, the bins with samples r = "
                         + (f"{r[pdf.counts > 0].min():g} to {r[pdf.counts > 0].max():g} m" if (pdf.counts > 0).any()
                            else "none"),
                         fix="use r and z edges that cover both the samples and the reference")
    d = difference[compared]
    return {"r_m": r, "measured_z_m": measured, "reference_z_m": reference, "difference_m": difference,
            "compared": compared, "rms_m": float(np.sqrt(np.mean(d ** 2))), "mean_m": float(d.mean()),
            "shape_rms_m": float(d.std()), "n_bins": int(compared.sum())}


def reference_profile_from_mesh(path, *, units: str = "m", step_m: float = 0.1,
                                n_azimuth: int = 36) -> tuple[np.ndarray, np.ndarray]:
    """(r, z) of an axisymmetric FEA canopy's meridian from its mesh (any format
    core.meshes.fea_mesh reads), in the frame the measured profile uses: z along the canopy axis
    toward the vent, 0 at the vent. The mesh is taken about its own z axis through the
    centroid of its vertices in x, y (the way axisymmetric FEA output is laid out), crown
    (vent) at the top. At each r (every step_m) rays are cast down the axis at n_azimuth
    azimuths and the first surface they meet is taken, on the triangles themselves, so a
    coarse mesh gives the disk between its rings rather than the band hanging below its
    edge; z is the median over the azimuths that meet the surface (at least half)."""
    import open3d as o3d

    from ..meshes.fea_mesh import read_fea_mesh

    mesh = read_fea_mesh(path, units=units)
    v = mesh.vertices
    centre = v[:, :2].mean(axis=0)
    r_max = float(np.hypot(*(v[:, :2] - centre).T).max())
    top = float(v[:, 2].max())
    scene = o3d.t.geometry.RaycastingScene()
    # about the mesh's own centre: open3d works in float32
    scene.add_triangles(o3d.core.Tensor((v - [*centre, top]).astype(np.float32)),
                        o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    r = np.arange(0.5 * step_m, r_max, step_m)
    phi = np.arange(n_azimuth) * (2 * np.pi / n_azimuth)
    rr, pp = np.meshgrid(r, phi, indexing="ij")
    rays = np.zeros((rr.size, 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2] = (rr * np.cos(pp)).ravel(), (rr * np.sin(pp)).ravel(), 1.0
    rays[:, 5] = -1.0
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(rr.shape).astype(float)
    z = 1.0 - t                                   # below the vent (the top vertex), metres
    hits = np.isfinite(z)
    keep = hits.sum(axis=1) >= n_azimuth / 2
    if keep.sum() < 2:
        raise InputError(f"casting down the mesh's z axis meets its surface at {int(keep.sum())} radius(es)",
                         path=Path(path), fix="give an axisymmetric canopy mesh with its axis along z, or a CSV r,z")
    z_med = np.array([np.median(row[ok]) for row, ok in zip(z[keep], hits[keep])])
    return r[keep], z_med
