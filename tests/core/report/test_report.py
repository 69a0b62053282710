"""The take report and the product plots (core.report.take_report, core.products.plots.product_plots).

A small synthetic take (160x100, 6 frame slots, with truth) gets hand-written analysis files
in the layouts the jobs write: clouds (5 frame sets and one failure), a pose-correction
report, a vent track, and every data product (area with an invalid row, tilt, KLT and CPD
velocities, skirt contours, the profile with a reference, a user series, and a CSV of a later
job). The checks: every plot is written and shows data, missing or empty inputs are skipped
with a reason, the page parses, its images exist, every section is there, missing inputs say
"not run" with their command, text from files is escaped, and Debian's headless Chromium renders
the page without console messages, decodes every image and gives the first screen the way
tools/report_screenshot.py wrote docs/screenshots/report_first_screen.jpg.
"""
import base64
import csv
import html.parser
import importlib.util
import io
import json
import shutil
import sys
import tomllib
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pytest
import tomli_w

from chutescope.core.reconstruction.cloud_store import Cloud, FrameClouds, write_failure, write_frame_clouds
from chutescope.core.products.plots.base import Plots
from chutescope.core.products.plots.product_plots import plot_products
from chutescope.core.products.plots.reconstruction import plot_reconstruction_stats, reconstruction_stats
from chutescope.core.report.format import fmt
from chutescope.core.report.take_report import report_context, write_report
from chutescope.core.synth.uplook import make_uplook_take
from chutescope.core.geometry.rig_io import load_rig
from chutescope.core.tracking.track_files import TRACK_2D_COLUMNS, TRACK_COLUMNS

ROOT = Path(__file__).resolve().parents[3]
EVIL_NAME = 'drop <script>alert("x")</script> & "7"'
EXPECTED_PLOTS = {"area", "area_error", "tilt", "area_tilt", "velocity", "skirt_contours", "skirt", "profile",
                  "series_load", "vent_track", "other_ground_diameter"}


# ---- the fake take ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def base_take(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("report") / "take"
    make_uplook_take(root, width=160, height=100, n_frames=6, seed=3)
    return root


def _copy(base: Path, dest: Path) -> Path:
    shutil.copytree(base, dest, symlinks=True)
    return dest


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _write(path: Path, header: str, rows) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + "\n" + "".join(",".join(str(v) for v in r) + "\n" for r in rows))


def _write_clouds(take: Path, frames=range(5), failed=(5,)) -> None:
    rng = np.random.default_rng(0)
    clouds_dir = take / "analysis" / "clouds"
    for k in frames:
        clouds = {}
        for kind, n in (("pairwise", 300 + 20 * k), ("triplet", 40 + 5 * k)):
            clouds[kind] = Cloud(xyz=rng.normal([0, 0, 50], 3, (n, 3)), reproj_px=rng.uniform(0.05, 0.4, n),
                                 n_views=np.full(n, 2 if kind == "pairwise" else 3), cameras=np.full(n, 7),
                                 intensity=rng.uniform(0, 1, n), depth_m=np.full(n, 50.0),
                                 angle_deg=np.full(n, 0.5))
        meta = {"cameras_used": ["cam1", "cam2", "cam3"], "n_features": {"cam1": 500, "cam2": 480, "cam3": 510},
                "n_matches": {"cam1-cam2": 200}, "n_tracks": 50, "time_s": k / 250.0,
                "pairwise": {"triangulated": 400, "kept": 300}, "triplet": {"triangulated": 60, "kept": 40}}
        write_frame_clouds(clouds_dir, FrameClouds(frame=k, clouds=clouds, meta=meta))
    for k in failed:
        write_failure(clouds_dir, k, "only 1 camera(s) have this frame set <cam2: dropped>")
    (take / "analysis" / "reconstruct_run.json").write_text(json.dumps({
        "frames_done": len(frames), "frames_skipped": 0, "frames_failed": [[k, "x"] for k in failed],
        "seconds": 3.5, "pose_correction": {"status": "computed"}, "rig": "rig_corrected.toml", "flat_field": False,
        "config": {"options": {"match": {"gate_px": 2.0, "depth_range_m": [5, 1000]},
                               "clean": {"max_reproj_px": 0.5}}}}))
    pose = take / "analysis" / "pose_correction"
    pose.mkdir(parents=True, exist_ok=True)
    (pose / "report.json").write_text(json.dumps({
        "corrections": [{"name": "cam1", "pitch_deg": 0, "yaw_deg": 0, "roll_deg": 0, "angle_deg": 0,
                         "reference": True},
                        {"name": "cam2", "pitch_deg": -0.12, "yaw_deg": 0.22, "roll_deg": 0.28, "angle_deg": 0.37},
                        {"name": "cam3", "pitch_deg": 0.2, "yaw_deg": 0.13, "roll_deg": 0.21, "angle_deg": 0.32}],
        "rms_before_px": 3.1, "rms_after_px": 0.35, "median_before_px": 3.0, "median_after_px": 0.2,
        "n_triplets_used": 380, "n_triplets_available": 397, "n_frames": 2, "converged": True,
        "std_deg": [], "notes": ["a pose note"]}))


