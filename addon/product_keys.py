"""The per-frame data products (TAKE/analysis/products/*.csv, core/products/products_job.py) keyed as
custom properties of one empty, "ChuteScope Products" in the collection "ChuteScope
Products", so that they show in the Graph Editor beside each other and the panel reads the
current frame's values.

Frames: a row's `frame` is the take's frame set index, which is the Blender scene frame
(the scene builder sets frame_start = 0, as addon/track_empties.py keys its empties). The
velocities of the pair k -> k+1 are measured at the pair's mid-time, so they are keyed at
scene frame k + 0.5 (in time with the area and tilt curves); a CPD run over pairs k -> k+N
(`--cpd-span N`, named in products_summary.json) is keyed at k + N/2. The panel shows the
pair that starts at the current frame. A cell without a value (empty, NaN) gets no key: the F-curve
runs on from its neighbours, and the panel reads only exact keys, so at such a frame it says
why there is no value (the row's status) rather than an interpolated number.

Per-row statuses (area.csv, skirt.csv) are stored on the object compactly (the distinct
statuses once, one small int per frame), as the track empties store theirs.

The CSVs are read strictly here: a missing column, a row with the wrong number of cells or a
cell that is neither empty nor a number is an InputError naming the file and line; this
module never keys a half-read table (the products job quotes a status holding commas).
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core.errors import InputError
from .animation import INTERPOLATION, fresh_action, key_channel, fcurve_of

OBJECT_NAME = "ChuteScope Products"
COLLECTION_NAME = "ChuteScope Products"
ROLE = "products"
NO_ROW = -1                      # status code of a frame the table has no row for
KEY_TOLERANCE = 1e-3             # frames: a key this close to the asked frame is its value
VELOCITY_KEY_OFFSET = 0.5        # pair k -> k+1 sits at its mid-time


@dataclass(frozen=True)
class Channel:
    """One keyed custom property: column `column` of table `table`."""

    prop: str
    table: str
    column: str
    unit: str                    # as the panel writes it ("" for counts and ratios)
    description: str
    subtype: str = "NONE"
    soft_max: float | None = None
    integer: bool = False        # counts: shown without decimals
    precision: int = 4
    nonnegative: bool = True     # a UI minimum of 0


def _vel(method: str, label: str) -> list[Channel]:
    t = f"velocity_{method}"
    pair = (f"{label}, pair k -> k+N (--cpd-span N, default 1) keyed at its mid-time k + N/2" if method == "cpd"
            else f"{label}, pair k -> k+1 keyed at its mid-time k + 0.5")
    return [
        Channel(f"speed_{method}_m_s", t, "median_speed_m_s", "m/s",
                f"Median canopy surface speed by {pair}, metres per second", "VELOCITY", 100.0),
        Channel(f"speed_{method}_p95_m_s", t, "p95_speed_m_s", "m/s",
                f"95th percentile of the canopy surface speed by {pair}, metres per second", "VELOCITY", 100.0),
        Channel(f"speed_{method}_rel_m_s", t, "median_speed_rel_m_s", "m/s",
                f"Median canopy surface speed relative to the vent by {pair}, metres per second",
                "VELOCITY", 100.0),
        Channel(f"vx_{method}_m_s", t, "mean_vx_m_s", "m/s",
                f"Mean surface velocity along the projection plane's x by {pair}, metres per second", "VELOCITY",
                nonnegative=False),
        Channel(f"vy_{method}_m_s", t, "mean_vy_m_s", "m/s",
                f"Mean surface velocity along the projection plane's y by {pair}, metres per second", "VELOCITY",
                nonnegative=False),
        Channel(f"n_points_{method}", t, "n_points", "",
                f"Canopy points with a velocity by {pair}", integer=True, precision=0),
    ]


CHANNELS: tuple[Channel, ...] = (
    Channel("area_m2", "area", "area_m2", "m²",
            "Projected canopy area: convex hull with its noise bias removed (SIMEX), square metres", soft_max=500.0),
    Channel("area_smooth_m2", "area", "area_smooth_m2", "m²",
            "Projected area through a robust local quadratic in time, square metres", soft_max=500.0),
    Channel("area_silhouette_m2", "area", "area_silhouette_m2", "m²",
            "Projected area from the cameras' silhouettes, at the cloud's level over a time window, "
            "square metres", soft_max=500.0),
    Channel("area_sigma_m2", "area", "sigma_m2", "m²",
            "Standard deviation of the projected area (hull vertex covariances through the shoelace "
            "formula), square metres"),
    Channel("area_sigma_mc_m2", "area", "sigma_mc_m2", "m²",
            "Monte Carlo spread of the hull area under the points' noise, square metres"),
    Channel("area_hull_m2", "area", "area_hull_m2", "m²",
            "Area of the convex hull of the cleaned points (noise bias not removed), square metres", soft_max=500.0),
    Channel("area_tight_m2", "area", "area_tight_m2", "m²",
            "Area of the tighter concave boundary (alpha shape), square metres", soft_max=500.0),
    Channel("area_normalized", "area", "area_normalized", "",
            "Projected area over the take's largest projected area (1 = peak)", soft_max=1.0),
    Channel("area_n_points", "area", "n_points", "", "Cloud points kept for the area boundary",
            integer=True, precision=0),
    Channel("area_n_boundary", "area", "n_boundary", "", "Convex hull vertices", integer=True, precision=0),
    Channel("tilt_deg", "tilt", "tilt_deg", "°",
            "Tilt of the canopy axis (pivot -> smoothed vent) from the mean line of sight, degrees", soft_max=90.0),
    Channel("tilt_azimuth_deg", "tilt", "azimuth_deg", "°",
            "Azimuth of the tilt about the line of sight, from the rig's x axis, degrees", nonnegative=False),
    *_vel("klt", "KLT (optical flow in one camera)"),
    *_vel("cpd", "coherent point drift"),
    Channel("skirt_diameter_m", "skirt", "diameter_m", "m",
            "Mean skirt diameter (twice the mean radius of the fitted contour), metres", "DISTANCE", 50.0),
    Channel("skirt_mean_radius_m", "skirt", "mean_radius_m", "m",
            "Mean radius of the skirt contour about the canopy axis, metres", "DISTANCE", 25.0),
    Channel("skirt_height_m", "skirt", "height_m", "m",
            "Mean axial position of the skirt from the vent (negative: below it), metres", "DISTANCE",
            nonnegative=False),
    Channel("skirt_rms_m", "skirt", "rms_m", "m", "RMS distance of the rim points from the fitted contour, metres",
            "DISTANCE"),
    Channel("skirt_coverage", "skirt", "coverage", "", "Fraction of the skirt's azimuth that holds points",
            soft_max=1.0),
    Channel("skirt_n_points", "skirt", "n_points", "", "Rim points the skirt contour is fitted to",
            integer=True, precision=0),
)
# the ground cameras' system products (core.products.system_products_job)
SYSTEM_CHANNELS: tuple[Channel, ...] = (
    Channel("plumb_deg", "system", "plumb_deg", "°",
            "Plumb angle: the canopy-payload line from the vertical, degrees", soft_max=90.0),
    Channel("system_distance_m", "system", "distance_m", "m", "Canopy to payload distance, metres", "DISTANCE"),
    Channel("canopy_aoa_deg", "system", "canopy_aoa_deg", "°", "Canopy angle of attack, degrees",
            nonnegative=False),
    Channel("payload_aoa_deg", "system", "payload_aoa_deg", "°", "Payload angle of attack, degrees",
            nonnegative=False),
    Channel("canopy_airspeed_m_s", "system", "canopy_airspeed_m_s", "m/s", "Canopy airspeed, metres per second",
            "VELOCITY"),
    Channel("payload_airspeed_m_s", "system", "payload_airspeed_m_s", "m/s", "Payload airspeed, metres per second",
            "VELOCITY"),
)
KEYED_CHANNELS = CHANNELS + SYSTEM_CHANNELS
CHANNEL_BY_PROP = {c.prop: c for c in KEYED_CHANNELS}

# table -> file name under products/, and whether its rows carry a status column
TABLES = {"area": ("area.csv", True), "tilt": ("tilt.csv", False), "velocity_klt": ("velocity_klt.csv", False),
          "velocity_cpd": ("velocity_cpd.csv", False), "skirt": ("skirt.csv", True), "system": ("system.csv", True)}
GROUPS = {"area": "Area", "tilt": "Tilt", "velocity_klt": "Velocity KLT", "velocity_cpd": "Velocity CPD",
          "skirt": "Skirt", "system": "System"}
CANOPY_TABLES = ("area", "tilt", "velocity_klt", "velocity_cpd", "skirt")   # a missing one is noted
SYSTEM_TABLES = ("system",)                                                 # ground cameras' takes only


def key_offset(table: str, span: int = 1) -> float:
    """Scene frames from a row's frame k to its key: a velocity of the pair k -> k+span sits
    at the pair's mid-time."""
    return VELOCITY_KEY_OFFSET * span if table.startswith("velocity") else 0.0


