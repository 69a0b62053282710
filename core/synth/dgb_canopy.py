"""A disk-gap-band parachute for synthetic footage: inflated canopy surface, suspension lines,
riser and bridle, and the procedural fabric texture. Pure numpy.

Dimensions are the ASPIRE SR01 build-to-print MSL parachute (paper 001, Table 1). The
inflated shape is a model, not a structural solution:

* the disk radials keep their constructed length ((D_D - D_V)/2) and lie on a circular arc
  from the inflated vent edge to the inflated disk edge (radius solved per frame, so that
  "breathing" of the radius flattens or deepens the dome instead of stretching the cloth);
* the gap radials run straight along the canopy axis and the band tapers slightly inward
  toward the skirt, so that from the cameras the gap shows as a thin ring of sky between the
  disk edge and the band (a gap tilted inward by more than ~5 deg would hide it);
* each gore bulges outward between its two radials by a fixed fraction of the chord;
* the skirt sits where the suspension lines (length L_S, from the confluence) reach it.

Canopy frame ("canopy" below): origin at the suspension-line confluence, +z along the canopy
axis toward the vent, x toward radial 0. Fabric coordinates of a surface point: q, the gore
coordinate (gore index + fraction across the gore, 0..gores), and s, the arc length along the
constructed radial from the vent edge (disk 0..L_disk, band L_disk + H_G .. + H_B).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

DISK, BAND = 0, 1


@dataclass(frozen=True)
class DGBDimensions:
    """As-designed dimensions (paper 001, Table 1, SR01), metres."""

    nominal_diameter: float = 21.35      # D_0
    vent_diameter: float = 1.50          # D_V
    disk_diameter: float = 15.44         # D_D
    gap_height: float = 0.90             # H_G
    band_height: float = 2.60            # H_B
    suspension_line_length: float = 36.47  # L_S
    riser_length: float = 7.06           # L_R
    bridle_length: float = 1.35          # L_B
    forebody_diameter: float = 0.72      # d
    gores: int = 80

    @property
    def disk_radial_length(self) -> float:
        return 0.5 * (self.disk_diameter - self.vent_diameter)

    @property
    def band_start(self) -> float:
        """Fabric coordinate s of the band's top edge."""
        return self.disk_radial_length + self.gap_height

    @property
    def radial_length(self) -> float:
        return self.band_start + self.band_height

    def as_dict(self) -> dict:
        d = asdict(self)
        d["nominal_area"] = math.pi * self.nominal_diameter ** 2 / 4
        return d


@dataclass(frozen=True)
class InflatedShape:
    """Parameters of the inflated shape model (see the module docstring)."""

    disk_edge_radius: float = 6.91       # radius of the radials at the disk edge (outline ~0.65 D0)
    vent_radius: float = 0.66            # radius of the inflated vent edge
    gap_inward_deg: float = 0.0          # gap radials: tilt inward from the canopy axis direction
    band_inward_deg: float = 4.0         # band: tilt inward (the skirt is narrower than the band top)
    bulge: float = 0.15                  # gore bulge height / chord between radials
    line_diameter: float = 0.010         # suspension lines and gap radials, m
    riser_diameter: float = 0.045
    bridle_diameter: float = 0.035
    bridle_attach_radius: float = 0.33   # bridle legs meet the instrumentation ring here
    bridle_attach_deg: tuple = (60.0, 180.0, 300.0)  # between the cameras
    n_across: int = 4                    # mesh columns per gore
    n_disk: int = 16                     # mesh rows along a disk radial
    n_band: int = 4                      # mesh rows along the band

    def as_dict(self) -> dict:
        d = asdict(self)
        d["bridle_attach_deg"] = list(self.bridle_attach_deg)
        return d


