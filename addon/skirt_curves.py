"""Skirt contours (TAKE/analysis/products/skirt/frame_NNNNNN.csv, x,y,z world metres) as
curves that play back with the take.

Design: ONE object, "ChuteScope Skirt Contours", whose mesh holds the points of every
contour of the take as loose vertices in file order, contour after contour, with the point
attributes `frame` (the scene frame of its frame set), `time_s` and `skirt_color` (the
contour's time through a viridis ramp, first contour dark blue, last yellow). One Geometry
Nodes modifier (the shared group "ChuteScope Skirt Contours") shows them:

    Scene Time frame ─► keep the points with frame ∈ [current − Trailing Frames + 1, current]
    ─► Mesh to Points ─► Points to Curves (one curve per frame, Curve Group ID = frame)
    ─► Set Spline Cyclic ─► Curve to Mesh with a circle of "Line Radius" (a tube that renders
       in EEVEE and Cycles) ─► Set Material "ChuteScope Skirt" (Attribute skirt_color ─► Emission)

Why not one Curve object per frame with keyed visibility: ~1000 objects, each with animated
hide_viewport / hide_render, make every frame change walk the whole outliner's animation and
re-tag visibility in the depsgraph, clutter the outliner, and slow the viewport down with
the take's length. Why not a frame-change handler swapping geometry: handlers run Python on
every frame, need the add-on installed to play back at all, do not run in a render farm's
plain Blender, and fight with undo. The Geometry Nodes selection runs in C over the points of
the take (1000 frames x 180 points = 180 000 points: about a millisecond per frame, measured
in tests/blender/test_products.py), is saved in the .blend, plays back in any Blender
4.2+, and gives the trailing window (the last N contours, each in its own time's colour, as
the paper's skirt figures draw them) for nothing. This is also how the animated clouds are
shown (addon/point_cloud.py).

Positions are the files' world-frame xyz as they are, on an object with the identity
matrix and no parent, exactly as the vent empties (addon/track_empties.py) are keyed: the
scene builder puts the cameras at their world-frame poses, so the take's world frame is
Blender's world.
"""
from __future__ import annotations

import csv
import re
import warnings
from pathlib import Path

import bpy
import numpy as np

from ..core.errors import InputError
from .geometry_nodes import (VIRIDIS_STOPS, attribute_material, attribute_output, geometry_node_group, group_input,
                             input_identifiers, named_attribute, trailing_frames_selection)

OBJECT_NAME = "ChuteScope Skirt Contours"
ROLE = "skirt_contours"
NODE_GROUP_NAME = "ChuteScope Skirt Contours"
NODE_GROUP_VERSION = 2
MATERIAL_NAME = "ChuteScope Skirt"
MODIFIER_NAME = "ChuteScope Skirt"
COLOR_ATTRIBUTE = "skirt_color"
PROFILE_RESOLUTION = 8           # points around the tube's circle
AUTO_RADIUS_FRACTION = 0.0025    # automatic line radius: this fraction of the median skirt diameter
MIN_POINTS = 3
_FILE = re.compile(r"^frame_(\d+)\.csv$")
_VIRIDIS_AT = np.array([pos for pos, _ in VIRIDIS_STOPS])
_VIRIDIS = np.array([colour[:3] for _, colour in VIRIDIS_STOPS])


# ---- reading ------------------------------------------------------------------------------------
def _read_contour(path: Path) -> np.ndarray:
    """(n, 3) points of one contour file; the fast C reader first, the line-by-line one
    (which names the bad line) when that fails."""
    try:
        with open(path, encoding="utf-8") as f:
            header = f.readline()
            if [c.strip() for c in header.split(",")][:3] == ["x", "y", "z"]:
                with warnings.catch_warnings():  # an empty file: "input contained no data"
                    warnings.simplefilter("ignore")   # (columns after x,y,z: the reprojections)
                    xyz = np.loadtxt(f, delimiter=",", ndmin=2, dtype=np.float64, usecols=(0, 1, 2))
                if xyz.shape[1] == 3 and len(xyz) >= MIN_POINTS and np.all(np.isfinite(xyz)):
                    return xyz
    except (ValueError, UnicodeDecodeError, OSError):
        pass
    return _read_contour_strictly(path)


