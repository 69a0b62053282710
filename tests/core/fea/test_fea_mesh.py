"""FEA canopy results (core/meshes/fea_mesh.py, core/meshes/lsdyna_deck.py): a known canopy-like surface
exported in every supported format (and transformed, scaled, solid-layer copies) reads back as
the same geometry; bad files give InputError naming the file."""
import warnings

import meshio
import numpy as np
import pytest
from scipy.spatial import cKDTree

from chutescope.core.errors import InputError
from chutescope.core.meshes.fea_mesh import SurfaceMesh, iter_fea_series, read_fea_mesh, read_fea_series, read_profile_csv, revolve_profile, surface_from_cells
from chutescope.core.meshes.lsdyna_deck import read_lsdyna_deck, write_lsdyna_deck

R = 5.0


def _cap(rows=7, cols=16, tri_rows=1):
    """A spherical cap with a vent (a canopy-like surface): quads, the last `tri_rows` rows split
    into triangles. Coordinates rounded to 9 significant digits (every format can hold them:
    meshio's Nastran writer cannot hold 17). Returns points, triangles, quads, and the
    reference triangle surface (quads split (0,1,2)+(0,2,3), as the reader does)."""
    th = np.linspace(0.25, 1.25, rows)
    ph = 2 * np.pi * np.arange(cols) / cols + 0.05 * np.sin(3 * np.arange(cols))
    a, b = np.meshgrid(th, ph, indexing="ij")
    rr = R * (1 + 0.03 * np.cos(4 * b))                     # gore-like bulge
    P = np.stack([rr * np.sin(a) * np.cos(b), rr * np.sin(a) * np.sin(b), rr * np.cos(a) + 20], -1)
    P = np.array([[float(f"{x:.9g}") for x in row] for row in P.reshape(-1, 3)])
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols), indexing="ij")
    q = np.stack([i * cols + j, (i + 1) * cols + j, (i + 1) * cols + (j + 1) % cols, i * cols + (j + 1) % cols],
                 -1).reshape(rows - 1, cols, 4)
    quads = q[: rows - 1 - tri_rows].reshape(-1, 4)
    tq = q[rows - 1 - tri_rows:].reshape(-1, 4)
    tris = np.concatenate([tq[:, [0, 1, 2]], tq[:, [0, 2, 3]]]) if len(tq) else np.zeros((0, 3), int)
    ref = np.concatenate([tris, quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return P, tris, quads, ref


def _area(v, t):
    return 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1).sum()


def _canon(t):
    """Triangles as a set, each rotated to start at its smallest index (orientation kept)."""
    k = np.argmin(t, axis=1)
    rolled = np.stack([t[np.arange(len(t)), (k + s) % 3] for s in range(3)], 1)
    return {tuple(r) for r in rolled}


def assert_same_surface(mesh: SurfaceMesh, P, ref, tol):
    """Same vertex set (within tol x extent), the same oriented triangles, area within tol."""
    ext = np.linalg.norm(np.ptp(P, axis=0))
    assert mesh.vertices.shape == (len(P), 3) and mesh.vertices.dtype == np.float64
    d, idx = cKDTree(P).query(mesh.vertices)
    assert d.max() <= tol * ext, d.max() / ext
    assert len(np.unique(idx)) == len(P)
    assert _canon(idx[mesh.triangles]) == _canon(ref)
    assert mesh.area() == pytest.approx(_area(P, ref), rel=tol)


# float64 formats come back bit-exact; meshio's Nastran writer keeps 12 significant digits, our
# fixed LS-DYNA writer 10 (columns of 16), meshio's STL writer float32 (binary) -> 1e-6
TOL = {".inp": 1e-12, ".bdf": 1e-12, ".vtk": 1e-12, ".vtu": 1e-12, ".msh": 1e-12, ".obj": 1e-12,
       ".ply": 1e-12, ".stl": 1e-6}


def _write_meshio(path, P, tris, quads):
    cells = [("triangle", tris), ("quad", quads)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if path.suffix == ".stl":
            ref = np.concatenate([tris, quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
            meshio.write(path, meshio.Mesh(P, [("triangle", ref)]), binary=True)
        elif path.suffix == ".msh":
            meshio.write(path, meshio.Mesh(P, cells), file_format="gmsh22")
        else:
            meshio.write(path, meshio.Mesh(P, cells))


@pytest.mark.parametrize("suffix", list(TOL))
def test_meshio_formats_read_back(tmp_path, suffix):
    P, tris, quads, ref = _cap()
    f = tmp_path / f"canopy{suffix}"
    _write_meshio(f, P, tris, quads)
    m = read_fea_mesh(f)
    assert m.source == f and m.units == "m"
    assert_same_surface(m, P, ref, TOL[suffix])


def _transform(P):
    a, b, s = np.radians(20), np.radians(35), 1.7
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    return s * P @ (rz @ rx).T + np.array([3.0, -2.0, 40.0])


@pytest.mark.parametrize("suffix", [".vtu", ".inp", ".ply", ".k"])
def test_offset_scaled_tilted_copy(tmp_path, suffix):
    P, tris, quads, ref = _cap()
    Q = _transform(P)
    f = tmp_path / f"moved{suffix}"
    if suffix == ".k":
        write_lsdyna_deck(f, np.arange(len(Q)) + 1, Q, shells=np.concatenate(
            [np.column_stack([tris, tris[:, 2]]), quads]) + 1)
        tol = 1e-9
    else:
        _write_meshio(f, Q, tris, quads)
        tol = 1e-12
    m = read_fea_mesh(f)
    assert_same_surface(m, Q, ref, tol)
    assert m.area() == pytest.approx(1.7 ** 2 * _area(P, ref), rel=max(tol, 1e-12))


def _deck_shells(tris, quads, ids):
    return ids[np.concatenate([np.column_stack([tris, tris[:, 2]]), quads])]


@pytest.mark.parametrize("free", [False, True])
def test_lsdyna_fixed_and_comma_decks(tmp_path, free):
    P, tris, quads, ref = _cap()
    ids = 1000 + 7 * np.arange(len(P))[::-1]              # sparse, descending ids
    f = tmp_path / "canopy.k"
    write_lsdyna_deck(f, ids, P, shells=_deck_shells(tris, quads, ids), free_format=free)
    m = read_fea_mesh(f)
    assert_same_surface(m, P, ref, 1e-15 if free else 1e-9)
    assert m.info["format"] == "lsdyna" and m.info["shells"] == len(tris) + len(quads)


def test_lsdyna_i10_format_comments_include_and_skipped_beams(tmp_path):
    P, tris, quads, ref = _cap()
    ids = np.arange(len(P)) + 1
    (tmp_path / "sub").mkdir()
    with open(tmp_path / "sub" / "nodes.k", "w") as f:
        f.write("*KEYWORD\n$ nodes in i10 format\n*NODE %\n")
        for i, p in zip(ids, P):
            f.write(f"{i:10d}{p[0]:16.9e}{p[1]:16.9e}{p[2]:16.9e}       0       0\n")
        f.write("*END\nthis line after *END is ignored\n")
    sh = _deck_shells(tris, quads, ids)
    with open(tmp_path / "main.key", "w") as f:
        f.write("*KEYWORD\n*TITLE\nmy canopy *NODE in a title\n*INCLUDE\nsub/nodes.k\n")
        f.write("*PART\npart\n         1         1\n*ELEMENT_SHELL_THICKNESS\n")
        for e, row in enumerate(sh, 1):
            f.write(f"{e:8d}{1:8d}" + "".join(f"{n:8d}" for n in row) + "\n")
            f.write(f"{0.001:16.6e}{0.001:16.6e}{0.001:16.6e}{0.001:16.6e}\n")
        f.write("$ suspension lines\n*ELEMENT_BEAM\n       1       2       1       2\n\n*END\n")
    m = read_fea_mesh(tmp_path / "main.key")
    assert_same_surface(m, P, ref, 1e-9)
    assert m.info["skipped"] == {"ELEMENT_BEAM": 1}
    assert len(m.info["files"]) == 2


def test_units_on_import(tmp_path):
    P, tris, quads, ref = _cap()
    ids = np.arange(len(P)) + 1
    write_lsdyna_deck(tmp_path / "mm.k", ids, P * 1000, shells=_deck_shells(tris, quads, ids))
    m = read_fea_mesh(tmp_path / "mm.k", units="mm")
    assert m.units == "mm"
    assert_same_surface(m, P, ref, 1e-9)
    _write_meshio(tmp_path / "in.vtu", P / 0.0254, tris, quads)
    assert_same_surface(read_fea_mesh(tmp_path / "in.vtu", units="in"), P, ref, 1e-12)
    # the mm deck read as metres is 10 km across: refused, with the unit that fits
    with pytest.raises(InputError, match=r"units.*mm") as e:
        read_fea_mesh(tmp_path / "mm.k")
    assert "mm.k" in str(e.value)
    with pytest.raises(InputError, match="unknown length unit 'ft'"):
        read_fea_mesh(tmp_path / "mm.k", units="ft")


def _hex_layer(P, quads, t=0.05):
    """A solid layer under the cap (quads only): inner nodes moved t towards the sphere centre."""
    c = np.array([0, 0, 20.0])
    inner = c + (P - c) * (1 - t / np.linalg.norm(P - c, axis=1, keepdims=True))
    n = len(P)
    hexes = np.column_stack([quads + n, quads])           # n1..n4 inner, n5..n8 outer
    return np.concatenate([P, inner]), hexes, c


def _closed_and_volume(v, t):
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    fwd = {tuple(x) for x in e}
    assert len(fwd) == len(e) and all((b, a) in fwd for a, b in fwd), "not a closed oriented surface"
    return np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() / 6


@pytest.mark.parametrize("suffix", [".vtu", ".k"])
def test_solid_layer_reduces_to_outward_boundary(tmp_path, suffix):
    P, _, quads, _ = _cap(tri_rows=0)
    V, hexes, c = _hex_layer(P, quads)
    f = tmp_path / f"solid{suffix}"
    if suffix == ".k":
        write_lsdyna_deck(f, np.arange(len(V)) + 1, V, solids=hexes + 1, free_format=True)
    else:
        meshio.write(f, meshio.Mesh(V, [("hexahedron", hexes)]))
    m = read_fea_mesh(f)
    vol = _closed_and_volume(m.vertices, m.triangles)
    assert vol > 0                                           # outward everywhere
    d, idx = cKDTree(V).query(m.vertices)
    assert d.max() < 1e-12 and len(idx) == len(V)
    outer = (idx[m.triangles] < len(P)).all(1)
    inner = (idx[m.triangles] >= len(P)).all(1)
    ref = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    assert _canon(idx[m.triangles[outer]]) == _canon(ref)   # the outer surface, as exported
    cen = m.vertices[m.triangles].mean(1) - c
    fn = m.face_normals()
    assert (np.einsum("ij,ij->i", fn[outer], cen[outer]) > 0).all()
    assert (np.einsum("ij,ij->i", fn[inner], cen[inner]) < 0).all()
    # the rest: the rims at the vent and the skirt, 2 x cols quads
    assert (~outer & ~inner).sum() == 2 * 2 * 16


def _one_cell_cases():
    a, b, c, d, e, f = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1.0]])
    return {"tet": (np.array([a, b, c, d]), ("tetra", [0, 1, 2, 3]), [0, 1, 2, 3, 3, 3, 3, 3], 1 / 6, 4),
            "wedge": (np.array([a, b, c, d, e, f]), ("wedge", [0, 1, 2, 3, 4, 5]),
                      [0, 1, 4, 3, 2, 2, 5, 5], 0.5, 8),
            "pyramid": (np.array([a, b, [1, 1, 0], c, [0.5, 0.5, 1]]), ("pyramid", [0, 1, 2, 3, 4]),
                        [0, 1, 2, 3, 4, 4, 4, 4], 1 / 3, 6)}


@pytest.mark.parametrize("case", ["tet", "wedge", "pyramid"])
def test_single_solid_cells_meshio_and_lsdyna_degenerate(tmp_path, case):
    pts, (ctype, cell), dyna, volume, n_tri = _one_cell_cases()[case]
    for cell_order in (cell, cell[::-1] if ctype == "tetra" else cell):   # inverted tet too
        v, t, _ = surface_from_cells(pts, [(ctype, np.array([cell_order]))])
        assert len(t) == n_tri and _closed_and_volume(v, t) == pytest.approx(volume)
    f = tmp_path / f"{case}.k"
    write_lsdyna_deck(f, np.arange(len(pts)) + 1, pts, solids=np.array([dyna]) + 1)
    m = read_fea_mesh(f)
    assert len(m.triangles) == n_tri
    assert _closed_and_volume(m.vertices, m.triangles) == pytest.approx(volume, rel=1e-9)


def test_revolved_profile_hemisphere(tmp_path):
    Rh, n_prof, n_az = 2.0, 60, 120
    phi = np.linspace(0, np.pi / 2, n_prof + 1)
    v, t = revolve_profile(Rh * np.sin(phi), Rh * np.cos(phi), n_az)
    m = SurfaceMesh(v, t)
    # inscribed polyhedron: relative area deficit ~ (dphi^2 + dtheta^2) / 12 to leading order
    bound = ((np.pi / 2 / n_prof) ** 2 + (2 * np.pi / n_az) ** 2) / 12
    rel = 1 - m.area() / (2 * np.pi * Rh ** 2)
    assert 0 < rel < 1.5 * bound
    assert len(v) == 1 + n_prof * n_az                       # one apex vertex: closed crown
    assert (np.einsum("ij,ij->i", m.face_normals(), v[t].mean(1)) > 0).all()   # outward
    csv = tmp_path / "profile.csv"
    csv.write_text("# hemisphere, mm\nr,z\n" + "".join(f"{r},{z}\n" for r, z in
                                                       zip(1000 * Rh * np.sin(phi), 1000 * Rh * np.cos(phi))))
    m2 = read_fea_mesh(csv, units="mm")
    assert m2.area() == pytest.approx(m.area() * 0 + _area(*revolve_profile(
        Rh * np.sin(phi), Rh * np.cos(phi), 72)), rel=1e-12)
    m3 = read_profile_csv(csv, units="mm", n_azimuth=n_az)
    assert np.allclose(m3.vertices, v, atol=1e-12)
    bad = tmp_path / "bad.csv"
    bad.write_text("r,z\n1,0\n-1,1\n")
    with pytest.raises(InputError, match="negative radii") as e:
        read_fea_mesh(bad)
    assert "bad.csv" in str(e.value)


def test_series_folder_and_pvd(tmp_path):
    P, tris, quads, ref = _cap()
    folder = tmp_path / "steps"
    folder.mkdir()
    for k in (10, 2, 1):
        _write_meshio(folder / f"step_{k}.vtu", P * (1 + 0.01 * k), tris, quads)
    steps = read_fea_series(folder)
    assert [s for s, _ in steps] == [1, 2, 10]
    got = list(iter_fea_series(folder))
    assert got[2][1].area() == pytest.approx(1.1 ** 2 * _area(P, ref), rel=1e-12)
    pvd = folder / "run.pvd"
    pvd.write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n'
                   '<DataSet timestep="0.5" part="0" file="step_10.vtu"/>\n'
                   '<DataSet timestep="0.25" part="0" file="step_2.vtu"/>\n</Collection>\n</VTKFile>\n')
    assert read_fea_series(pvd) == [(0.25, folder / "step_2.vtu"), (0.5, folder / "step_10.vtu")]
    # one step exported in mm among metre steps: refused
    _write_meshio(folder / "step_2.vtu", P * 1000, tris, quads)
    with pytest.raises(InputError, match="mixed units"):
        list(iter_fea_series(folder, extent_limits=None))