def _solve_arc_radius(r0: float, r1: float, length: float) -> float:
    """Radius Rc of a circular arc (centre on the axis) from radius r0 to r1 with that length."""
    if length <= (r1 - r0) * (1 + 1e-9):
        raise ValueError(f"disk radial ({length:.3f} m) is shorter than the radius span {r1 - r0:.3f} m")

    def arc(rc):
        return rc * (math.asin(min(1.0, r1 / rc)) - math.asin(r0 / rc))

    lo, hi = r1, r1
    if arc(lo) < length:
        raise ValueError("disk radial too long for a dome no deeper than a hemisphere")
    while arc(hi) > length:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if arc(mid) > length:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def meridian(dims: DGBDimensions, shape: InflatedShape, scale: float = 1.0) -> dict:
    """The radial's profile in the canopy frame at a breathing scale (radii of the vent and
    disk edge times `scale`). Returns rows (r, z, s, normal_r, normal_z) of the disk and band
    and the points of the gap, z from the confluence."""
    r_v = shape.vent_radius * scale
    r_de = shape.disk_edge_radius * scale
    L_d = dims.disk_radial_length
    rc = _solve_arc_radius(r_v, r_de, L_d)
    phi0 = math.asin(r_v / rc)
    s_d = np.linspace(0.0, L_d, shape.n_disk + 1)
    phi = phi0 + s_d / rc
    disk_r = rc * np.sin(phi)
    disk_h = rc * np.cos(phi)
    disk_nr, disk_nz = np.sin(phi), np.cos(phi)        # outward normal of the dome
    g = math.radians(shape.gap_inward_deg)
    b = math.radians(shape.band_inward_deg)
    gap_bottom = (disk_r[-1] - dims.gap_height * math.sin(g), disk_h[-1] - dims.gap_height * math.cos(g))
    f = np.linspace(0.0, 1.0, shape.n_band + 1)
    band_r = gap_bottom[0] - f * dims.band_height * math.sin(b)
    band_h = gap_bottom[1] - f * dims.band_height * math.cos(b)
    # band direction (-sin b, -cos b); outward normal (cos b, -sin b)
    band_nr = np.full_like(f, math.cos(b))
    band_nz = np.full_like(f, -math.sin(b))
    r_skirt = band_r[-1]
    if r_skirt >= dims.suspension_line_length:
        raise ValueError("skirt wider than the suspension lines are long")
    z_skirt = math.sqrt(dims.suspension_line_length ** 2 - r_skirt ** 2)
    dz = z_skirt - band_h[-1]
    return {
        "disk": {"r": disk_r, "z": disk_h + dz, "s": s_d, "nr": disk_nr, "nz": disk_nz},
        "band": {"r": band_r, "z": band_h + dz, "s": dims.band_start + f * dims.band_height,
                 "nr": band_nr, "nz": band_nz},
        "arc_radius": rc,
        "vent_z": float(disk_h[0] + dz),
        "skirt_radius": float(r_skirt),
        "skirt_z": float(z_skirt),
        "disk_edge_z": float(disk_h[-1] + dz),
    }


def _surface(prof: dict, gores: int, n_across: int, bulge: float):
    """Vertex grid (rows x columns) of one surface of revolution with gore bulges."""
    r, z, nr, nz = prof["r"], prof["z"], prof["nr"], prof["nz"]
    n_cols = gores * n_across
    j = np.arange(n_cols)
    g = j // n_across
    a = (j % n_across) / n_across
    th0 = 2 * np.pi * g / gores
    th1 = 2 * np.pi * (g + 1) / gores
    thm = 0.5 * (th0 + th1)
    # radial points of the two radials bounding each column's gore
    p0 = np.stack([np.outer(r, np.cos(th0)), np.outer(r, np.sin(th0))], -1)
    p1 = np.stack([np.outer(r, np.cos(th1)), np.outer(r, np.sin(th1))], -1)
    xy = (1 - a)[None, :, None] * p0 + a[None, :, None] * p1
    chord = 2 * r * math.sin(math.pi / gores)
    h = bulge * np.outer(chord, np.sin(np.pi * a))           # rows x cols
    xy = xy + (h * nr[:, None])[..., None] * np.stack([np.cos(thm), np.sin(thm)], -1)[None]
    zz = z[:, None] + h * nz[:, None]
    return np.concatenate([xy, zz[..., None]], -1)           # rows x cols x 3


def _grid_triangles(rows: int, cols: int, offset: int):
    """Triangles of a grid wrapped in the column direction; with each triangle the (row, col)
    of its three corners, unwrapped (col may equal cols) for interpolating fabric coordinates."""
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols), indexing="ij")
    i, j = i.ravel(), j.ravel()
    corners = np.stack([np.stack([i, j], -1), np.stack([i + 1, j], -1), np.stack([i + 1, j + 1], -1),
                        np.stack([i, j], -1), np.stack([i + 1, j + 1], -1), np.stack([i, j + 1], -1)], 1)
    corners = corners.reshape(-1, 2, 3, 2).transpose(1, 0, 2, 3).reshape(-1, 3, 2)  # tri-major
    idx = offset + corners[..., 0] * cols + (corners[..., 1] % cols)
    return idx.astype(np.int32), corners