def _velocity_spans(folder: Path) -> dict[str, int]:
    """{table: frame sets between a pair's two clouds} from products_summary.json; a table it
    does not name (an older products run, or no summary) has consecutive pairs."""
    try:
        products = json.loads((folder / "products_summary.json").read_text(encoding="utf-8")).get("products", {})
        return {t: int(products[t]["span"]) for t in TABLES
                if t.startswith("velocity") and isinstance(products.get(t), dict) and "span" in products[t]}
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return {}


# ---- reading ------------------------------------------------------------------------------------
@dataclass
class ProductTable:
    """One products CSV: frames (n,) int, the numeric columns (n,) float (NaN: no value) and
    the status of each row ("" when the table has no status column)."""

    name: str
    path: Path
    frame: np.ndarray
    time_s: np.ndarray
    values: dict
    status: list
    key_offset: float = 0.0      # scene frames from a row's frame to its key (key_offset())

    def __len__(self) -> int:
        return len(self.frame)


def _number(cell: str, path: Path, line: int, column: str) -> float:
    text = cell.strip()
    if not text:
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise InputError(f"line {line}, column {column!r}: {text!r} is not a number", path=path,
                         fix="an empty cell means no value; recompute the products or correct the file") from None


def read_product_csv(path: str | Path, columns: list[str], *, name: str = "", has_status: bool = False) -> ProductTable:
    """The CSV at path, strictly: its header must hold `frame` and `columns` (others are
    ignored), every row as many cells as the header, `frame` an integer, each frame once, every
    other cell a number or empty. Raises InputError naming the file and line."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [(i, row) for i, row in enumerate(csv.reader(f), start=1) if any(c.strip() for c in row)]
    except UnicodeDecodeError as exc:
        raise InputError(f"not a text CSV ({exc.reason} at byte {exc.start})", path=path,
                         fix="recompute the products") from None
    except (OSError, csv.Error) as exc:
        raise InputError(f"cannot be read: {exc}", path=path) from None
    if not rows:
        raise InputError("empty file (no header)", path=path, fix="recompute the products")
    header = [c.strip() for c in rows[0][1]]
    wanted = ["frame", "time_s", *columns] + (["status"] if has_status else [])
    missing = [c for c in wanted if c not in header]
    if missing:
        raise InputError(f"the header lacks column(s) {', '.join(missing)} (it has: {','.join(header)})",
                         path=path, fix="the file is not one Compute Products wrote, or is from another version: "
                                        "recompute the products")
    index = {c: header.index(c) for c in wanted}
    frames, time_s, status = [], [], []
    values = {c: [] for c in columns}
    seen = {}
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise InputError(f"line {line} has {len(row)} cells, the header {len(header)}", path=path,
                             fix="recompute the products or correct the file")
        cell = row[index["frame"]].strip()
        try:
            frame = int(cell)
        except ValueError:
            raise InputError(f"line {line}: frame {cell!r} is not a whole number", path=path,
                             fix="recompute the products or correct the file") from None
        if frame in seen:
            raise InputError(f"line {line}: frame {frame} again (first on line {seen[frame]})", path=path,
                             fix="recompute the products")
        seen[frame] = line
        frames.append(frame)
        time_s.append(_number(row[index["time_s"]], path, line, "time_s"))
        for c in columns:
            values[c].append(_number(row[index[c]], path, line, c))
        status.append(row[index["status"]].strip() if has_status else "")
    order = np.argsort(np.asarray(frames, np.int64), kind="stable")
    return ProductTable(name=name or path.stem, path=path, frame=np.asarray(frames, np.int64)[order],
                        time_s=np.asarray(time_s, float)[order],
                        values={c: np.asarray(v, float)[order] for c, v in values.items()},
                        status=[status[i] for i in order])


def products_folder(take) -> Path:
    return take.paths.products


def read_products(folder: str | Path) -> tuple[dict[str, ProductTable], list[str]]:
    """Every product table in `folder` ({table: ProductTable}) and notes on those absent.
    Raises InputError when the folder or every table is missing, or a table is malformed."""
    folder = Path(folder)
    fix = "press Compute Products (or run `bin/chutescope products TAKE`)"
    if not folder.is_dir():
        raise InputError("no products folder: the products were not computed yet", path=folder, fix=fix)
    tables, notes = {}, []
    spans = _velocity_spans(folder)
    for table, (file_name, has_status) in TABLES.items():
        path = folder / file_name
        if not path.is_file():
            if table in CANOPY_TABLES and not any((folder / TABLES[t][0]).is_file() for t in SYSTEM_TABLES):
                notes.append(f"no {file_name}")
            continue
        columns = list(dict.fromkeys(c.column for c in KEYED_CHANNELS if c.table == table))
        tables[table] = read_product_csv(path, columns, name=table, has_status=has_status)
        tables[table].key_offset = key_offset(table, spans.get(table, 1))
    if not tables:
        raise InputError(f"none of {', '.join(f for f, _ in TABLES.values())} is there", path=folder, fix=fix)
    return tables, notes


# ---- the object ---------------------------------------------------------------------------------
def products_collection(scene) -> bpy.types.Collection:
    coll = bpy.data.collections.get(COLLECTION_NAME)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION_NAME)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def products_object(scene) -> bpy.types.Object | None:
    """The scene's products empty, or None when the products were never imported."""
    for obj in scene.objects:
        if obj.get("chutescope_role") == ROLE:
            return obj
    return None


