"""FEA canopy results as a triangle surface in metres.

    read_fea_mesh(path, *, units="m", extent_limits=(0.05, 500.0)) -> SurfaceMesh
    read_profile_csv(path, *, units="m", n_azimuth=72) -> SurfaceMesh
    revolve_profile(r, z, n_azimuth=72) -> (vertices, triangles)
    read_fea_series(path) -> list[(time_or_step, Path)]       (nothing is read yet)
    iter_fea_series(path, *, units="m") -> iterator of (time_or_step, SurfaceMesh)
    surface_from_cells(points, blocks) -> (vertices, triangles, notes)

Formats, by suffix: .inp (Abaqus), .bdf/.nas (Nastran), .vtk, .vtu, .msh (Gmsh), .obj, .stl, .ply
through meshio; .k/.key/.dyn through core/meshes/lsdyna_deck.py; .csv as an axisymmetric profile
(columns r, z) revolved about the z axis.

Surface reduction:
 * triangle, quad, polygon cells are kept (quads split (0,1,2)+(0,2,3), polygons fanned from
   their first node; quadratic variants use their corner nodes); a quad with a repeated node
   becomes a triangle;
 * solid cells (tetra, hexahedron, wedge, pyramid, their quadratic variants by corner nodes,
   LS-DYNA degenerate hexahedra) are reduced to their boundary: the faces used by exactly one
   cell, each turned to face away from its cell's centroid (outward for convex cells). Faces
   shared by more than two cells are dropped and counted in info["nonmanifold_faces"];
 * shells and solids in one file: both kept (info["notes"] says so);
 * vertex and line cells (and LS-DYNA beams, discrete, mass elements) are skipped with a note;
   any other cell type is refused with InputError naming it and the file — skipping it could
   leave a hole and give a wrong surface.
Unused nodes are dropped; exact duplicate nodes are merged for STL only (it stores each triangle's
corners separately); degenerate triangles (a repeated node) are dropped and counted.

Units: "m", "mm", "in" (scale 1, 1e-3, 0.0254), applied on import; anything else is refused.
There is no unit in these files, so a plausibility check catches the usual mistake (a mm model
read as metres, or the reverse): the bounding-box diagonal, in metres, must lie within
extent_limits (default 5 cm .. 500 m), else InputError suggesting the unit that fits; pass
extent_limits=None to skip it. A series whose steps differ in size by about 25.4 or 1000 is
refused by iter_fea_series (mixed units).
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..natural_sort import natural_key

UNITS = {"m": 1.0, "mm": 1e-3, "in": 0.0254}
MESHIO_SUFFIXES = {".inp": "abaqus", ".bdf": "nastran", ".nas": "nastran", ".vtk": "vtk",
                   ".vtu": "vtu", ".msh": "gmsh", ".obj": "obj", ".stl": "stl", ".ply": "ply"}
LSDYNA_SUFFIXES = (".k", ".key", ".dyn")
SUFFIXES = tuple(MESHIO_SUFFIXES) + LSDYNA_SUFFIXES + (".csv",)

_SURFACE = {"triangle": 3, "triangle6": 3, "triangle7": 3, "quad": 4, "quad8": 4, "quad9": 4}
_SOLID = {"tetra": "tetra", "tetra10": "tetra", "hexahedron": "hexahedron",
          "hexahedron20": "hexahedron", "hexahedron27": "hexahedron", "wedge": "wedge",
          "wedge15": "wedge", "wedge18": "wedge", "pyramid": "pyramid", "pyramid13": "pyramid",
          "pyramid14": "pyramid", "lsdyna_hex": "lsdyna_hex"}
_CORNERS = {"tetra": 4, "hexahedron": 8, "wedge": 6, "pyramid": 5, "lsdyna_hex": 8}
_LOWER_DIM = ("vertex", "line")
# faces as local node indices (orientation is fixed afterwards from the cell centroid)
_FACES = {
    "tetra": ([(0, 1, 2), (0, 1, 3), (1, 2, 3), (0, 2, 3)], []),
    "hexahedron": ([], [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]),
    "wedge": ([(0, 1, 2), (3, 4, 5)], [(0, 1, 4, 3), (1, 2, 5, 4), (2, 0, 3, 5)]),
    "pyramid": ([(0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)], [(0, 1, 2, 3)]),
}
_FACES["lsdyna_hex"] = _FACES["hexahedron"]


@dataclass
class SurfaceMesh:
    vertices: np.ndarray          # (n, 3) float64, metres
    triangles: np.ndarray         # (m, 3) int64
    source: Path | None = None
    units: str = "m"              # the unit the file was read in (vertices are always metres)
    info: dict = field(default_factory=dict)

    def _face_cross(self) -> np.ndarray:
        v, t = self.vertices, self.triangles
        return np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])

    def triangle_areas(self) -> np.ndarray:
        return 0.5 * np.linalg.norm(self._face_cross(), axis=1)

    def area(self) -> float:
        return float(self.triangle_areas().sum())

    def face_normals(self) -> np.ndarray:
        c = self._face_cross()
        return c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-300)

    def vertex_normals(self) -> np.ndarray:
        """Area-weighted mean of the adjacent face normals, unit length."""
        c = self._face_cross()
        n = np.zeros_like(self.vertices)
        for k in range(3):
            np.add.at(n, self.triangles[:, k], c)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def unit_scale(units: str, path=None) -> float:
    if not isinstance(units, str) or units not in UNITS:
        raise InputError(f"unknown length unit {units!r}", path=path, fix=f"choose one of {', '.join(UNITS)}")
    return UNITS[units]


# ---------------------------------------------------------------- surface reduction

def _collapse_quads(q: np.ndarray):
    """Quads (k, 4) -> (kept quads, triangles from quads with one repeated neighbour pair)."""
    same = q == np.roll(q, -1, axis=1)
    n_same = same.sum(1)
    distinct4 = n_same == 0
    # a non-adjacent repeat (a, b, a, c) has no area worth keeping either
    distinct4 &= (q[:, 0] != q[:, 2]) & (q[:, 1] != q[:, 3])
    one = np.flatnonzero(n_same == 1)
    tris = np.zeros((len(one), 3), q.dtype)
    if len(one):
        keep = ~same[one]
        tris = q[one][keep].reshape(-1, 3)
        ok = (tris[:, 0] != tris[:, 2])
        tris = tris[ok]
    return q[distinct4], tris


def _row_keys(a: np.ndarray) -> np.ndarray:
    s = np.ascontiguousarray(np.sort(a, axis=1))
    return s.view(np.dtype((np.void, s.dtype.itemsize * s.shape[1]))).ravel()


def _boundary(faces: np.ndarray, centroids: np.ndarray, points: np.ndarray):
    """Faces (k, 3|4) with owner-cell centroids -> faces used once, oriented away from the centroid;
    and the number of faces shared by more than two cells."""
    if len(faces) == 0:
        return faces, 0
    _, inv, counts = np.unique(_row_keys(faces), return_inverse=True, return_counts=True)
    c = counts[inv.ravel()]
    once = c == 1
    f, cen = faces[once], centroids[once]
    p = points[f]
    if f.shape[1] == 3:
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    else:
        n = np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1])
    flip = np.einsum("ij,ij->i", n, p.mean(1) - cen) < 0
    f = f.copy()
    f[flip] = f[flip][:, ::-1]
    return f, int(np.count_nonzero(counts > 2))


def _solid_faces(kind: str, cells: np.ndarray, points: np.ndarray):
    cells = cells[:, :_CORNERS[kind]]
    if kind == "lsdyna_hex":
        tet = (cells[:, 3] == cells[:, 4]) & (cells[:, 4] == cells[:, 5]) & \
              (cells[:, 5] == cells[:, 6]) & (cells[:, 6] == cells[:, 7]) & (cells[:, 2] != cells[:, 3])
        out = [_solid_faces("tetra", cells[tet][:, :4], points)] if tet.any() else []
        cells = cells[~tet]
        kind = "hexahedron"
    else:
        out = []
    cen = points[cells].mean(1)
    tri_idx, quad_idx = _FACES[kind]
    tris = [cells[:, list(f)] for f in tri_idx]
    quads = [cells[:, list(f)] for f in quad_idx]
    tc = [cen] * len(tris)
    qc = [cen] * len(quads)
    ttri = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    tcen = np.concatenate(tc) if tc else np.zeros((0, 3))
    qq = np.concatenate(quads) if quads else np.zeros((0, 4), np.int64)
    qcen = np.concatenate(qc) if qc else np.zeros((0, 3))
    # collapse degenerate quads (LS-DYNA wedges/pyramids as hexahedra), keeping owners
    if len(qq):
        same = qq == np.roll(qq, -1, axis=1)
        n_same = same.sum(1)
        good = (n_same == 0) & (qq[:, 0] != qq[:, 2]) & (qq[:, 1] != qq[:, 3])
        one = np.flatnonzero(n_same == 1)
        if len(one):
            t1 = qq[one][~same[one]].reshape(-1, 3)
            ok = t1[:, 0] != t1[:, 2]
            ttri = np.concatenate([ttri, t1[ok]])
            tcen = np.concatenate([tcen, qcen[one][ok]])
        qq, qcen = qq[good], qcen[good]
    # triangles with a repeated node (collapsed tet faces) are dropped
    okt = (ttri[:, 0] != ttri[:, 1]) & (ttri[:, 1] != ttri[:, 2]) & (ttri[:, 0] != ttri[:, 2])
    out.append((ttri[okt], tcen[okt], qq, qcen))
    if len(out) > 1:
        a, b = out
        return (np.concatenate([a[0], b[0]]), np.concatenate([a[1], b[1]]),
                np.concatenate([a[2], b[2]]), np.concatenate([a[3], b[3]]))
    return out[0]


def surface_from_cells(points: np.ndarray, blocks, path=None):
    """blocks: iterable of (cell_type, (k, nodes) int array) in meshio's naming, plus
    'lsdyna_hex' (8-node LS-DYNA solids, degenerate forms allowed) -> (vertices, triangles, notes)."""
    points = np.asarray(points, np.float64)
    tris, quads, notes = [], [], {}
    solid_tri, solid_tcen, solid_quad, solid_qcen = [], [], [], []
    skipped, n_shell, n_solid = {}, 0, 0
    for ctype, data in blocks:
        data = np.asarray(data, np.int64)
        if len(data) == 0:
            continue
        if ctype in _SURFACE:
            n_shell += len(data)
            (tris if _SURFACE[ctype] == 3 else quads).append(data[:, :_SURFACE[ctype]])
        elif ctype.startswith("polygon"):
            n_shell += len(data)
            k = data.shape[1]
            for i in range(1, k - 1):
                tris.append(data[:, [0, i, i + 1]])
        elif ctype in _SOLID:
            n_solid += len(data)
            t, tc, q, qc = _solid_faces(_SOLID[ctype], data, points)
            solid_tri.append(t), solid_tcen.append(tc), solid_quad.append(q), solid_qcen.append(qc)
        elif ctype.startswith(_LOWER_DIM):
            skipped[ctype] = skipped.get(ctype, 0) + len(data)
        else:
            raise InputError(f"unsupported cell type {ctype!r} ({len(data)} cells)", path=path,
                             fix="supported: triangles, quads, polygons, tetrahedra, hexahedra, "
                                 "wedges, pyramids (and their quadratic forms)")
    if skipped:
        notes["skipped_cells"] = skipped
    nonmanifold = 0
    if solid_tri or solid_quad:
        t, nm1 = _boundary(np.concatenate(solid_tri), np.concatenate(solid_tcen), points)
        q, nm2 = _boundary(np.concatenate(solid_quad), np.concatenate(solid_qcen), points)
        # a boundary triangle and a boundary quad never match each other (different node counts)
        tris.append(t), quads.append(q)
        nonmanifold = nm1 + nm2
    if n_shell and n_solid:
        notes["notes"] = ["shells and solids both present: shells kept as they are, solids "
                          "reduced to their boundary"]
    if nonmanifold:
        notes["nonmanifold_faces"] = nonmanifold
    tri = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    if quads:
        q = np.concatenate(quads)
        q, qt = _collapse_quads(q)
        tri = np.concatenate([tri, qt, q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    if n_shell + n_solid == 0:
        what = f"; skipped {', '.join(f'{k} ({n})' for k, n in skipped.items())}" if skipped else ""
        raise InputError(f"no surface or solid cells{what}", path=path,
                         fix="the file must hold triangles, quads, polygons or solid cells")
    if len(tri) and (tri.min() < 0 or tri.max() >= len(points)):
        raise InputError("cells reference nodes that do not exist", path=path)
    degenerate = (tri[:, 0] == tri[:, 1]) | (tri[:, 1] == tri[:, 2]) | (tri[:, 0] == tri[:, 2])
    if degenerate.any():
        notes["degenerate_triangles_dropped"] = int(degenerate.sum())
        tri = tri[~degenerate]
    if len(tri) == 0:
        raise InputError("the cells leave no surface triangles", path=path)
    used, inv = np.unique(tri, return_inverse=True)
    notes["unused_nodes_dropped"] = int(len(points) - len(used))
    return points[used], inv.reshape(-1, 3).astype(np.int64), notes


def _merge_exact_duplicates(v, t):
    uniq, inv = np.unique(v, axis=0, return_inverse=True)
    return uniq, inv.ravel()[t], len(v) - len(uniq)


# ---------------------------------------------------------------- readers

def _check_file(path) -> Path:
    path = Path(path)
    if not path.exists():
        raise InputError("FEA result file not found", path=path)
    if path.is_dir():
        raise InputError("expected a file, found a folder", path=path,
                         fix="use read_fea_series for a folder of steps")
    if path.stat().st_size == 0:
        raise InputError("the file is empty", path=path)
    return path


def _check_extent(v, path, units, limits):
    if limits is None or len(v) == 0:
        return
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    lo, hi = limits
    if not np.isfinite(diag):
        raise InputError("node coordinates are not finite", path=path)
    if lo <= diag <= hi:
        return
    raw = diag / UNITS[units]
    fits = [u for u, s in UNITS.items() if lo <= raw * s <= hi]
    raise InputError(f"the model is {diag:.4g} m across when read in {units!r}, outside the "
                     f"plausible {lo:g}..{hi:g} m: wrong or mixed units?", path=path,
                     fix=(f"read it with units={fits[0]!r}" if fits else "check the file's units") +
                     " (or pass extent_limits=None)")


def read_fea_mesh(path, *, units: str = "m", extent_limits=(0.05, 500.0)) -> SurfaceMesh:
    scale = unit_scale(units, path)
    path = _check_file(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return read_profile_csv(path, units=units, extent_limits=extent_limits)
    if suffix in LSDYNA_SUFFIXES:
        from .lsdyna_deck import read_lsdyna_deck
        deck = read_lsdyna_deck(path)
        blocks = []
        if len(deck.shells):
            s = deck.shells
            tri = s[:, 2] == s[:, 3]
            blocks += [("triangle", s[tri][:, :3]), ("quad", s[~tri])]
        if len(deck.solids):
            blocks.append(("lsdyna_hex", deck.solids))
        v, t, notes = surface_from_cells(deck.coords, blocks, path)
        info = {**deck.info, **notes}
    elif suffix in MESHIO_SUFFIXES:
        import meshio
        fmt = MESHIO_SUFFIXES[suffix]
        try:
            # meshio.read prints and calls sys.exit on a ReadError: call its reader directly
            from meshio._helpers import reader_map
            reader = reader_map[fmt]
        except (ImportError, KeyError):  # pragma: no cover - another meshio layout
            reader = lambda p: meshio.read(p, file_format=fmt)  # noqa: E731
        try:
            m = reader(str(path))
        except (Exception, SystemExit) as e:  # meshio raises many kinds on bad files
            why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            raise InputError(f"could not read it as {fmt} ({why})", path=path,
                             fix="the file may be truncated or not in the format its suffix says") from None
        pts = np.asarray(m.points, np.float64)
        if pts.ndim != 2 or len(pts) == 0:
            raise InputError("the file has no nodes", path=path)
        if pts.shape[1] == 2:
            pts = np.column_stack([pts, np.zeros(len(pts))])
        v, t, notes = surface_from_cells(pts[:, :3], [(c.type, c.data) for c in m.cells], path)
        info = {"format": fmt, "nodes": len(pts),
                "cells": {c.type: len(c.data) for c in m.cells}, **notes}
        if fmt == "stl":
            v, t, merged = _merge_exact_duplicates(v, t)
            info["duplicate_nodes_merged"] = merged
    else:
        raise InputError(f"unsupported file type {suffix or '(no suffix)'!r}", path=path,
                         fix=f"supported: {' '.join(SUFFIXES)}")
    v = v * scale
    _check_extent(v, path, units, extent_limits)
    return SurfaceMesh(vertices=v, triangles=t, source=path, units=units, info=info)


# ---------------------------------------------------------------- axisymmetric profile

def revolve_profile(r, z, n_azimuth: int = 72):
    """A profile (r >= 0, z) revolved about the z axis -> (vertices, triangles). A point with
    r == 0 (allowed only at either end) becomes one apex vertex closing that end with a fan;
    otherwise the ends stay open. Normals point along (profile direction) x (azimuth
    direction): outward for a profile running from the apex down and out, as a canopy from its
    crown to its skirt."""
    r = np.asarray(r, np.float64).ravel()
    z = np.asarray(z, np.float64).ravel()
    if r.shape != z.shape or len(r) < 2:
        raise InputError("a profile needs at least two (r, z) points of equal count")
    if not (np.isfinite(r).all() and np.isfinite(z).all()):
        raise InputError("the profile has non-finite values")
    if (r < 0).any():
        raise InputError(f"the profile has negative radii (first at point {int(np.argmax(r < 0))})",
                         fix="r is the distance from the axis, r >= 0")
    if (np.hypot(np.diff(r), np.diff(z)) == 0).any():
        raise InputError("the profile repeats a point")
    n_azimuth = int(n_azimuth)
    if n_azimuth < 3:
        raise InputError("n_azimuth must be at least 3")
    on_axis = r == 0
    if on_axis[1:-1].any():
        raise InputError("the profile touches the axis (r = 0) away from its ends")
    th = 2 * np.pi * np.arange(n_azimuth) / n_azimuth
    verts, index = [], []
    for i in range(len(r)):
        base = sum(len(x) for x in verts)
        if on_axis[i]:
            verts.append(np.array([[0.0, 0.0, z[i]]]))
            index.append(np.full(n_azimuth, base))
        else:
            verts.append(np.column_stack([r[i] * np.cos(th), r[i] * np.sin(th), np.full(n_azimuth, z[i])]))
            index.append(base + np.arange(n_azimuth))
    tris = []
    for i in range(len(r) - 1):
        a, b = index[i], index[i + 1]
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
        if not on_axis[i]:
            tris.append(np.column_stack([a, b, a1]))     # (i,j) (i+1,j) (i,j+1)
        if not on_axis[i + 1]:
            tris.append(np.column_stack([b, b1, a1]))    # (i+1,j) (i+1,j+1) (i,j+1)
    return np.concatenate(verts), np.concatenate(tris).astype(np.int64)


def read_profile_csv(path, *, units: str = "m", n_azimuth: int = 72, extent_limits=(0.05, 500.0)) -> SurfaceMesh:
    """CSV with a header naming columns r and z (others ignored; '#' lines are comments)."""
    scale = unit_scale(units, path)
    path = _check_file(path)
    lines = [s for s in path.read_text(encoding="utf-8-sig").splitlines()
             if s.strip() and not s.lstrip().startswith("#")]
    if not lines:
        raise InputError("the profile CSV has no rows", path=path)
    head = [h.strip().lower() for h in lines[0].split(",")]
    if "r" not in head or "z" not in head:
        raise InputError(f"the profile CSV header {lines[0]!r} lacks columns r and z", path=path,
                         fix="first line: r,z")
    ir, iz = head.index("r"), head.index("z")
    r, z = [], []
    for k, s in enumerate(lines[1:], 2):
        parts = s.split(",")
        try:
            r.append(float(parts[ir]))
            z.append(float(parts[iz]))
        except (ValueError, IndexError):
            raise InputError(f"profile row {k} {s!r} is not two numbers r, z", path=path) from None
    try:
        v, t = revolve_profile(np.array(r) * scale, np.array(z) * scale, n_azimuth)
    except InputError as e:
        raise InputError(e.what, path=path, fix=e.fix) from None
    _check_extent(v, path, units, extent_limits)
    return SurfaceMesh(vertices=v, triangles=t, source=path, units=units,
                       info={"format": "profile_csv", "profile_points": len(r), "n_azimuth": n_azimuth})


# ---------------------------------------------------------------- time series

def _pvd_steps(path: Path):
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise InputError(f"not a readable .pvd (XML) file: {e}", path=path) from None
    sets = root.findall(".//DataSet")
    if not sets:
        raise InputError("the .pvd lists no DataSet", path=path)
    steps = {}
    for ds in sets:
        f = ds.get("file")
        if not f:
            raise InputError("a .pvd DataSet has no file attribute", path=path)
        try:
            t = float(ds.get("timestep", "nan"))
        except ValueError:
            raise InputError(f"a .pvd timestep {ds.get('timestep')!r} is not a number", path=path) from None
        if t in steps:
            raise InputError(f"the .pvd has several parts at time {t:g}; multi-part steps are "
                             "not supported", path=path)
        p = Path(f) if Path(f).is_absolute() else path.parent / f
        steps[t] = p
    return sorted(steps.items(), key=lambda kv: kv[0])


def read_fea_series(path) -> list:
    """[(time or step, Path)] of a .pvd (time = its timestep) or a folder of per-step files of one
    supported type (natural sort; step = the last integer in each name when every name has a
    distinct one, else the position). Only the listing is read."""
    path = Path(path)
    if not path.exists():
        raise InputError("FEA series not found", path=path)
    if path.is_file():
        if path.suffix.lower() != ".pvd":
            raise InputError("a series is a folder of step files or a .pvd", path=path)
        steps = _pvd_steps(path)
    else:
        files = sorted((p for p in path.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES),
                       key=lambda p: natural_key(p.name))
        if not files:
            raise InputError("the folder holds no FEA step files", path=path,
                             fix=f"supported: {' '.join(SUFFIXES)}")
        kinds = {p.suffix.lower() for p in files}
        if len(kinds) > 1:
            raise InputError(f"the folder mixes file types {sorted(kinds)}", path=path,
                             fix="keep one series per folder")
        nums = [re.findall(r"\d+", p.stem) for p in files]
        last = [int(n[-1]) if n else None for n in nums]
        if None not in last and len(set(last)) == len(last):
            steps = list(zip(last, files))
        else:
            steps = list(enumerate(files))
    missing = [p for _, p in steps if not p.is_file()]
    if missing:
        raise InputError(f"{len(missing)} step files are missing, first {missing[0]}", path=path)
    return steps


def iter_fea_series(path, *, units: str = "m", extent_limits=(0.05, 500.0)):
    """Yields (time or step, SurfaceMesh) one step at a time; refuses a step whose size jumps by
    about 1000x or 25.4x from the first (mixed units)."""
    unit_scale(units, path)
    first = None
    for t, p in read_fea_series(path):
        m = read_fea_mesh(p, units=units, extent_limits=extent_limits)
        diag = float(np.linalg.norm(np.ptp(m.vertices, axis=0)))
        if first is None:
            first = diag
        elif first > 0 and diag > 0:
            ratio = max(diag / first, first / diag)
            if any(abs(np.log(ratio / f)) < np.log(1.5) for f in (1000.0, 25.4, 1000.0 / 25.4)):
                raise InputError(f"step {t} is {ratio:.4g}x the size of the first step: mixed units?",
                                 path=p, fix="export every step in one unit")
        yield t, m