def _read_contour_strictly(path: Path) -> np.ndarray:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [(i, row) for i, row in enumerate(csv.reader(f), start=1) if any(c.strip() for c in row)]
    except UnicodeDecodeError:
        raise InputError("not a text CSV", path=path, fix="recompute the products") from None
    except (OSError, csv.Error) as exc:
        raise InputError(f"cannot be read: {exc}", path=path) from None
    if not rows or [c.strip() for c in rows[0][1]][:3] != ["x", "y", "z"]:
        raise InputError("a skirt contour needs the header x,y,z", path=path, fix="recompute the products")
    xyz = np.empty((len(rows) - 1, 3))
    for j, (line, row) in enumerate(rows[1:]):
        try:
            xyz[j] = [float(c) for c in row[:3]]
        except (ValueError, TypeError):
            raise InputError(f"line {line}: {','.join(row)!r} is not three numbers x,y,z", path=path,
                             fix="recompute the products or correct the file") from None
        if len(row) < 3 or not np.all(np.isfinite(xyz[j])):
            raise InputError(f"line {line}: {','.join(row)!r} is not three finite numbers x,y,z", path=path,
                             fix="recompute the products or correct the file")
    if len(xyz) < MIN_POINTS:
        raise InputError(f"a contour needs at least {MIN_POINTS} points, this one has {len(xyz)}", path=path,
                         fix="recompute the products")
    return xyz


def read_contours(folder: str | Path) -> dict[int, np.ndarray]:
    """{frame: (n, 3) world xyz} of every skirt/frame_NNNNNN.csv in `folder` (the skirt
    folder); {} when there is none. Raises InputError for a malformed file."""
    folder = Path(folder)
    if not folder.is_dir():
        return {}
    found = sorted((int(m.group(1)), p) for p in folder.iterdir() if (m := _FILE.match(p.name)))
    return {k: _read_contour(p) for k, p in found}


# ---- node group and material --------------------------------------------------------------------
def skirt_material() -> bpy.types.Material:
    """Shared material: the contour's time colour (point attribute skirt_color), unlit."""
    return attribute_material(MATERIAL_NAME, COLOR_ATTRIBUTE, NODE_GROUP_VERSION, (0.993, 0.906, 0.144, 1.0))