def _write_vent(take: Path) -> None:
    truth = _rows(take / "truth" / "vent.csv")
    rows = []
    for r in truth:
        k = int(r["frame"])
        x, y, z = (float(r[c]) for c in "xyz")
        if k == 2:
            rows.append([k, r["time_s"], "", "", "", "", "", "", "", 1, "one view"])
        else:
            rows.append([k, r["time_s"], x + 0.01, y, z + 0.3 * (-1) ** k, x, y, z, 0.05, 3, "ok"])
    _write(take / "analysis" / "tracks" / "vent.csv", ",".join(TRACK_COLUMNS), rows)
    rig = load_rig(take / "truth" / "cameras_true.toml")
    rows2d = []
    for r in truth:
        k = int(r["frame"])
        X = np.array([[float(r[c]) for c in "xyz"]])
        for i, cam in enumerate(rig):
            u, v = cam.project(X)[0] + 0.1 * (-1) ** (k + i)
            ok = k != 2 or i == 0
            rows2d.append([k, r["time_s"], cam.name, k, f"{u:.4f}", f"{v:.4f}", 0.8, 0.05 if ok else "",
                           "ok" if ok else "low score"])
    _write(take / "analysis" / "tracks" / "vent_2d.csv", ",".join(TRACK_2D_COLUMNS), rows2d)
    (take / "analysis" / "tracks" / "vent_summary.json").write_text(json.dumps({
        "target": "vent", "status": "done", "frame_sets": 6, "start_frame": 0, "frames_ok": 5,
        "frames_rejected_fraction": 1 / 6, "views_rejected_fraction": {"cam1": 0.0, "cam2": 0.2, "cam3": 0.0},
        "counts": {"frames": {"ok": 5, "one view": 1}, "cameras": {"cam1": {"ok": 5}, "cam2": {"ok": 4}}},
        "template_radius_px": {"cam1": 3.1, "cam2": 3.0, "cam3": 3.2}, "median_score": {"cam1": 0.7},
        "median_reproj_px": 0.05, "rig": "calibration.toml", "flat_field": False, "tilt_pivot": [0, 0.3, 0],
        "notes": ["vent note with <b>markup</b>"]}))


def _write_products(take: Path) -> Path:
    p = take / "analysis" / "products"
    area_t = _rows(take / "truth" / "area.csv")
    motion = _rows(take / "truth" / "motion.csv")
    rows = []
    for r in area_t:
        k, a = int(r["frame"]), float(r["area_m2"])
        if k == 3:
            rows.append([k, r["time_s"], "", "", "", "", "", 40, 0, "", "", "too few boundary points"])
        else:
            rows.append([k, r["time_s"], a + 0.3, a * 1.03, 0.8, a * 0.98, "nan" if k == 1 else 0.9, 900, 60,
                         a / 358, a * 1.001, "ok"])
    _write(p / "area.csv", "frame,time_s,area_m2,area_hull_m2,sigma_m2,area_tight_m2,sigma_mc_m2,n_points,"
                           "n_boundary,area_normalized,area_smooth_m2,status", rows)
    _write(p / "tilt.csv", "frame,time_s,tilt_deg,azimuth_deg",
           [[int(m["frame"]), m["time_s"], float(m["tilt_deg"]) + 0.02, 170 + 5 * int(m["frame"])] for m in motion])
    for name, scale in (("klt", 1.0), ("cpd", 1.1)):
        _write(p / f"velocity_{name}.csv", "frame,time_s,n_points,median_speed_m_s,p95_speed_m_s,mean_vx_m_s,"
                                           "mean_vy_m_s,median_speed_rel_m_s",
               [[k, k / 250, 100, scale * (10 + k), scale * (20 + k), 1 + k, -2, "" if k == 2 else 2 + 0.1 * k]
                for k in range(1, 6)])
    skirt_rows = []
    for k in range(6):
        ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
        rad = 6.5 + 0.1 * k
        pts = np.stack([rad * np.cos(ang) + 0.05 * k, rad * np.sin(ang), 45 + 0.2 * np.sin(3 * ang)], 1)
        if k % 2 == 0:
            _write(p / "skirt" / f"frame_{k:06d}.csv", "x,y,z", [[f"{v:.4f}" for v in q] for q in pts])
        skirt_rows.append([k, k / 250, 2 * rad, rad, 5.5 + 0.05 * k, 0.14, 40, 0.9])
    _write(p / "skirt.csv", "frame,time_s,diameter_m,mean_radius_m,height_m,rms_m,n_points,coverage", skirt_rows)
    r = np.linspace(0.25, 7.25, 15)
    z = np.linspace(0.1, 6.1, 13)
    prof = []
    for ri in r:
        zc = 6 - 0.08 * ri ** 2
        d = np.exp(-0.5 * ((z - zc) / 0.4) ** 2)
        prof += [[f"{ri:.3f}", f"{zj:.3f}", f"{dj / d.max():.4f}"] for zj, dj in zip(z, d)]
    _write(p / "profile.csv", "r_m,z_m,density", prof)
    _write(p / "profile_reference.csv", "r,z", [[ri, 6 - 0.08 * ri ** 2 + 0.1] for ri in r[::3]])
    _write(p / "series" / "load.csv", "time_s,value", [[t / 1000, 1e5 * (1 + 0.1 * np.sin(t / 5))]
                                                       for t in range(0, 24)])
    _write(p / "ground_diameter.csv", "frame,time_s,diameter_m,distance_m",
           [[k, k / 250, 15 + 0.1 * k, 1000 - k] for k in range(6)])
    (p / "products_summary.json").write_text(json.dumps({
        "take": "t", "frames": list(range(6)),
        "products": {"area": {"file": "area.csv", "frames_ok": 5}, "tilt": {"file": "tilt.csv", "frames_ok": 6},
                     "ground": {"file": "ground_diameter.csv", "frames_ok": 6, "camera": "<ground-1>"}},
        "truth": {"area": {"rms_m2": 0.31, "n": 5}, "tilt": {"rms_deg": 0.02}},
        "notes": ["product note <i>&amp; raw</i>"]}))
    return p