def _products_empty(scene) -> bpy.types.Object:
    obj = products_object(scene)
    if obj is None:
        obj = bpy.data.objects.new(OBJECT_NAME, None)
        obj.empty_display_type = "PLAIN_AXES"
        obj.empty_display_size = 0.2
        obj["chutescope_role"] = ROLE
        products_collection(scene).objects.link(obj)
    return obj


def _store_status(obj, table: str, frames: np.ndarray, status: list[str]) -> None:
    names = sorted(set(status))
    lookup = {s: i for i, s in enumerate(names)}
    first = int(frames.min()) if len(frames) else 0
    codes = np.full(int(frames.max()) - first + 1 if len(frames) else 0, NO_ROW, np.int32)
    codes[frames - first] = [lookup[s] for s in status]
    obj[f"chutescope_{table}_status_names"] = "\n".join(names)
    obj[f"chutescope_{table}_status_first"] = first
    obj[f"chutescope_{table}_status_codes"] = codes.tolist()


def _clear(obj) -> None:
    for key in list(obj.keys()):
        if key in CHANNEL_BY_PROP or (key.startswith("chutescope_") and key.endswith(
                ("_status_names", "_status_first", "_status_codes", "_key_offset"))):
            del obj[key]
    obj["chutescope_tables"] = []