def skirt_node_group() -> bpy.types.NodeTree:
    """The shared Geometry Nodes group: the loops of the trailing window as tubes."""
    ng, up_to_date = geometry_node_group(NODE_GROUP_NAME, NODE_GROUP_VERSION)
    if up_to_date:
        return ng
    group_input(ng, "Trailing Frames", "NodeSocketInt", 1, min_value=1,
                description="Contours shown up to the current frame (1 = its own only)")
    group_input(ng, "Line Radius", "NodeSocketFloat", 0.02, min_value=0.0, subtype="DISTANCE",
                description="Radius of the contour tubes, metres")
    nodes, links = ng.nodes, ng.links
    gin = nodes.new("NodeGroupInput")
    gin.location = (-1000, 0)
    gout = nodes.new("NodeGroupOutput")
    gout.location = (1000, 0)

    # the trailing window: 0 <= round(scene frame) - frame < Trailing Frames
    keep = trailing_frames_selection(nodes, links, gin.outputs["Trailing Frames"])

    # the selection runs over every point of the take: loose vertices, no edges (half the
    # time of separating a mesh of edge loops); the few points kept become the curves
    separate = nodes.new("GeometryNodeSeparateGeometry")
    separate.domain = "POINT"
    separate.location = (0, 100)
    links.new(gin.outputs["Geometry"], separate.inputs["Geometry"])
    links.new(keep, separate.inputs["Selection"])
    to_points = nodes.new("GeometryNodeMeshToPoints")
    to_points.mode = "VERTICES"
    to_points.location = (150, 100)
    links.new(separate.outputs["Selection"], to_points.inputs["Mesh"])
    if not hasattr(bpy.types, "GeometryNodePointsToCurves"):  # Blender < 4.0: the points themselves
        to_points.inputs["Radius"].default_value = 0.0
        links.new(gin.outputs["Line Radius"], to_points.inputs["Radius"])
        set_material = nodes.new("GeometryNodeSetMaterial")
        set_material.inputs["Material"].default_value = skirt_material()
        links.new(to_points.outputs["Points"], set_material.inputs["Geometry"])
        links.new(set_material.outputs["Geometry"], gout.inputs[0])
        ng["chutescope_version"] = NODE_GROUP_VERSION
        return ng
    to_curves = nodes.new("GeometryNodePointsToCurves")  # one curve per frame, points in file order
    to_curves.location = (300, 100)
    links.new(to_points.outputs["Points"], to_curves.inputs["Points"])
    frame = named_attribute(nodes, "frame", "INT", (150, 300))
    links.new(attribute_output(frame), to_curves.inputs["Curve Group ID"])
    cyclic = nodes.new("GeometryNodeSetSplineCyclic")
    cyclic.inputs["Cyclic"].default_value = True
    cyclic.location = (450, 100)
    links.new(to_curves.outputs["Curves"], cyclic.inputs["Geometry"])
    circle = nodes.new("GeometryNodeCurvePrimitiveCircle")
    circle.mode = "RADIUS"
    circle.inputs["Resolution"].default_value = PROFILE_RESOLUTION
    circle.location = (450, -150)
    links.new(gin.outputs["Line Radius"], circle.inputs["Radius"])
    to_mesh = nodes.new("GeometryNodeCurveToMesh")
    to_mesh.location = (600, 100)
    links.new(cyclic.outputs["Geometry"], to_mesh.inputs["Curve"])
    links.new(circle.outputs["Curve"], to_mesh.inputs["Profile Curve"])
    set_material = nodes.new("GeometryNodeSetMaterial")
    set_material.inputs["Material"].default_value = skirt_material()
    set_material.location = (780, 100)
    links.new(to_mesh.outputs["Mesh"], set_material.inputs["Geometry"])
    links.new(set_material.outputs["Geometry"], gout.inputs[0])
    ng["chutescope_version"] = NODE_GROUP_VERSION
    return ng


def set_skirt_display(obj, *, trailing_frames: int | None = None, line_radius: float | None = None) -> None:
    """Set the modifier inputs (None leaves one as it is; line_radius 0 = automatic: a
    fraction of the take's median skirt diameter)."""
    mod = obj.modifiers.get(MODIFIER_NAME)
    if mod is None or mod.node_group is None:
        return
    ids = input_identifiers(mod.node_group)
    if trailing_frames is not None:
        mod[ids["Trailing Frames"]] = max(1, int(trailing_frames))
    if line_radius is not None:
        mod[ids["Line Radius"]] = float(line_radius) if line_radius > 0 else float(obj.get("chutescope_auto_radius",
                                                                                            0.02))
    obj.update_tag()


def skirt_display(obj) -> dict:
    mod = obj.modifiers.get(MODIFIER_NAME)
    ids = input_identifiers(mod.node_group)
    return {"trailing_frames": int(mod[ids["Trailing Frames"]]), "line_radius": float(mod[ids["Line Radius"]])}


# ---- the object ---------------------------------------------------------------------------------
def time_colors(t: np.ndarray) -> np.ndarray:
    """(n, 4) RGBA of times t through the viridis ramp from min(t) to max(t)."""
    t = np.asarray(t, float)
    span = np.ptp(t) if len(t) else 0.0
    u = (t - t.min()) / span if span > 0 else np.zeros(len(t))
    rgb = np.stack([np.interp(u, _VIRIDIS_AT, _VIRIDIS[:, i]) for i in range(3)], axis=1)
    return np.concatenate([rgb, np.ones((len(t), 1))], axis=1)