# ------------------------------------------------------------------ bad input

def _small_deck(tmp_path, node_lines, elem_lines, kw="*ELEMENT_SHELL"):
    f = tmp_path / "bad.k"
    f.write_text("*KEYWORD\n*NODE\n" + "".join(node_lines) + f"{kw}\n" + "".join(elem_lines) + "*END\n")
    return f


NODES = [f"{i:8d}{x:16.9e}{y:16.9e}{0.0:16.9e}\n" for i, (x, y) in
         enumerate([(0, 0), (1, 0), (1, 1), (0, 1)], 1)]
SHELL = ["       1       1       1       2       3       4\n"]


def _raises(f, match, **kw):
    with pytest.raises(InputError, match=match) as e:
        read_fea_mesh(f, **kw)
    assert f.name in str(e.value)
    return str(e.value)


def test_bad_inputs(tmp_path):
    for suffix in (".k", ".vtu", ".stl", ".csv"):
        empty = tmp_path / f"empty{suffix}"
        empty.write_text("")
        _raises(empty, "empty")
    _raises(tmp_path / "missing.k", "not found")
    # a deck cut short in the middle of a node card
    f = _small_deck(tmp_path, NODES[:3] + [NODES[3][:30] + "\n"], [])
    assert "truncated" in _raises(f, "truncated: field Z") and "line 6" in _raises(f, "line")
    f.write_text("*KEYWORD\n*NODE\n" + "".join(NODES) + "*ELEMENT_SHELL\n       1       1       1")
    _raises(f, "truncated: field N2")
    f = _small_deck(tmp_path, NODES, ["       1       1       1       2       3       9\n"])
    msg = _raises(f, "element 1 references node 9")
    f = _small_deck(tmp_path, NODES, SHELL, kw="*ELEMENT_FOO")
    _raises(f, r"unsupported element keyword \*ELEMENT_FOO")
    f = _small_deck(tmp_path, NODES, SHELL, kw="*ELEMENT_SHELL_COMPOSITE")
    _raises(f, "option COMPOSITE is not supported")
    f = _small_deck(tmp_path, NODES, ["       1       1       1       2\n"], kw="*ELEMENT_BEAM")
    _raises(f, r"no \*ELEMENT_SHELL or \*ELEMENT_SOLID.*ELEMENT_BEAM")
    f = _small_deck(tmp_path, NODES + NODES[:1], SHELL)
    _raises(f, "node id 1 is defined more than once")
    f = _small_deck(tmp_path, [NODES[0][:8] + "  1.0000000x0e+00" + NODES[0][24:]], SHELL)
    _raises(f, "not a number")
    f.write_text("just some text\nwithout keywords\n")
    _raises(f, "no keywords")
    f = _small_deck(tmp_path, NODES, SHELL)
    _raises(f, "unknown length unit", units="km")
    assert msg
    # truncated / garbled meshio files, unknown cell types, lines only
    P, tris, quads, _ = _cap()
    good = tmp_path / "c.vtu"
    _write_meshio(good, P, tris, quads)
    cut = tmp_path / "cut.vtu"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    _raises(cut, "could not read it as vtu")
    lines = tmp_path / "lines.vtk"
    meshio.write(lines, meshio.Mesh(P, [("line", np.array([[0, 1], [1, 2]]))]))
    _raises(lines, "no surface or solid cells; skipped line")
    with pytest.raises(InputError, match="unsupported cell type 'polyhedron8'") as e:
        surface_from_cells(P, [("polyhedron8", np.zeros((1, 8), int))], path="x.vtu")
    assert "x.vtu" in str(e.value)
    odd = tmp_path / "c.xyz"
    odd.write_text("1 2 3\n")
    _raises(odd, "unsupported file type")