def _set_ui(obj, channel: Channel) -> None:
    ui = obj.id_properties_ui(channel.prop)
    settings = {"description": channel.description, "precision": channel.precision}
    if channel.soft_max is not None:
        settings["soft_max"] = channel.soft_max
    if channel.nonnegative:
        settings["min"] = 0.0
    try:
        ui.update(subtype=channel.subtype, **settings)
    except (TypeError, ValueError):  # a subtype this Blender does not know (VELOCITY is recent): plain numbers
        ui.update(subtype="NONE", **settings)


def key_products(scene, tables: dict[str, ProductTable], *, source: str = "") -> bpy.types.Object:
    """Key every channel of `tables` on the products empty (created on first use; its earlier
    animation and product properties replaced). Returns the object."""
    obj = _products_empty(scene)
    _clear(obj)
    new_fcurve = fresh_action(obj, OBJECT_NAME)
    code = INTERPOLATION["LINEAR"]  # a measured series must not overshoot between frames
    keyed = []
    for channel in KEYED_CHANNELS:
        table = tables.get(channel.table)
        if table is None:
            continue
        values = table.values[channel.column]
        finite = values[np.isfinite(values)]
        if not len(finite):
            continue  # never measured: no property, the panel says "not computed"
        obj[channel.prop] = float(finite[0])
        _set_ui(obj, channel)
        frames = table.frame.astype(np.float64) + table.key_offset
        key_channel(new_fcurve, f'["{channel.prop}"]', 0, frames, values, code, GROUPS[channel.table])
        keyed.append(channel.prop)
    for name, table in tables.items():
        if TABLES[name][1]:
            _store_status(obj, name, table.frame, table.status)
        frames = table.frame
        obj[f"chutescope_{name}_key_offset"] = float(table.key_offset)
        obj[f"chutescope_{name}_frames"] = [int(frames.min()), int(frames.max()), len(frames)] if len(frames) else []
    obj["chutescope_tables"] = sorted(tables)
    obj["chutescope_keyed"] = keyed
    obj["chutescope_products_dir"] = source
    return obj