@pytest.fixture(scope="module")
def full_take(base_take, tmp_path_factory) -> Path:
    take = _copy(base_take, tmp_path_factory.mktemp("full") / "take")
    _write_clouds(take)
    _write_vent(take)
    _write_products(take)
    doc = tomllib.loads((take / "take.toml").read_text())
    doc["take"]["name"] = EVIL_NAME
    (take / "take.toml").write_text(tomli_w.dumps(doc))
    return take


@pytest.fixture(scope="module")
def full_report(full_take) -> Path:
    return write_report(full_take)


# ---- image checks ---------------------------------------------------------------------------
def _rgb(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB")).astype(int)


def _data_pixels(img: np.ndarray) -> int:
    """Pixels of saturated colour: the data (lines, bands, colour maps). Axes, ticks, text
    and grid are black, grey or white, so an empty plot has none."""
    return int(((img.max(axis=2) - img.min(axis=2)) > 80).sum())


def _empty_plot_png(path: Path) -> Path:
    """The frame of a plot with the same labels and no data, for comparison."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.4), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.set_xlabel("time (s)")
    ax.set_ylabel("projected area (m²)")
    ax.set_title("Projected area")
    ax.grid(True, alpha=0.3)
    fig.savefig(path)
    return path


# ---- plots --------------------------------------------------------------------------------
def test_every_product_gets_a_plot_that_shows_its_data(full_take, tmp_path):
    products = full_take / "analysis" / "products"
    plots = plot_products(products, truth_dir=full_take / "truth")
    assert isinstance(plots, Plots) and isinstance(plots, list)
    assert set(plots.written) == EXPECTED_PLOTS, plots.skipped
    assert not plots.skipped
    empty = _data_pixels(_rgb(_empty_plot_png(tmp_path / "empty.png")))
    assert empty < 20
    for name, path in plots.written.items():
        assert path.parent == products / "plots" and path.suffix == ".png" and path in plots
        img = _rgb(path)
        assert img.shape[0] > 200 and img.shape[1] > 400
        assert img.std() > 20, f"{name} looks blank"
        assert _data_pixels(img) > 300, f"{name} shows no data ({_data_pixels(img)} coloured pixels)"


def test_reconstruction_stats_and_plot(full_take, tmp_path):
    stats = reconstruction_stats(full_take / "analysis" / "clouds")
    assert [r["frame"] for r in stats] == [0, 1, 2, 3, 4, 5]
    assert stats[0]["status"] == "ok" and stats[0]["pairwise_points"] == 300 and stats[4]["triplet_points"] == 60
    assert 0.05 < stats[0]["pairwise_reproj_px"] < 0.4
    assert stats[5]["status"].startswith("only 1 camera")
    out = plot_reconstruction_stats(full_take / "analysis" / "clouds", tmp_path / "r.png")
    assert out == tmp_path / "r.png" and _data_pixels(_rgb(out)) > 300
    assert plot_reconstruction_stats(tmp_path / "no_clouds", tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


def test_missing_empty_and_nan_inputs_are_skipped_with_a_reason(tmp_path):
    p = tmp_path / "analysis" / "products"
    _write(p / "area.csv", "frame,time_s,area_m2,area_hull_m2,sigma_m2,area_tight_m2,sigma_mc_m2,n_points,"
                           "n_boundary,area_normalized,status", [])                      # header only
    _write(p / "tilt.csv", "frame,time_s,tilt_deg,azimuth_deg", [[0, 0.0, "", ""], [1, 0.004, "nan", "x"]])
    _write(p / "velocity_klt.csv", "frame,time_s,n_points,median_speed_m_s", [[0, 0.0, 5, "inf"]])
    _write(p / "skirt.csv", "frame,time_s,diameter_m", [[0, 0.0, 13.0], [1, 0.004, ""]])   # one valid row
    (p / "skirt").mkdir()
    _write(p / "skirt" / "frame_000000.csv", "x,y,z", [[1, 2, ""]])
    _write(p / "profile.csv", "r_m,z_m,density", [["", 1, 1]])
    _write(p / "series" / "load.csv", "time_s,value", [])
    (p / "weird.csv").write_text("no,numbers\nfoo,bar\n")
    plots = plot_products(p)
    assert set(plots.written) == {"skirt"}, plots.written
    why = plots.skipped
    assert "no row with an area" in why["area"]
    assert "no row with a tilt" in why["tilt"]
    assert "needs area.csv and tilt.csv" not in why["area_tilt"] and "no frame has both" in why["area_tilt"]
    assert "no speed values" in why["velocity"]
    assert "no points" in why["skirt_contours"]
    assert "no finite" in why["profile"]
    assert "series/load.csv" in why["series_load"]
    assert "tracks/vent.csv is missing" == why["vent_track"]
    assert "other_weird" in why
    assert _data_pixels(_rgb(plots.written["skirt"])) > 0
    # a folder with nothing at all
    nothing = plot_products(tmp_path / "nowhere")
    assert list(nothing) == [] and nothing.skipped["area"] == "area.csv is missing"


# ---- the page ----------------------------------------------------------------------------
class _Page(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.ids, self.text, self.stack = [], set(), [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src"))
        if "id" in a:
            self.ids.add(a["id"])

    def handle_data(self, data):
        self.text.append(data)


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    page.close()
    page.all_text = " ".join(" ".join(page.text).split())
    return page


SECTIONS = {"take", "timebase", "calibration", "reconstruction", "vent", "products", "truth", "notes"}


def test_report_has_every_section_its_images_and_escapes_file_text(full_take, full_report):
    out = full_report
    assert out == full_take / "analysis" / "report.html"
    raw = out.read_text(encoding="utf-8")
    page = _parse(out)
    assert SECTIONS <= page.ids
    assert {f"product-{k}" for k in ("area", "tilt", "velocity", "skirt", "profile", "series", "other")} <= page.ids
    # images: relative paths to files that exist, every product plot and the reconstruction plot among them
    assert page.imgs
    srcs = set()
    for src in page.imgs:
        assert src and not src.startswith(("/", "file:", "data:", "http")), src
        assert (out.parent / unquote(src)).is_file(), src
        srcs.add(Path(unquote(src)).stem)
    assert EXPECTED_PLOTS | {"reconstruction"} <= srcs
    # escaping: the take name, notes and product fields are text, never markup
    assert "<script>" not in raw and "&lt;script&gt;" in raw
    assert EVIL_NAME in page.all_text
    assert "<b>markup</b>" not in raw and "vent note with <b>markup</b>" in page.all_text
    assert "product note <i>&amp; raw</i>" in page.all_text
    assert "&lt;ground-1&gt;" in raw
    text = page.all_text
    for figure in ("cam1", "160 × 100", "frame sets reconstructed", "5 of 6", "only 1 camera(s)",
                   "3.100 → 0.350 px", "rms_m2", "dropped frames recovered", "Vent track against the synthetic truth",
                   "calibration drift", "frame sets without an area 1 (too few boundary points)", "a pose note",
                   "Area error per frame set against truth/area.csv"):
        assert figure in text, figure
    assert "not run" not in text.lower().replace("bin/chutescope", "")   # everything was run here
    assert "Could not be read" not in text


def test_missing_inputs_say_not_run_with_the_command(base_take, tmp_path):
    take = _copy(base_take, tmp_path / "bare take")          # a space: the commands quote the path
    out = write_report(take)
    page = _parse(out)
    assert SECTIONS <= page.ids
    text = page.all_text
    quoted = f"'{take}'"
    for cmd in (f"bin/chutescope reconstruct {quoted}", f"bin/chutescope track {quoted}",
                f"bin/chutescope products {quoted}"):
        assert cmd in text, cmd
    assert text.count("Not run.") >= 3
    assert page.imgs == []
    assert "reprojection error not known" in text.lower()
    assert "dropped frames recovered" in text          # the time base is checked against the truth anyway
    ctx = report_context(take, make_plots=False)
    status = {s["anchor"]: s["status"] for s in ctx["sections"]}
    assert status == {"take": "ok", "timebase": "ok", "calibration": "ok", "reconstruction": "not run",
                      "vent": "not run", "products": "not run", "truth": "ok"}
    # products present but some missing: those say not run, the others are shown
    p = take / "analysis" / "products"
    _write(p / "tilt.csv", "frame,time_s,tilt_deg,azimuth_deg", [[0, 0.0, 2.0, 10.0], [1, 0.004, 2.1, 12.0]])
    (p / "plots").mkdir()
    shutil.copy(_empty_plot_png(tmp_path / "e.png"), p / "plots" / "area.png")        # stale: no area.csv now
    shutil.copy(tmp_path / "e.png", p / "plots" / "ground_view.png")                  # drawn by another job
    page = _parse(write_report(take))
    assert not (p / "plots" / "area.png").exists()
    items = {i["key"]: i for i in next(s for s in report_context(take, make_plots=False)["sections"]
                                        if s["anchor"] == "products")["items"]}
    assert items["tilt"]["status"] == "ok" and items["area"]["status"] == "not run"
    assert items["area"]["command"] == f"bin/chutescope products {quoted}"
    assert [Path(unquote(s)).name for s in page.imgs] == ["tilt.png", "ground_view.png"]
    assert "Other products" in page.all_text


def test_a_folder_without_a_take_still_gets_a_report(tmp_path):
    folder = tmp_path / "not a take"
    folder.mkdir()
    out = write_report(folder)
    text = _parse(out).all_text
    assert out == folder / "analysis" / "report.html"
    assert "the take cannot be loaded" in text and "no take.toml here" in text
    assert "Not run." in text


def test_an_unreadable_time_base_is_reported_not_raised(base_take, tmp_path):
    take = _copy(base_take, tmp_path / "take")
    stamps = take / "footage" / "cam2_timestamps.csv"
    stamps.write_text("frame,time_s\n0,0.0\n1,zero\n")
    ctx = report_context(take, make_plots=False)
    status = {s["anchor"]: s for s in ctx["sections"]}
    assert status["timebase"]["status"] == "error" and "line 3" in status["timebase"]["error"]
    assert status["take"]["status"] == "ok" and status["calibration"]["status"] == "ok"
    text = _parse(write_report(take)).all_text
    assert "Could not be read" in text and "line 3" in text


def test_numbers_are_formatted_for_tables():
    assert fmt(None) == "—" and fmt(float("nan")) == "—" and fmt(np.inf) == "—"
    assert fmt(3) == "3" and fmt(np.int64(7)) == "7" and fmt(1.23456, 2) == "1.23"
    assert fmt(2.5e-6, 3, "s") == "2.50e-06 s" and fmt(True) == "yes"


def _screenshots():
    """tools/report_screenshot.py, which runs Chromium for this test and writes docs/screenshots/."""
    spec = importlib.util.spec_from_file_location("report_screenshot", ROOT / "tools" / "report_screenshot.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return sys.modules[spec.name]


def _image_size(folder: Path, src: str) -> tuple[int, int]:
    """(width, height) of an <img> src as the file (or data: URI) says, after a full decode."""
    from PIL import Image

    if src.startswith("data:"):
        head, _, payload = src.partition(",")
        data = base64.b64decode(payload) if head.endswith(";base64") else unquote(payload).encode()
        source = io.BytesIO(data)
    else:
        assert not src.startswith(("/", "file:", "http")), src
        source = folder / unquote(src)
        assert source.is_file(), src
    with Image.open(source) as im:
        im.load()  # decodes every pixel: a truncated file raises here
        return im.size


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium is not installed (headless render check)")
def test_report_renders_in_headless_chromium(full_report, tmp_path):
    """report.html in Debian's headless Chromium: it renders without a console message or a script
    error, every image loads (the browser decodes it at the size the file has), the plots show in
    the picture, and tools/report_screenshot.py writes its first screen as it wrote the committed
    docs/screenshots/report_first_screen.jpg (of a demo-like take)."""
    from PIL import Image

    shots = _screenshots()
    out = full_report
    shot = tmp_path / "shot.png"
    proc = shots.screenshot(out, shot, (1280, 6000))
    assert shot.is_file(), proc.stderr[-2000:]
    assert shots.console_lines(proc.stderr) == []  # the page has no scripts: any message is an error
    img = _rgb(shot)
    assert img.shape[:2] == (6000, 1280)
    assert img.std() > 20
    # the plots are drawn in the page (their coloured lines and maps), not only the text
    assert _data_pixels(img) > 20000
    # every image, as the browser decoded it after the load event and as its file is
    probe = shots.probe(out)
    assert probe.errors == [] and probe.console == [], (probe.errors, probe.console)
    srcs = _parse(out).imgs
    assert len(srcs) >= len(EXPECTED_PLOTS) and [i["src"] for i in probe.images] == srcs
    for im in probe.images:
        assert im["src"] and im["complete"] and im["width"] > 0, im
        assert (im["width"], im["height"]) == _image_size(out.parent, im["src"]), im
    assert 'id="products"' in probe.dom and "&lt;script&gt;" in probe.dom
    # the first screen, as tools/report_screenshot.py writes it into docs/: the top of the page
    first = shots.first_screen(out, tmp_path / "first.jpg")
    with Image.open(first) as im:
        top = np.asarray(im.convert("RGB")).astype(int)
    assert top.shape[:2] == (800, 1280) and first.stat().st_size < shots.MAX_BYTES
    assert np.abs(top - img[:800]).mean() < 4  # JPEG's loss only
    docs = ROOT / "docs" / "screenshots" / "report_first_screen.jpg"
    assert docs == shots.DEFAULT_OUT and docs.stat().st_size < shots.MAX_BYTES
    with Image.open(docs) as im:
        assert im.size == (1280, 800)


# ---- condensed key figures, accuracy tables and their verdicts ----------------------------
TRUTH_BLOCK = {   # as core/synth/products_truth.py writes it (numbers of the 1280x800 synthetic take)
    "area": {"estimate": {"n": 100, "mean_percent": -0.055, "std_percent": 1.07, "max_abs_percent": 3.216,
                          "within_2_percent": 0.93},
             "hull": {"n": 100, "mean_percent": 2.77, "std_percent": 1.08, "max_abs_percent": 4.97,
                      "within_2_percent": 0.17},
             "smoothed": {"n": 100, "mean_percent": -0.066, "std_percent": 0.52, "max_abs_percent": 1.49,
                          "within_2_percent": 1.0},
             "worst_frames": [4, 2], "per_frame_error_percent": {"0": 0.5, "2": -2.5, "4": 3.216, "5": 1.0}},
    "tilt": {"n": 98, "rms_deg": 0.0051, "mean_deg": 0.0036, "max_abs_deg": 0.0117, "within_0.2_deg": 1.0},
    "velocity": {"klt": {"pairs": 93, "points": 19692, "rms_error_m_s": 0.82, "median_error_m_s": 0.43,
                         "true_median_speed_m_s": 7.117, "rel_rms_error_m_s": 0.99, "rel_median_speed_m_s": 3.45,
                         "rel_true_median_speed_m_s": 3.35,
                         "near_surface": {"pairs": 93, "points": 18100, "rms_error_m_s": 0.71, "median_error_m_s": 0.40,
                                          "true_median_speed_m_s": 7.12, "within_m": 0.5}},
                 "cpd": {"pairs": 95, "points": 19911, "rms_error_m_s": 185.85, "median_error_m_s": 85.3,
                         "true_median_speed_m_s": 7.13, "rel_rms_error_m_s": 185.88, "rel_median_speed_m_s": 85.16,
                         "rel_true_median_speed_m_s": 3.37}},
    "skirt": {"n": 98, "diameter_rms_error_m": 0.0462, "diameter_mean_error_m": 0.0319,
              "diameter_max_abs_error_m": 0.119},
}


def _with_summary(full_take: Path, dest: Path, truth=None, products=None) -> Path:
    take = _copy(full_take, dest)
    path = take / "analysis" / "products" / "products_summary.json"
    s = json.loads(path.read_text())
    if truth is not None:
        s["truth"] = truth
    if products is not None:
        s["products"].update(products)
    path.write_text(json.dumps(s))
    return take


def _section(ctx: dict, anchor: str) -> dict:
    return next(s for s in ctx["sections"] if s["anchor"] == anchor)


def test_target_verdict_follows_the_numbers():
    from chutescope.core.report.format import target_verdict

    assert target_verdict(100, 3.216, 0.93, 2.0) == "fail"
    assert target_verdict(100, 1.49, 1.0, 2.0) == "pass"
    assert target_verdict(100, 2.0, 1.0, 2.0) == "pass"              # on the limit: within
    assert target_verdict(98, 0.0117, None, 0.2) == "pass" and target_verdict(98, 0.21, None, 0.2) == "fail"
    assert target_verdict(5, None, 1.0, 2.0) == "pass" and target_verdict(5, None, 0.8, 2.0) == "fail"
    assert target_verdict(0, 0.1, 1.0, 2.0) == "n/a" and target_verdict(5, None, None, 2.0) == "n/a"
    assert target_verdict(5, float("nan"), None, 2.0) == "n/a"


def test_accuracy_tables_and_badges_come_from_the_truth_block(full_take, tmp_path):
    take = _with_summary(full_take, tmp_path / "take", truth=TRUTH_BLOCK)
    truth = _section(report_context(take, make_plots=False), "truth")
    verdicts = {v["label"]: v["verdict"] for v in truth["verdicts"]}
    assert verdicts == {"area, per frame (bias-corrected area)": "fail", "area, smoothed in time": "pass",
                        "tilt": "pass"}
    assert (truth["n_pass"], truth["n_judged"]) == (2, 3) and truth["status"] == "fail"
    tables = {t["title"]: t for t in truth["tables"]}
    assert set(tables) == {"Projected area", "Canopy tilt", "Surface velocities", "Skirt"}
    area = {r["label"]: r for r in tables["Projected area"]["rows"]}
    est = area["per frame (bias-corrected area)"]
    assert est["cells"] == ["100", "-0.06 %", "1.07 %", "3.22 %", "93 %"] and est["verdict"] == "fail"
    assert "2 %" in est["target"] and area["convex hull (before the bias correction)"]["verdict"] is None
    # the tight boundary is not in the truth block: the report computes it from truth/area.csv (0.98 x truth)
    tight = area["tight boundary *"]
    assert tight["cells"][1] == "-2.00 %" and tight["cells"][3] == "2.00 %"
    assert any("4 (+3.22 %), 2 (-2.50 %)" in n for n in tables["Projected area"]["notes"])
    tilt = tables["Canopy tilt"]["rows"][0]
    assert tilt["cells"][3] == "0.012°" and tilt["verdict"] == "pass"
    vel = {r["label"]: r for r in tables["Surface velocities"]["rows"]}
    assert vel["CPD, all points"]["cells"][4] == "2607 %" and vel["CPD, all points"]["warn"] == [4]
    assert vel["KLT, all points"]["cells"][4] == "12 %" and vel["KLT, all points"]["warn"] == []
    # the surface-near subset is a second row beside every point's, never instead of it
    assert vel["KLT, within 0.5 m of the surface"]["cells"][:3] == ["93 (18100)", "7.120 m/s", "0.710 m/s"]
    assert "CPD, within 0.5 m of the surface" not in vel
    assert tables["Skirt"]["rows"][0]["cells"] == ["98", "0.046 m", "+0.032 m", "0.119 m"]
    assert not truth["blocks"] or all("further figures" not in b["title"] for b in truth["blocks"])
    # the badges follow the numbers: a worse tilt fails, a per-frame area within 2 % passes
    worse = json.loads(json.dumps(TRUTH_BLOCK))
    worse["tilt"]["max_abs_deg"] = 0.35
    worse["area"]["estimate"].update(max_abs_percent=1.9, within_2_percent=1.0)
    take2 = _with_summary(full_take, tmp_path / "take2", truth=worse)
    truth2 = _section(report_context(take2, make_plots=False), "truth")
    assert {v["label"]: v["verdict"] for v in truth2["verdicts"]} == {
        "area, per frame (bias-corrected area)": "pass", "area, smoothed in time": "pass", "tilt": "fail"}
    page = _parse(write_report(take2))
    text = page.all_text.replace(" :", ":")            # the parser joins text around markup with spaces
    assert "Targets met: 2 of 3" in text
    assert "fail tilt: max |error| 0.350° (limit 0.2°)" in text
    assert "pass area, per frame (bias-corrected area)" in text
    assert "area_error" in {Path(unquote(s)).stem for s in page.imgs}
    assert "per_frame_error_percent" not in text and "estimate.mean_percent" not in text
    assert "target missed" in text                                     # the section's badge
    # every target met: the section says so
    good = json.loads(json.dumps(worse))
    good["tilt"]["max_abs_deg"] = 0.15
    take3 = _with_summary(full_take, tmp_path / "take3", truth=good)
    assert _section(report_context(take3, make_plots=False), "truth")["status"] == "pass"


def test_product_key_figures_are_condensed_with_failures_per_reason(full_take, tmp_path):
    take = _with_summary(full_take, tmp_path / "take", products={
        "area": {"file": "area.csv", "frames_ok": 5, "failed": {"3": "too few boundary points"},
                 "area_m2": {"n": 5, "mean": 1.0, "median": 1.0, "min": 0.9, "max": 1.1},
                 "hull_bias_removed_percent": {"n": 5, "mean": 2.8, "median": 2.84, "min": 2.35, "max": 3.46},
                 "sigma_m2": {"n": 5, "mean": 0.8, "median": 0.8, "min": 0.8, "max": 0.8}},
        "velocity_klt": {"file": "velocity_klt.csv", "frames_ok": 5, "failed": {
            "30": "too few canopy points (frame 30: 0 no smoothed vent position; frame 31: 240 ok)",
            "35": "too few canopy points (frame 35: 0 no smoothed vent position; frame 36: 211 ok)",
            "37": "cam1 has no image in frame set 38: dropped", "38": "cam1 has no image in frame set 38"}},
        "skirt": {"file": "skirt.csv", "frames_ok": 6, "axis": [0.0, -0.0066, 0.99998], "failed": {}},
        "series": {}})
    products = _section(report_context(take, make_plots=False), "products")
    items = {i["key"]: i for i in products["items"]}
    area = dict(items["area"]["figures"])
    assert area["frame sets with an area"] == "5 of 6"
    assert area["hull bias removed, median (min – max)"] == "2.84 (2.35 – 3.46) %"
    assert area["σ analytic / Monte Carlo, median"].startswith("0.800 / 0.900 m²")
    assert area["frame sets without an area"] == "1 (too few boundary points)"
    assert area["area smoothed in time, median (min – max)"].endswith("m²") and "area, median (min – max)" in area
    assert items["area"]["failures"] == [{"method": "", "reason": "too few boundary points", "n": 1, "frames": "3",
                                          "example": ""}]
    # no raw summary keys (area_m2.n, hull_bias_removed_percent.min, failed.30, ...) anywhere
    for item in products["items"]:
        for label, _ in item.get("figures", []):
            assert not any(k in label for k in ("_m2", "_percent", "failed", "frames_ok", ".n", ".min")), label
    vel = items["velocity"]
    assert vel["columns"] == ["KLT", "CPD"]
    rows = dict(vel["figures"])
    assert rows["frame pairs with a field"] == ["5 of 5", "5 of 5"]
    assert rows["frame pairs without a field"] == ["4", "0"]
    groups = [(f["method"], f["reason"], f["n"], f["frames"]) for f in vel["failures"]]
    assert groups == [("KLT", "cam1 has no image", 2, "37, 38"), ("KLT", "too few canopy points", 2, "30, 35")]
    assert dict(items["skirt"]["figures"])["canopy axis (world; the contours' plane normal)"] == \
        "[+0.000, -0.007, +1.000]"
    assert dict(items["tilt"]["figures"])["frame sets without a tilt"] == "0"
    text = _parse(write_report(take, make_plots=False)).all_text
    assert "too few canopy points 2 30, 35" in text and "cam1 has no image in frame set 38: dropped" in text
    assert "Other products" in text and "ground" in text      # the unknown product is still shown
    assert "series" not in {i["key"] for i in products["items"] if not i.get("figures")}


def test_frame_lists_and_failure_kinds():
    from chutescope.core.report.format import failure_rows as _failures, frames_text as _frames_text, reason_key as _reason_key

    assert _frames_text([9, 3, 4, 5, 11, 12]) == "3–5, 9, 11, 12"
    assert _frames_text(range(0, 40, 2), limit=3) == "0, 2, 4, … (20 in all)"
    assert _reason_key("too few canopy points (frame 30: 0 no smoothed vent position)") == "too few canopy points"
    assert _reason_key("cam2 has no image in frame set 54: dropped") == "cam2 has no image"
    assert _reason_key("") == "no reason given"
    g = _failures({1: "a (x)", 2: "a (y)", 5: "b"})
    assert [(x["reason"], x["n"], x["frames"]) for x in g] == [("a", 2, "1, 2"), ("b", 1, "5")]


def test_area_errors_against_the_truth_and_the_area_plot(full_take, tmp_path):
    from chutescope.core.products.plots.area import area_errors, plot_area_error as _plot_area_error
    from chutescope.core.products.plots.base import read_table

    area = read_table(full_take / "analysis" / "products" / "area.csv")
    e = area_errors(area, full_take / "truth")
    true = {int(r["frame"]): float(r["area_m2"]) for r in _rows(full_take / "truth" / "area.csv")}
    for f, est, smooth, tight in zip(e["frame"], e["estimate"], e["smoothed"], e["tight"]):
        if int(f) == 3:
            assert np.isnan(est) and np.isnan(smooth)
            continue
        assert est == pytest.approx(100 * 0.3 / true[int(f)], rel=1e-6)
        assert smooth == pytest.approx(0.1, abs=1e-6) and tight == pytest.approx(-2.0, abs=1e-6)
    assert area_errors(area, None) is None
    assert _plot_area_error(area, tmp_path / "e.png", None).startswith("needs ")   # no truth: no error plot
    assert not (tmp_path / "e.png").exists()
    out = _plot_area_error(area, tmp_path / "e.png", full_take / "truth")
    assert out == tmp_path / "e.png" and _data_pixels(_rgb(out)) > 300


def _velocity_tables(tmp_path: Path, cpd_scale: float):
    from chutescope.core.products.plots.base import read_table

    rng = np.random.default_rng(1)
    header = "frame,time_s,n_points,median_speed_m_s,p95_speed_m_s,mean_vx_m_s,mean_vy_m_s,median_speed_rel_m_s"
    out = {}
    for name, scale in (("klt", 1.0), ("cpd", cpd_scale)):
        rows = []
        for k in range(40):
            med = 7 + 0.5 * np.sin(k / 5) + 0.1 * rng.standard_normal()
            rows.append([k, k / 250, 200, scale * med, scale * (med + 3), -5 * scale, 2 * scale,
                         scale * (3 + 0.05 * k)])
        _write(tmp_path / f"velocity_{name}.csv", header, rows)
        out[name.upper()] = read_table(tmp_path / f"velocity_{name}.csv")
    return out


def test_velocity_plot_follows_klt_when_cpd_is_wild(tmp_path):
    from chutescope.core.products.plots.velocity import velocity_clip_text, velocity_limits

    wild = _velocity_tables(tmp_path / "wild", 30.0)
    lim = velocity_limits(wild)
    speed = lim["speed"]
    assert speed["reference"] == "KLT" and speed["ylim"][0] == 0.0 and 10 < speed["ylim"][1] < 20
    assert set(speed["clipped"]) == {"CPD"} and speed["clipped"]["CPD"]["n"] == 80
    assert speed["clipped"]["CPD"]["max_abs"] > 200
    assert lim["mean"]["ylim"][0] < -5 and set(lim["mean"]["clipped"]) == {"CPD"}
    text = velocity_clip_text(lim)
    assert "clipped" in text and "CPD 80 of 80" in text
    plots = plot_products(tmp_path / "wild")
    img = _rgb(plots.written["velocity"])
    assert _data_pixels(img) > 300
    # methods that agree: autoscaled, nothing clipped, no clipping sentence
    close = velocity_limits(_velocity_tables(tmp_path / "close", 1.1))
    assert all(e["ylim"] is None and not e["clipped"] for e in close.values())
    assert velocity_clip_text(close) == ""
    # the report says so under the plot
    from chutescope.core.report.products import plot_caption as _caption

    assert "clipped" in _caption("velocity", tmp_path / "wild")
    assert "clipped" not in _caption("velocity", tmp_path / "close")