@dataclass
class CanopyMesh:
    vertices: np.ndarray     # (V, 3) canopy frame
    triangles: np.ndarray    # (T, 3) int32
    corner_q: np.ndarray     # (T, 3) gore coordinate at each corner (unwrapped)
    corner_s: np.ndarray     # (T, 3) radial arc-length coordinate at each corner
    part: np.ndarray         # (T,) DISK or BAND
    vent_radials: np.ndarray  # (gores, 3) radial points at the vent edge
    disk_edge_radials: np.ndarray  # (gores, 3)
    band_top_radials: np.ndarray   # (gores, 3)
    skirt_radials: np.ndarray      # (gores, 3)
    profile: dict
    cols: int                # vertex columns of both grids (gores * n_across, wrapped)
    disk_rows: int           # disk vertex (i, j) is i * cols + j (row 0: vent edge)
    band_rows: int           # band vertex (i, j) is (disk_rows + i) * cols + j (last row: skirt)

    def ring(self, which: str) -> np.ndarray:
        """Vertex indices of a boundary ring: 'vent', 'disk_edge', 'band_top' or 'skirt'."""
        row = {"vent": 0, "disk_edge": self.disk_rows - 1, "band_top": self.disk_rows,
               "skirt": self.disk_rows + self.band_rows - 1}[which]
        return row * self.cols + np.arange(self.cols)

    def vertex_normals(self, vertices: np.ndarray | None = None) -> np.ndarray:
        v = self.vertices if vertices is None else vertices
        t = self.triangles
        fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        n = np.zeros_like(v)
        for k in range(3):
            np.add.at(n, t[:, k], fn)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def canopy_mesh(dims: DGBDimensions, shape: InflatedShape, scale: float = 1.0) -> CanopyMesh:
    """The inflated canopy surface (disk + band; vent and gap open) in the canopy frame."""
    prof = meridian(dims, shape, scale)
    G, na = dims.gores, shape.n_across
    cols = G * na
    disk = _surface(prof["disk"], G, na, shape.bulge)
    band = _surface(prof["band"], G, na, shape.bulge)
    verts = np.concatenate([disk.reshape(-1, 3), band.reshape(-1, 3)])
    td, cd = _grid_triangles(disk.shape[0], cols, 0)
    tb, cb = _grid_triangles(band.shape[0], cols, disk.shape[0] * cols)
    tris = np.concatenate([td, tb])
    q = np.concatenate([cd[..., 1], cb[..., 1]]) / na
    s = np.concatenate([prof["disk"]["s"][cd[..., 0]], prof["band"]["s"][cb[..., 0]]])
    part = np.concatenate([np.full(len(td), DISK, np.int8), np.full(len(tb), BAND, np.int8)])
    rad = np.arange(G) * na
    return CanopyMesh(vertices=verts, triangles=tris, corner_q=q, corner_s=s, part=part,
                      vent_radials=disk[0, rad], disk_edge_radials=disk[-1, rad],
                      band_top_radials=band[0, rad], skirt_radials=band[-1, rad], profile=prof,
                      cols=cols, disk_rows=disk.shape[0], band_rows=band.shape[0])


def suspension_lines(mesh: CanopyMesh) -> np.ndarray:
    """(gores, 2, 3): each line from its skirt radial point to the confluence (canopy origin)."""
    ends = np.zeros_like(mesh.skirt_radials)
    return np.stack([mesh.skirt_radials, ends], 1)


def gap_radials(mesh: CanopyMesh) -> np.ndarray:
    """(gores, 2, 3): the radials crossing the gap, from the disk edge to the band top."""
    return np.stack([mesh.disk_edge_radials, mesh.band_top_radials], 1)