def skirt_object(scene) -> bpy.types.Object | None:
    for obj in scene.objects:
        if obj.get("chutescope_role") == ROLE:
            return obj
    return None


def remove_skirt_object(scene) -> None:
    obj = skirt_object(scene)
    if obj is None:
        return
    mesh = obj.data
    bpy.data.objects.remove(obj, do_unlink=True)
    if mesh is not None and mesh.users == 0:
        bpy.data.meshes.remove(mesh)


def build_skirt_curves(scene, contours: dict[int, np.ndarray], collection, *, times: dict[int, float] | None = None,
                       trailing_frames: int = 1, line_radius: float = 0.0) -> bpy.types.Object | None:
    """The contour object from {scene frame: (n, 3) world xyz}; `times` {frame: seconds}
    colours them (the frame number where a time is missing). An earlier one is replaced;
    with no contour, none is left. Returns the object or None."""
    remove_skirt_object(scene)
    if not contours:
        return None
    frames = np.array(sorted(contours), np.int64)
    counts = np.array([len(contours[k]) for k in frames], np.int64)
    n = int(counts.sum())
    xyz = np.concatenate([np.asarray(contours[k], np.float64) for k in frames]).astype(np.float32)
    t = np.array([(times or {}).get(int(k), np.nan) for k in frames], float)
    t = np.where(np.isfinite(t), t, frames.astype(float) if not np.isfinite(t).any() else np.nanmin(t))

    mesh = bpy.data.meshes.new(OBJECT_NAME)
    mesh.vertices.add(n)
    position = mesh.attributes.get("position")
    if position is not None:
        position.data.foreach_set("vector", xyz.ravel())
    else:
        mesh.vertices.foreach_set("co", xyz.ravel())
    for name, kind, values, field in (
            ("frame", "INT", np.repeat(frames, counts).astype(np.int32), "value"),
            ("time_s", "FLOAT", np.repeat(t, counts).astype(np.float32), "value"),
            (COLOR_ATTRIBUTE, "FLOAT_COLOR", np.repeat(time_colors(t), counts, axis=0).astype(np.float32), "color")):
        attr = mesh.attributes.new(name, kind, "POINT")
        attr.data.foreach_set(field, np.ascontiguousarray(values).ravel())
    mesh.update()
    mesh.materials.append(skirt_material())

    obj = bpy.data.objects.new(OBJECT_NAME, mesh)
    obj["chutescope_role"] = ROLE
    obj["chutescope_scene_frames"] = frames.astype(np.int32).tolist()
    obj["chutescope_point_counts"] = counts.astype(np.int32).tolist()
    extent = [np.ptp(contours[k], axis=0).max() for k in frames]
    obj["chutescope_auto_radius"] = float(max(AUTO_RADIUS_FRACTION * np.median(extent), 1e-4))
    collection.objects.link(obj)
    mod = obj.modifiers.new(MODIFIER_NAME, "NODES")
    mod.node_group = skirt_node_group()
    set_skirt_display(obj, trailing_frames=trailing_frames, line_radius=line_radius)
    return obj


def contour_frames(obj) -> list[int]:
    return list(obj.get("chutescope_scene_frames", [])) if obj is not None else []


def contour_points(obj, frame: int) -> np.ndarray | None:
    """(n, 3) world points of the contour stored for the scene frame, None where there is none."""
    frames = contour_frames(obj)
    if frame not in frames:
        return None
    counts = np.asarray(obj["chutescope_point_counts"], np.int64)
    i = frames.index(frame)
    start = int(counts[:i].sum())
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.attributes["position"].data.foreach_get("vector", co)
    return co.reshape(-1, 3)[start:start + int(counts[i])].astype(float)