def test_streaming_chunk_boundaries_and_bench(tmp_path, monkeypatch, capsys):
    """Tiny read pieces and card batches (lines and multi-card elements cut across pieces)
    give the same result; the benchmark runs on a small deck."""
    from chutescope.core.meshes import lsdyna_deck
    from chutescope.core.bench.fea_read_bench import main_bench
    P, tris, quads, ref = _cap()
    ids = np.arange(len(P)) + 1
    f = tmp_path / "c.k"
    write_lsdyna_deck(f, ids, P, shells=_deck_shells(tris, quads, ids))
    text = f.read_text().replace("*ELEMENT_SHELL\n", "*ELEMENT_SHELL_BETA\n")
    lines = text.splitlines(keepends=True)
    k = lines.index("*ELEMENT_SHELL_BETA\n")
    text = "".join(lines[:k + 1] + [ln + f"{0.0:16.6e}\r\n" for ln in lines[k + 1:-1]] + lines[-1:])
    f.write_text(text.replace("*NODE\n", "*NODE\n$ comment\n\n   \n"))
    monkeypatch.setattr(lsdyna_deck, "CHUNK", 7)
    monkeypatch.setattr(lsdyna_deck, "READ_BYTES", 97)
    assert_same_surface(read_fea_mesh(f), P, ref, 1e-9)
    monkeypatch.undo()
    assert main_bench(["--nodes", "3000"]) == 0
    out = capsys.readouterr().out
    assert "deck parse" in out and "vtu meshio read" in out and "peak traced MB" in out