def confluence_heights(dims: DGBDimensions, shape: InflatedShape) -> tuple[float, float]:
    """Heights above the instrumentation ring of the bridle confluence and of the line
    confluence (bridle legs from the ring to the bridle confluence, riser above it)."""
    z_b = math.sqrt(dims.bridle_length ** 2 - shape.bridle_attach_radius ** 2)
    return z_b, z_b + dims.riser_length


def cylinder_mesh(p0, p1, radius: float, sides: int = 12):
    """Closed cylinder from p0 to p1 (vertices (2 sides + 2, 3), triangles)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    axis /= np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w)
    v = np.concatenate([p0 + ring, p1 + ring, [p0, p1]])
    k = np.arange(sides)
    k1 = (k + 1) % sides
    side = np.concatenate([np.stack([k, k1, sides + k], 1), np.stack([k1, sides + k1, sides + k], 1)])
    cap0 = np.stack([np.full(sides, 2 * sides), k1, k], 1)
    cap1 = np.stack([np.full(sides, 2 * sides + 1), sides + k, sides + k1], 1)
    return v, np.concatenate([side, cap0, cap1]).astype(np.int32)


def hardware_meshes(dims: DGBDimensions, shape: InflatedShape):
    """Riser, bridle legs and confluence fitting in the vehicle frame (ring centre, +z along
    the vehicle axis toward the parachute). Returns (vertices, triangles)."""
    z_b, z_c = confluence_heights(dims, shape)
    parts = [cylinder_mesh([0, 0, z_b], [0, 0, z_c], shape.riser_diameter / 2),
             cylinder_mesh([0, 0, z_c - 0.12], [0, 0, z_c + 0.10], 0.035)]
    for deg in shape.bridle_attach_deg:
        a = math.radians(deg)
        base = [shape.bridle_attach_radius * math.cos(a), shape.bridle_attach_radius * math.sin(a), 0.0]
        parts.append(cylinder_mesh(base, [0, 0, z_b], shape.bridle_diameter / 2))
    verts, tris, n = [], [], 0
    for v, t in parts:
        verts.append(v)
        tris.append(t + n)
        n += len(v)
    return np.concatenate(verts), np.concatenate(tris)


# ---- fabric texture -------------------------------------------------------------------------
def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with periodic boundaries (by FFT)."""
    h, w = img.shape
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    transfer = np.exp(-2 * (np.pi * sigma) ** 2 * (fx ** 2 + fy ** 2))
    return np.fft.irfft2(np.fft.rfft2(img) * transfer, s=(h, w))


def _smooth_size(n: int) -> int:
    """The smallest 5-smooth number >= n (a fast FFT length)."""
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1:
            return n
        n += 1


def _noise_field(rng: np.random.Generator, shape: tuple[int, int], sigmas, weights):
    """Unit-variance multi-scale noise, periodic in both directions."""
    total = np.zeros(shape)
    for sigma, weight in zip(sigmas, weights):
        n = _blur(rng.standard_normal(shape), sigma)
        total += weight * n / max(n.std(), 1e-12)
    return (total / max(total.std(), 1e-12)).astype(np.float32)