# ---- reading back (panel) -----------------------------------------------------------------------
def _key_value_at(fc, x: float) -> float | None:
    """The value of fc's key at x (bisection over the sorted keys), None where it has none."""
    points = fc.keyframe_points
    lo, hi = 0, len(points)
    while lo < hi:
        mid = (lo + hi) // 2
        if points[mid].co[0] < x - KEY_TOLERANCE:
            lo = mid + 1
        else:
            hi = mid
    if lo < len(points) and abs(points[lo].co[0] - x) <= KEY_TOLERANCE:
        return float(points[lo].co[1])
    return None


def product_value_at(obj, prop: str, frame: int) -> float | None:
    """The keyed value of product `prop` for the scene frame (for a velocity: the pair that
    starts there), None where that frame has no value or the product was not imported."""
    channel = CHANNEL_BY_PROP[prop]
    if obj is None or prop not in obj.keys():
        return None
    fc = fcurve_of(obj, f'["{prop}"]')
    if fc is None:
        return None
    return _key_value_at(fc, frame + obj.get(f"chutescope_{channel.table}_key_offset", key_offset(channel.table)))


def product_status_at(obj, table: str, frame: int) -> str | None:
    """The row status of `table` (area, skirt) at the scene frame, None where it has no row."""
    codes = obj.get(f"chutescope_{table}_status_codes") if obj is not None else None
    if codes is None:
        return None
    i = frame - int(obj.get(f"chutescope_{table}_status_first", 0))
    if not 0 <= i < len(codes) or codes[i] == NO_ROW:
        return None
    return obj[f"chutescope_{table}_status_names"].split("\n")[codes[i]]


def has_table(obj, table: str) -> bool:
    return obj is not None and table in list(obj.get("chutescope_tables", []))


def product_values_at(obj, frame: int) -> dict:
    """{prop: value or None} for every channel at the frame, and {table}_status for area, skirt."""
    out = {c.prop: product_value_at(obj, c.prop, frame) for c in KEYED_CHANNELS}
    for table, (_file, has_status) in TABLES.items():
        if has_status:
            out[f"{table}_status"] = product_status_at(obj, table, frame)
    return out


def import_take_products(scene, take, *, trailing_frames: int = 1, line_radius: float = 0.0) -> list[str]:
    """Key the products of TAKE/analysis/products on "ChuteScope Products" and build the skirt
    curves. Every file is read before anything in the scene changes: a malformed file leaves the
    earlier import. Returns what was imported, and notes on the tables absent."""
    from .skirt_curves import build_skirt_curves, read_contours

    folder = take.paths.products
    tables, notes = read_products(folder)
    contours = read_contours(folder / "skirt")
    skirt = tables.get("skirt")
    times = {int(k): float(t) for k, t in zip(skirt.frame, skirt.time_s)} if skirt is not None else {}
    key_products(scene, tables, source=str(folder))
    build_skirt_curves(scene, contours, products_collection(scene), times=times,
                       trailing_frames=trailing_frames, line_radius=line_radius)
    done = []
    for name, column, label in (("area", "area_m2", "area"), ("tilt", "tilt_deg", "tilt"),
                                ("velocity_klt", "median_speed_m_s", "KLT"),
                                ("velocity_cpd", "median_speed_m_s", "CPD"), ("skirt", "diameter_m", "skirt"),
                                ("system", "plumb_deg", "plumb angle")):
        if name in tables:
            done.append(f"{label} {int(np.isfinite(tables[name].values[column]).sum())}/{len(tables[name])} frames")
    if "system" not in tables or contours:
        done.append(f"{len(contours)} skirt contours")
    return done + notes
