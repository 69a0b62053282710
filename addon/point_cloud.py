"""Animated point clouds of a take in Blender: one mesh object per kind of cloud (pairwise,
triplet) holding the points of every frame set as loose vertices, with per-point attributes
(`frame`, `reproj_px`, `n_views`, `depth_m`, `intensity`).

One Geometry Nodes modifier (the shared group "ChuteScope Animated Cloud") shows them:

    Scene Time frame ─► keep points with  frame ∈ [current − Trailing Frames + 1, current]
    ─► Mesh to Points (radius "Point Radius", metres)
    ─► Store Named Attribute "color_value" = map_range(Index Switch["Color By"](depth_m,
       reproj_px, n_views, intensity), "Color Min" .. "Color Max" ─► 0..1)
    ─► Set Material "ChuteScope Cloud" (Attribute "color_value" ─► Color Ramp ─► Emission)

The colour is chosen by the modifier's inputs only (the material never changes), so every
display setting is a modifier input that the Reconstruction panel sets live.

Positions are the cloud files' world-frame xyz as they are: the scene builder places the
cameras by their world-frame poses (matrix_world = [Rᵀ·diag(1,−1,−1) | −Rᵀt]) without a
parent, so the cloud objects keep the identity matrix and project through those cameras
exactly where the core projects the points (tests/blender/test_point_cloud.py checks it).

Frame set k of the take is Blender scene frame k: the scene builder sets frame_start = 0 and
frame_end = n_sets − 1 and starts every clip at its first set (SCENE_FRAME_OFFSET).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import bpy
import numpy as np

from ..core.reconstruction.cloud_store import KINDS, Cloud, finished_frames, frame_file, read_frame_clouds
from ..core.errors import InputError
from .geometry_nodes import (VIRIDIS_STOPS, attribute_material, attribute_output, colour_points_and_output, geometry_node_group,
                             frame_points, group_input, indexed_value, input_identifiers,
                             named_attribute)
from ..core.footage.take_paths import TakePaths

SCENE_FRAME_OFFSET = 0  # scene frame of take frame set 0 (scene_builder.build_take_scene: frame_start = 0)
NODE_GROUP_NAME = "ChuteScope Animated Cloud"
NODE_GROUP_VERSION = 3
MATERIAL_NAME = "ChuteScope Cloud"
MODIFIER_NAME = "ChuteScope Cloud"
COLOR_ATTRIBUTE = "color_value"
DEFAULT_POINT_RADIUS = 0.03
DEFAULT_TRAILING_FRAMES = 1

# colour-by key -> (Index Switch index, point attribute, label, unit)
COLOR_BY = {
    "depth": (0, "depth_m", "Depth", "m"),
    "reprojection": (1, "reproj_px", "Reprojection error", "px"),
    "views": (2, "n_views", "Views", ""),
    "intensity": (3, "intensity", "Intensity", ""),
}
# point attributes written on the mesh: name -> (Blender type, numpy dtype)
POINT_ATTRIBUTES = {"frame": ("INT", np.int32), "reproj_px": ("FLOAT", np.float32),
                    "n_views": ("INT", np.int32), "depth_m": ("FLOAT", np.float32),
                    "intensity": ("FLOAT", np.float32)}
_RANGE_SAMPLE = 1_000_000  # points sampled for the default colour ranges


# ---------------------------------------------------------------------------------------------
# Geometry Nodes group and material


def cloud_material() -> bpy.types.Material:
    """The shared material: point attribute `color_value` (0..1) through a colour ramp, unlit."""
    return attribute_material(MATERIAL_NAME, COLOR_ATTRIBUTE, NODE_GROUP_VERSION, (0.128, 0.567, 0.551, 1.0),
                              ramp_stops=VIRIDIS_STOPS)


def cloud_node_group() -> bpy.types.NodeTree:
    """The shared Geometry Nodes group that shows the trailing window of frames as points."""
    ng, up_to_date = geometry_node_group(NODE_GROUP_NAME, NODE_GROUP_VERSION)
    if up_to_date:
        return ng
    group_input(ng, "Trailing Frames", "NodeSocketInt", DEFAULT_TRAILING_FRAMES, min_value=1,
               description="Frames shown up to the current one (1 = the current frame only)")
    group_input(ng, "Point Radius", "NodeSocketFloat", DEFAULT_POINT_RADIUS, min_value=0.0, subtype="DISTANCE",
               description="Radius of each point, metres")
    group_input(ng, "Color By", "NodeSocketInt", 0, min_value=0, max_value=len(COLOR_BY) - 1,
               description="0 depth, 1 reprojection error, 2 views, 3 intensity")
    group_input(ng, "Color Min", "NodeSocketFloat", 0.0, description="Value shown at the low end of the ramp")
    group_input(ng, "Color Max", "NodeSocketFloat", 1.0, description="Value shown at the high end of the ramp")

    nodes, links = ng.nodes, ng.links
    gin, gout, to_points = frame_points(nodes, links)

    # colour value: the chosen attribute, normalised to 0..1 by Color Min .. Color Max
    values = [attribute_output(named_attribute(nodes, attribute, "FLOAT", (-450, -200 - 120 * index)))
              for index, attribute, _label, _unit in COLOR_BY.values()]
    value = indexed_value(nodes, links, gin.outputs["Color By"], values, (-250, -250))
    colour_points_and_output(nodes, links, gin, gout, to_points.outputs["Points"], value, COLOR_ATTRIBUTE,
                             cloud_material())
    ng["chutescope_version"] = NODE_GROUP_VERSION
    return ng


def cloud_modifier(obj: bpy.types.Object):
    return obj.modifiers.get(MODIFIER_NAME)


def set_cloud_display(obj: bpy.types.Object, *, trailing_frames: int | None = None,
                      point_radius: float | None = None, color_by: str | None = None,
                      color_min: float | None = None, color_max: float | None = None) -> None:
    """Set the modifier inputs of a cloud object (None leaves an input as it is). Choosing
    `color_by` without a range uses the object's stored default range of that attribute."""
    mod = cloud_modifier(obj)
    if mod is None or mod.node_group is None:
        return
    ids = input_identifiers(mod.node_group)
    if trailing_frames is not None:
        mod[ids["Trailing Frames"]] = max(1, int(trailing_frames))
    if point_radius is not None:
        mod[ids["Point Radius"]] = float(point_radius)
    if color_by is not None:
        if color_by not in COLOR_BY:
            raise ValueError(f"colour by {color_by!r}: expected one of {', '.join(COLOR_BY)}")
        mod[ids["Color By"]] = COLOR_BY[color_by][0]
        lo, hi = color_range(obj, color_by)
        color_min = lo if color_min is None else color_min
        color_max = hi if color_max is None else color_max
    if color_min is not None:
        mod[ids["Color Min"]] = float(color_min)
    if color_max is not None:
        mod[ids["Color Max"]] = float(color_max)
    obj.update_tag()