class FabricTexture:
    """Procedural, deterministic fabric brightness: per-gore tone, multi-scale cloth noise in
    the flat (constructed) layout, dark radial tapes and panel seams, vent/skirt tapes."""

    TEXEL = 0.02           # metres per noise texel
    SIGMAS = (0.8, 2.0, 5.0, 12.0, 30.0)
    WEIGHTS = (0.30, 0.35, 0.35, 0.30, 0.25)

    def __init__(self, dims: DGBDimensions, rng: np.random.Generator, noise_amplitude: float = 0.22):
        self.dims = dims
        self.noise_amplitude = noise_amplitude
        G = dims.gores
        tone = rng.uniform(0.34, 0.58, G)
        for g in rng.choice(G, size=max(1, G // 10), replace=False):   # a few distinctly darker gores
            tone[g] *= 0.7
        self.gore_tone = tone
        self.disk_half = dims.disk_diameter / 2
        n_disk = _smooth_size(int(math.ceil(dims.disk_diameter / self.TEXEL)) + 2)
        self.disk_noise = _noise_field(rng, (n_disk, n_disk), self.SIGMAS, self.WEIGHTS)
        circ = math.pi * dims.disk_diameter
        n_c = _smooth_size(int(math.ceil(circ / self.TEXEL)))
        self.band_texel_c = circ / n_c          # a whole number of texels around: the noise wraps
        n_s = _smooth_size(int(math.ceil(dims.band_height / self.TEXEL)) + 2)
        self.band_noise = _noise_field(rng, (n_s, n_c), self.SIGMAS, self.WEIGHTS)
        # panel seams across the disk gores (s positions), from the vent edge outward
        n_panels = 6
        edges = np.linspace(0, dims.disk_radial_length, n_panels + 1)[1:-1]
        self.panel_seams = edges + rng.uniform(-0.05, 0.05, edges.size)

    def as_dict(self) -> dict:
        return {"texel_m": self.TEXEL, "noise_sigmas_texels": list(self.SIGMAS),
                "noise_weights": list(self.WEIGHTS), "noise_amplitude": self.noise_amplitude,
                "gore_tone": [float(v) for v in self.gore_tone],
                "disk_panel_seams_s_m": [float(v) for v in self.panel_seams]}

    @staticmethod
    def _bilinear(img: np.ndarray, row: np.ndarray, col: np.ndarray, wrap_cols: bool) -> np.ndarray:
        h, w = img.shape
        r0 = np.floor(row)
        c0 = np.floor(col)
        fr = (row - r0).astype(np.float32)
        fc = (col - c0).astype(np.float32)
        r0 = np.clip(r0.astype(np.int64), 0, h - 2)
        if wrap_cols:
            c0 = c0.astype(np.int64) % w
            c1 = (c0 + 1) % w
        else:
            c0 = np.clip(c0.astype(np.int64), 0, w - 2)
            c1 = c0 + 1
        top = img[r0, c0] * (1 - fc) + img[r0, c1] * fc
        bot = img[r0 + 1, c0] * (1 - fc) + img[r0 + 1, c1] * fc
        return top * (1 - fr) + bot * fr

    def albedo(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Brightness (before lighting) at fabric coordinates q (gore coordinate), s (metres);
        1-D arrays."""
        d = self.dims
        G = d.gores
        q = np.asarray(q, dtype=np.float64).ravel()
        s = np.asarray(s, dtype=np.float64).ravel()
        g = np.clip(np.floor(q).astype(np.int64), 0, G - 1)
        a = q - g
        theta = 2 * np.pi * q / G
        in_band = s > d.disk_radial_length + 0.5 * d.gap_height
        noise = np.empty(q.shape, dtype=np.float32)
        dk = ~in_band
        if np.any(dk):  # disk: noise in the flat (constructed) annulus
            rf = d.vent_diameter / 2 + s[dk]
            x = (rf * np.cos(theta[dk]) + self.disk_half) / self.TEXEL
            y = (rf * np.sin(theta[dk]) + self.disk_half) / self.TEXEL
            noise[dk] = self._bilinear(self.disk_noise, y, x, wrap_cols=False)
        if np.any(in_band):  # band: noise on the unrolled cylinder, wrapped around
            c = (d.disk_diameter / 2) * theta[in_band] / self.band_texel_c
            r = (s[in_band] - d.band_start) / self.TEXEL
            noise[in_band] = self._bilinear(self.band_noise, r, c, wrap_cols=True)
        value = self.gore_tone[g] * np.clip(1 + self.noise_amplitude * noise, 0.3, 1.8)
        # radial tapes at the gore edges (physical distance in the flat layout)
        width = np.where(in_band, np.pi * d.disk_diameter / G,
                         2 * np.pi * (d.vent_diameter / 2 + np.minimum(s, d.disk_radial_length)) / G)
        de = np.minimum(a, 1 - a) * width
        dark = 0.55 * np.exp(-(de / 0.018) ** 2)
        # panel seams across the disk gores; vent band, disk-edge tape, band top and skirt tapes
        d_panel = np.abs(s[:, None] - self.panel_seams[None, :]).min(axis=1)
        seam = np.where(in_band, 0.0, 0.35 * np.exp(-(d_panel / 0.014) ** 2))
        tapes = np.where(in_band, np.minimum(s - d.band_start, d.radial_length - s),
                         np.minimum(s, d.disk_radial_length - s))
        seam = np.maximum(seam, 0.45 * np.exp(-(np.maximum(tapes, 0) / 0.035) ** 2))
        return (value * (1 - dark) * (1 - seam)).astype(np.float32)