def cloud_display(obj: bpy.types.Object) -> dict:
    """The modifier inputs of a cloud object, by input name."""
    mod = cloud_modifier(obj)
    return {name: mod[ident] for name, ident in input_identifiers(mod.node_group).items() if ident in mod}


def color_range(obj: bpy.types.Object, color_by: str) -> tuple[float, float]:
    """The default colour range of an attribute for this object (set on build from the data)."""
    attribute = COLOR_BY[color_by][1]
    ranges = obj.get("chutescope_color_ranges", {})
    lo, hi = ranges.get(attribute, (0.0, 1.0))
    return float(lo), float(hi)


# ---------------------------------------------------------------------------------------------
# Building the cloud objects


def _scene_frame_function(scene_frame_of) -> Callable[[int], int]:
    if callable(scene_frame_of):
        return scene_frame_of
    offset = int(scene_frame_of)
    return lambda k: int(k) + offset


def _default_range(attribute: str, values: np.ndarray) -> tuple[float, float]:
    if len(values) == 0:
        return (0.0, 1.0)
    if len(values) > _RANGE_SAMPLE:
        values = values[:: len(values) // _RANGE_SAMPLE + 1]
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return (0.0, 1.0)
    if attribute == "n_views":
        lo, hi = float(values.min()), float(values.max())
    elif attribute == "reproj_px":
        lo, hi = 0.0, float(np.percentile(values, 98))
    else:
        lo, hi = (float(v) for v in np.percentile(values, [2, 98]))
    if not hi > lo:
        hi = lo + 1.0
    return lo, hi


def _remove_cloud_object(name: str) -> None:
    old = bpy.data.objects.get(name)
    if old is None or old.get("chutescope_role") != "cloud":
        return
    mesh = old.data
    bpy.data.objects.remove(old, do_unlink=True)
    if mesh is not None and mesh.users == 0:
        bpy.data.meshes.remove(mesh)


def _write_attribute(mesh, name: str, values: np.ndarray) -> None:
    kind, dtype = POINT_ATTRIBUTES[name]
    attr = mesh.attributes.get(name) or mesh.attributes.new(name, kind, "POINT")
    attr.data.foreach_set("value", np.ascontiguousarray(values, dtype=dtype))


def build_animated_cloud(frames: list[tuple[int, Cloud]], kind: str, name: str, *,
                         scene_frame_of: Callable[[int], int] | int = SCENE_FRAME_OFFSET,
                         collection: bpy.types.Collection | None = None) -> bpy.types.Object:
    """One mesh object holding every point of `frames` ((take frame set, Cloud) pairs) as loose
    vertices, shown by the animated-cloud Geometry Nodes modifier. `scene_frame_of` maps a take
    frame set to a Blender scene frame: a function, or an offset added to the set index (the
    scene builder's mapping, set k -> scene frame k, by default). An earlier ChuteScope cloud
    object called `name` is replaced. The object sits in the take's world frame (identity)."""
    to_scene = _scene_frame_function(scene_frame_of)
    ordered = sorted(((to_scene(k), cloud) for k, cloud in frames), key=lambda fc: fc[0])
    counts = np.array([len(c) for _, c in ordered], dtype=np.int64)
    scene_frames = np.array([f for f, _ in ordered], dtype=np.int32)
    n = int(counts.sum())

    xyz = np.empty((n, 3), np.float32)
    columns = {attr: np.empty(n, POINT_ATTRIBUTES[attr][1]) for attr in POINT_ATTRIBUTES if attr != "frame"}
    start = 0
    for (_, cloud), count in zip(ordered, counts):
        stop = start + int(count)
        xyz[start:stop] = cloud.xyz
        for attr, column in columns.items():
            column[start:stop] = getattr(cloud, attr)
        start = stop
    columns["frame"] = np.repeat(scene_frames, counts)

    _remove_cloud_object(name)
    mesh = bpy.data.meshes.new(name)
    if n:
        mesh.vertices.add(n)
        position = mesh.attributes.get("position")
        if position is not None:
            position.data.foreach_set("vector", xyz.ravel())
        else:
            mesh.vertices.foreach_set("co", xyz.ravel())
    for attr, values in columns.items():
        _write_attribute(mesh, attr, values)
    mesh.update()

    obj = bpy.data.objects.new(name, mesh)
    obj["chutescope_role"] = "cloud"
    obj["chutescope_kind"] = kind
    obj["chutescope_scene_frames"] = scene_frames.tolist()
    obj["chutescope_frame_counts"] = counts.astype(np.int32).tolist()
    shown_attributes = [attribute for _index, attribute, _label, _unit in COLOR_BY.values()]
    obj["chutescope_color_ranges"] = {a: list(_default_range(a, columns[a])) for a in shown_attributes}
    (collection or bpy.context.scene.collection).objects.link(obj)
    mod = obj.modifiers.new(MODIFIER_NAME, "NODES")
    mod.node_group = cloud_node_group()
    set_cloud_display(obj, color_by="depth")
    return obj


def points_in_window(obj: bpy.types.Object, scene_frame: int, trailing_frames: int = 1) -> int:
    """How many points the object shows at `scene_frame` with that trailing window (from the
    per-frame counts stored on build: no geometry evaluation)."""
    frames = np.asarray(obj.get("chutescope_scene_frames", []), dtype=np.int64)
    counts = np.asarray(obj.get("chutescope_frame_counts", []), dtype=np.int64)
    if len(frames) == 0:
        return 0
    lo = np.searchsorted(frames, scene_frame - max(1, trailing_frames) + 1, side="left")
    hi = np.searchsorted(frames, scene_frame, side="right")
    return int(counts[lo:hi].sum())


def scene_clouds(scene: bpy.types.Scene) -> list[bpy.types.Object]:
    """The ChuteScope cloud objects in the scene."""
    return [o for o in scene.objects if o.get("chutescope_role") == "cloud"]


# ---------------------------------------------------------------------------------------------
# Importing a take's clouds


def _take_name(take_root: Path) -> str:
    from ..core.footage.take import TAKE_FILE, load_take

    if (take_root / TAKE_FILE).is_file():
        try:
            return load_take(take_root).name
        except InputError:
            pass
    return take_root.name


def _clouds_collection(scene: bpy.types.Scene, take_name: str) -> bpy.types.Collection:
    """The take's cloud collection, inside the take's collection when the take is imported."""
    from .scene_builder import COLLECTION_PREFIX

    name = f"{COLLECTION_PREFIX}{take_name} clouds"
    coll = bpy.data.collections.get(name)
    parent = bpy.data.collections.get(COLLECTION_PREFIX + take_name)
    if parent is not None and parent.name not in {c.name for c in scene.collection.children_recursive}:
        parent = None
    if coll is None:
        coll = bpy.data.collections.new(name)
    host = parent.children if parent is not None else scene.collection.children
    if coll.name not in host:
        for other in [scene.collection, *scene.collection.children_recursive]:
            if coll.name in other.children:
                other.children.unlink(coll)
        host.link(coll)
    return coll


def cloud_object_name(take_name: str, kind: str) -> str:
    return f"{take_name} {kind} cloud"


def import_take_clouds(take_root: str | Path, kinds: Iterable[str] = KINDS, frames: Iterable[int] | None = None, *,
                       scene: bpy.types.Scene | None = None,
                       scene_frame_of: Callable[[int], int] | int = SCENE_FRAME_OFFSET,
                       collection: bpy.types.Collection | None = None) -> dict[str, bpy.types.Object]:
    """Build the animated clouds of the finished frames of a take (TAKE/analysis/clouds/),
    one object per kind; `frames` limits them to those take frame sets. A re-import replaces
    the earlier objects. Raises InputError when no finished frame is there or a file is bad."""
    take_root = Path(take_root)
    if take_root.is_file():  # take.toml
        take_root = take_root.parent
    scene = scene or bpy.context.scene
    kinds = tuple(kinds)
    for kind in kinds:
        if kind not in KINDS:
            raise InputError(f"unknown cloud kind {kind!r} (kinds: {', '.join(KINDS)})")
    clouds_dir = TakePaths.of(take_root).clouds
    available = finished_frames(clouds_dir)
    if frames is not None:
        wanted = {int(f) for f in frames}
        available = [f for f in available if f in wanted]
    if not available:
        raise InputError("no finished point clouds here" + (" in the frames asked for" if frames is not None else ""),
                         path=clouds_dir, fix="run Reconstruct for the take first")
    per_kind: dict[str, list[tuple[int, Cloud]]] = {kind: [] for kind in kinds}
    for f in available:
        result = read_frame_clouds(frame_file(clouds_dir, f))
        for kind in kinds:
            per_kind[kind].append((result.frame, result.clouds[kind]))
    take_name = _take_name(take_root)
    coll = collection if collection is not None else _clouds_collection(scene, take_name)
    built = {kind: build_animated_cloud(per_kind[kind], kind, cloud_object_name(take_name, kind),
                                        scene_frame_of=scene_frame_of, collection=coll) for kind in kinds}
    for obj in built.values():
        obj["chutescope_take"] = str(take_root)
    apply_scene_display(scene, built.values())
    return built


DISPLAY_SETTINGS = ("visibility", "trailing_frames", "point_radius", "color_by")


def apply_scene_display(scene: bpy.types.Scene, objects: Iterable[bpy.types.Object] | None = None,
                        settings: Iterable[str] = DISPLAY_SETTINGS) -> None:
    """Set the cloud objects' visibility and modifier inputs from the scene's reconstruction
    display settings (the Reconstruction panel), only those named in `settings` (so that a
    colour range set by hand in the modifier survives a change of radius); nothing when the
    add-on is not registered."""
    state = getattr(scene, "chutescope_reconstruction", None)
    if state is None:
        return
    settings = set(settings)
    for obj in (scene_clouds(scene) if objects is None else objects):
        if "visibility" in settings:
            kind = obj.get("chutescope_kind")
            shown = {"pairwise": state.show_pairwise, "triplet": state.show_triplet}.get(kind, True)
            obj.hide_viewport = obj.hide_render = not shown
        set_cloud_display(obj, trailing_frames=state.trailing_frames if "trailing_frames" in settings else None,
                          point_radius=state.point_radius if "point_radius" in settings else None,
                          color_by=state.color_by if "color_by" in settings else None)
