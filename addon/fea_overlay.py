"""The FEA overlay in the scene: the collection "ChuteScope FEA" holding

  * the FEA canopy, one mesh object per step of a time series (one for a single mesh), its
    vertices the FEA coordinates in metres and its matrix the FEA -> world transform of
    TAKE/analysis/fea/alignment.json keyed at every compared frame (location, quaternion,
    scale, linear; a frame without an alignment has no key). A series' steps are shown in
    turn by keyed hide_viewport / hide_render (constant): step j at its frames
    (core/fea/fea_overlay.py series_schedule). A handful of step objects, unlike the ~1000
    contours of addon/skirt_curves.py, so keyed visibility is cheap here. All share the
    semi-transparent material "ChuteScope FEA Surface" (Principled BSDF alpha = the panel's
    Opacity; EEVEE "Blended" render method in 4.2+, the legacy blend_method where it exists;
    the viewport colour's alpha for Solid view);
  * "FEA signed distance": the measured cloud of every compared frame as one mesh of loose
    vertices with the point attributes `frame` (INT, the scene frame) and
    `signed_distance_m` (FLOAT), shown by the Geometry Nodes group "ChuteScope FEA Distance"
    (the trailing-frame selection of addon/geometry_nodes.py, Mesh to Points, the distance
    mapped from [-range, +range] to 0..1 through a blue-white-red ramp: blue inside the FEA
    surface, white on it, red outside). range = the window's 95th percentile of |d| is the
    legend, stored on the object (chutescope_fea_range_m) and shown in the FEA panel; each
    frame's statistics (the comparison.csv columns) are stored on it too
    (chutescope_fea_stats), and updated by Compare Moved Overlay.

Frame set k is scene frame k (as addon/point_cloud.py); the world frame is Blender's world.
"""
from __future__ import annotations

import bpy
import numpy as np

from .animation import INTERPOLATION, fresh_action, key_channel, fcurve_of
from .geometry_nodes import (attribute_material, attribute_output, colour_points_and_output, geometry_node_group, group_input,
                             frame_points, input_identifiers, named_attribute)

COLLECTION_NAME = "ChuteScope FEA"
MESH_ROLE = "fea_mesh"
CLOUD_ROLE = "fea_distance_cloud"
CLOUD_NAME = "FEA signed distance"
SURFACE_MATERIAL = "ChuteScope FEA Surface"
SURFACE_COLOUR = (0.85, 0.55, 0.15)
DISTANCE_MATERIAL = "ChuteScope FEA Distance"
NODE_GROUP_NAME = "ChuteScope FEA Distance"
NODE_GROUP_VERSION = 2
MODIFIER_NAME = "ChuteScope FEA Distance"
DISTANCE_ATTRIBUTE = "signed_distance_m"
COLOR_ATTRIBUTE = "fea_color_value"
DEFAULT_POINT_RADIUS = 0.03
# blue (inside, negative) - white (on the surface) - red (outside, positive): ColorBrewer RdBu ends
DIVERGING_STOPS = ((0.0, (0.020, 0.188, 0.380, 1.0)), (0.25, (0.263, 0.576, 0.765, 1.0)),
                   (0.5, (1.0, 1.0, 1.0, 1.0)), (0.75, (0.839, 0.376, 0.302, 1.0)),
                   (1.0, (0.404, 0.0, 0.051, 1.0)))
STAT_KEYS = ("n_points", "mean_signed_m", "std_m", "rms_m", "p05_m", "p50_m", "p95_m")


# ---------------------------------------------------------------------------------------------
# finding the overlay

def fea_collection(scene, *, fresh: bool = False) -> bpy.types.Collection:
    """The collection "ChuteScope FEA" linked to the scene (emptied when `fresh`)."""
    coll = bpy.data.collections.get(COLLECTION_NAME)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION_NAME)
    if fresh:
        for obj in list(coll.objects):
            data = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            if isinstance(data, bpy.types.Mesh) and data.users == 0:
                bpy.data.meshes.remove(data)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def fea_objects(scene) -> list:
    """The FEA mesh objects in the scene, by step."""
    objs = [o for o in scene.objects if o.get("chutescope_role") == MESH_ROLE]
    return sorted(objs, key=lambda o: int(o.get("chutescope_fea_step_index", 0)))


def distance_cloud(scene):
    for obj in scene.objects:
        if obj.get("chutescope_role") == CLOUD_ROLE:
            return obj
    return None


def fea_object_at(scene, frame: int):
    """The FEA object compared at `frame` (for a series, the step scheduled there), or None."""
    for obj in fea_objects(scene):
        if int(frame) in set(int(k) for k in obj.get("chutescope_fea_frames", [])):
            return obj
    return None


def frame_stats(scene, frame: int) -> dict | None:
    """The statistics of `frame` as the overlay holds them (after Compare Moved Overlay: the
    moved comparison), or None when the frame was not compared."""
    cloud = distance_cloud(scene)
    if cloud is None:
        return None
    stats = cloud.get("chutescope_fea_stats", {}).get(str(int(frame)))
    return None if stats is None else {k: (int(stats[k]) if k == "n_points" else float(stats[k])) for k in STAT_KEYS}


def legend_range_m(scene) -> float | None:
    cloud = distance_cloud(scene)
    return None if cloud is None else float(cloud.get("chutescope_fea_range_m", 0.0))


# ---------------------------------------------------------------------------------------------
# material and node group

def surface_material(opacity: float) -> bpy.types.Material:
    """The shared semi-transparent material of the FEA surface (alpha = opacity)."""
    mat = bpy.data.materials.get(SURFACE_MATERIAL)
    if mat is None:
        mat = bpy.data.materials.new(SURFACE_MATERIAL)
        if mat.node_tree is None:  # Blender < 5.0 creates materials without nodes
            mat.use_nodes = True
    set_opacity(opacity, mat)
    return mat


def set_opacity(opacity: float, mat=None) -> None:
    """Set the FEA surface's opacity (0 clear .. 1 opaque) in every view and render engine."""
    mat = mat or bpy.data.materials.get(SURFACE_MATERIAL)
    if mat is None:
        return
    alpha = float(min(max(opacity, 0.0), 1.0))
    if mat.node_tree is None:
        mat.use_nodes = True
    bsdf = next((n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (*SURFACE_COLOUR, 1.0)
        bsdf.inputs["Alpha"].default_value = alpha
        if "Roughness" in bsdf.inputs:
            bsdf.inputs["Roughness"].default_value = 0.6
    mat.diffuse_color = (*SURFACE_COLOUR, alpha)      # Solid view (Workbench) shows this alpha
    if hasattr(mat, "surface_render_method"):         # EEVEE Next, 4.2+
        mat.surface_render_method = "BLENDED"
    if hasattr(mat, "blend_method"):                  # legacy EEVEE; deprecated in 4.2
        try:
            mat.blend_method = "BLEND"
        except (TypeError, ValueError):
            pass
    for attr, value in (("use_backface_culling", False), ("use_transparency_overlap", True),
                        ("show_transparent_back", True)):
        if hasattr(mat, attr):
            setattr(mat, attr, value)
    mat["chutescope_opacity"] = alpha


def distance_material() -> bpy.types.Material:
    return attribute_material(DISTANCE_MATERIAL, COLOR_ATTRIBUTE, NODE_GROUP_VERSION, (1.0, 1.0, 1.0, 1.0),
                              ramp_stops=DIVERGING_STOPS)


def distance_node_group() -> bpy.types.NodeTree:
    ng, up_to_date = geometry_node_group(NODE_GROUP_NAME, NODE_GROUP_VERSION)
    if up_to_date:
        return ng
    group_input(ng, "Trailing Frames", "NodeSocketInt", 1, min_value=1,
                description="Frames shown up to the current one (1 = the current frame only)")
    group_input(ng, "Point Radius", "NodeSocketFloat", DEFAULT_POINT_RADIUS, min_value=0.0, subtype="DISTANCE",
                description="Radius of each point, metres")
    group_input(ng, "Color Min", "NodeSocketFloat", -0.01,
                description="Signed distance shown blue (inside the FEA surface), metres")
    group_input(ng, "Color Max", "NodeSocketFloat", 0.01,
                description="Signed distance shown red (outside the FEA surface), metres")
    nodes, links = ng.nodes, ng.links
    gin, gout, to_points = frame_points(nodes, links)
    distance = named_attribute(nodes, DISTANCE_ATTRIBUTE, "FLOAT", (-250, -250))
    colour_points_and_output(nodes, links, gin, gout, to_points.outputs["Points"], attribute_output(distance),
                             COLOR_ATTRIBUTE, distance_material())
    ng["chutescope_version"] = NODE_GROUP_VERSION
    return ng


def set_distance_display(obj, *, range_m: float | None = None, trailing_frames: int | None = None,
                         point_radius: float | None = None) -> None:
    mod = obj.modifiers.get(MODIFIER_NAME)
    if mod is None or mod.node_group is None:
        return
    ids = input_identifiers(mod.node_group)
    if range_m is not None:
        mod[ids["Color Min"]], mod[ids["Color Max"]] = -float(range_m), float(range_m)
    if trailing_frames is not None:
        mod[ids["Trailing Frames"]] = max(1, int(trailing_frames))
    if point_radius is not None:
        mod[ids["Point Radius"]] = float(point_radius)
    obj.update_tag()


def distance_display(obj) -> dict:
    mod = obj.modifiers.get(MODIFIER_NAME)
    return {name: mod[ident] for name, ident in input_identifiers(mod.node_group).items() if ident in mod}


# ---------------------------------------------------------------------------------------------
# building

def _mesh_from_arrays(name: str, vertices, triangles) -> bpy.types.Mesh:
    v = np.ascontiguousarray(vertices, np.float32).reshape(-1, 3)
    t = np.ascontiguousarray(triangles, np.int32).reshape(-1, 3)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(v))
    mesh.vertices.foreach_set("co", v.ravel())
    mesh.loops.add(t.size)
    mesh.loops.foreach_set("vertex_index", t.ravel())
    mesh.polygons.add(len(t))
    mesh.polygons.foreach_set("loop_start", np.arange(0, t.size, 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    return mesh


def _decompose(matrices):
    """(location (n,3), quaternion (n,4, sign-continuous), scale (n,3)) of 4x4 matrices."""
    from mathutils import Matrix

    loc, quat, scale = [], [], []
    previous = None
    for T in matrices:
        lo, q, s = Matrix(np.asarray(T, float).tolist()).decompose()
        q = np.array([q.w, q.x, q.y, q.z])
        if previous is not None and q @ previous < 0:
            q = -q
        previous = q
        loc.append(tuple(lo))
        quat.append(q)
        scale.append(tuple(s))
    return (np.array(loc, float).reshape(-1, 3), np.array(quat, float).reshape(-1, 4),
            np.array(scale, float).reshape(-1, 3))


def key_transforms(obj, frames, matrices, *, visible: dict | None = None) -> None:
    """Key obj's matrix (location, rotation quaternion, scale; linear) at each scene frame from
    its 4x4 world matrix, and (visible: {frame: bool}) hide_viewport / hide_render (constant).
    Earlier animation of obj is replaced."""
    frames = np.asarray(frames, np.float64).ravel()
    loc, quat, scale = _decompose(matrices)
    obj.rotation_mode = "QUATERNION"
    if len(frames):
        obj.location, obj.rotation_quaternion, obj.scale = loc[0].tolist(), quat[0].tolist(), scale[0].tolist()
    new_fcurve = fresh_action(obj, f"{obj.name} FEA placement")
    linear = INTERPOLATION["LINEAR"]
    for data_path, values in (("location", loc), ("rotation_quaternion", quat), ("scale", scale)):
        for axis in range(values.shape[1]):
            key_channel(new_fcurve, data_path, axis, frames, values[:, axis], linear, "Object Transforms")
    if visible:
        vis_frames = np.array(sorted(visible), np.float64)
        hidden = np.array([0.0 if visible[int(k)] else 1.0 for k in vis_frames])
        for data_path in ("hide_viewport", "hide_render"):
            key_channel(new_fcurve, data_path, 0, vis_frames, hidden, INTERPOLATION["CONSTANT"], "Visibility")


def key_transform_at(obj, frame: int, matrix) -> None:
    """Replace (or add) obj's placement keys at one scene frame with `matrix`."""
    loc, quat, scale = _decompose([matrix])
    if obj.rotation_mode != "QUATERNION":
        obj.rotation_mode = "QUATERNION"
    obj.location, obj.rotation_quaternion, obj.scale = loc[0].tolist(), quat[0].tolist(), scale[0].tolist()
    for data_path, values in (("location", loc[0]), ("rotation_quaternion", quat[0]), ("scale", scale[0])):
        for axis, value in enumerate(values):
            fc = fcurve_of(obj, data_path, axis)
            if fc is None:
                obj.keyframe_insert(data_path, index=axis, frame=frame)
                fc = fcurve_of(obj, data_path, axis)
            key = fc.keyframe_points.insert(frame, float(value))   # replaces a key at that frame
            key.interpolation = "LINEAR"
            fc.update()


def _build_step_object(step: dict, index: int, n_steps: int, coll, material, transforms: dict,
                       step_of_frame: dict, meta: dict) -> bpy.types.Object:
    name = "FEA canopy" if n_steps == 1 else f"FEA canopy step {step['key']}"
    mesh = _mesh_from_arrays(name, step["vertices"], step["triangles"])
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    coll.objects.link(obj)
    obj["chutescope_role"] = MESH_ROLE
    obj["chutescope_fea_step_index"] = index
    obj["chutescope_fea_step"] = "" if step["key"] is None else str(step["key"])
    obj["chutescope_fea_mesh"] = str(step["path"])
    obj["chutescope_fea_frames"] = [int(k) for k in step["frames"]]
    for key, value in meta.items():
        obj[key] = value
    frames = sorted(step["frames"])
    visible = None
    if n_steps > 1:
        visible = {int(k): step_of_frame[k] == index for k in sorted(step_of_frame)}
    if frames:
        key_transforms(obj, frames, [transforms[k] for k in frames], visible=visible)
    else:  # a step no frame is compared with: shown nowhere
        obj.hide_viewport = obj.hide_render = True
    return obj


def build_distance_cloud(frames: dict, range_m: float, coll, *, point_radius: float = DEFAULT_POINT_RADIUS,
                         trailing_frames: int = 1) -> bpy.types.Object:
    """One mesh of every compared frame's points, attribute `signed_distance_m` and `frame`."""
    order = sorted(frames)
    counts = np.array([len(frames[k]["xyz"]) for k in order], np.int64)
    n = int(counts.sum())
    xyz = np.zeros((0, 3), np.float32)
    d = np.zeros(0, np.float32)
    if n:
        xyz = np.concatenate([np.asarray(frames[k]["xyz"], np.float32) for k in order])
        d = np.concatenate([np.asarray(frames[k]["distances"], np.float32) for k in order])
    mesh = bpy.data.meshes.new(CLOUD_NAME)
    if n:
        mesh.vertices.add(n)
        mesh.attributes["position"].data.foreach_set("vector", np.ascontiguousarray(xyz).ravel())
    frame_attr = mesh.attributes.new("frame", "INT", "POINT")
    frame_attr.data.foreach_set("value", np.repeat(np.array(order, np.int32), counts))
    dist_attr = mesh.attributes.new(DISTANCE_ATTRIBUTE, "FLOAT", "POINT")
    dist_attr.data.foreach_set("value", np.ascontiguousarray(d))
    mesh.update()
    obj = bpy.data.objects.new(CLOUD_NAME, mesh)
    coll.objects.link(obj)
    obj["chutescope_role"] = CLOUD_ROLE
    obj["chutescope_scene_frames"] = [int(k) for k in order]
    obj["chutescope_frame_counts"] = counts.astype(np.int32).tolist()
    obj["chutescope_fea_range_m"] = float(range_m)
    obj["chutescope_fea_stats"] = {str(k): {c: float(frames[k]["stats"][c]) for c in STAT_KEYS} for k in order}
    obj["chutescope_fea_moved_frames"] = []
    mod = obj.modifiers.new(MODIFIER_NAME, "NODES")
    mod.node_group = distance_node_group()
    set_distance_display(obj, range_m=range_m, trailing_frames=trailing_frames, point_radius=point_radius)
    return obj


def build_fea_overlay(scene, result: dict, *, opacity: float = 0.35, take_path: str = "") -> dict:
    """The collection "ChuteScope FEA" from core/fea/fea_overlay.prepare_overlay's result (an
    earlier overlay replaced). Returns {"meshes": [objects], "cloud": object}."""
    coll = fea_collection(scene, fresh=True)
    material = surface_material(opacity)
    meta = {"chutescope_fea_units": result["units"], "chutescope_fea_align": result["align"],
            "chutescope_fea_kind": result["kind"], "chutescope_take": take_path,
            "chutescope_fea_source": result["mesh"]}
    steps = result["steps"]
    meshes = [_build_step_object(step, j, len(steps), coll, material, result["transforms"],
                                 result["step_of_frame"], meta) for j, step in enumerate(steps)]
    recon = getattr(scene, "chutescope_reconstruction", None)
    radius = float(recon.point_radius) if recon is not None else DEFAULT_POINT_RADIUS
    cloud = build_distance_cloud(result["frames"], result["range_m"], coll, point_radius=radius)
    for key, value in meta.items():
        cloud[key] = value
    return {"meshes": meshes, "cloud": cloud}


def frame_distances(cloud, frame: int) -> np.ndarray:
    """The `signed_distance_m` values of one frame's points on the cloud object."""
    start, stop = _frame_slice(cloud, frame)
    d = np.empty(len(cloud.data.vertices), np.float32)
    cloud.data.attributes[DISTANCE_ATTRIBUTE].data.foreach_get("value", d)
    return d[start:stop]


def _frame_slice(cloud, frame: int) -> tuple[int, int]:
    frames = [int(k) for k in cloud.get("chutescope_scene_frames", [])]
    counts = [int(c) for c in cloud.get("chutescope_frame_counts", [])]
    if int(frame) not in frames:
        raise KeyError(frame)
    i = frames.index(int(frame))
    start = int(sum(counts[:i]))
    return start, start + counts[i]


def update_frame(cloud, frame: int, distances, stats: dict, *, moved: bool = True) -> None:
    """Write one frame's new signed distances and statistics on the cloud object."""
    start, stop = _frame_slice(cloud, frame)
    d = np.asarray(distances, np.float32).ravel()
    if len(d) != stop - start:
        raise ValueError(f"frame {frame}: {len(d)} distances for the {stop - start} points shown")
    attr = cloud.data.attributes[DISTANCE_ATTRIBUTE]
    allv = np.empty(len(cloud.data.vertices), np.float32)
    attr.data.foreach_get("value", allv)
    allv[start:stop] = d
    attr.data.foreach_set("value", allv)
    cloud.data.update()
    table = dict(cloud.get("chutescope_fea_stats", {}))
    table[str(int(frame))] = {c: float(stats[c]) for c in STAT_KEYS}
    cloud["chutescope_fea_stats"] = table
    if moved:
        cloud["chutescope_fea_moved_frames"] = sorted(set(int(k) for k in cloud.get("chutescope_fea_moved_frames", []))
                                                      | {int(frame)})
    cloud.update_tag()


# ---------------------------------------------------------------------------------------------
# why a button is greyed out

def overlay_unavailable(context) -> str | None:
    """Why Overlay FEA cannot run now, or None."""
    from ..core.reconstruction.cloud_store import finished_frames
    from .job_operator import take_unavailable
    from .take_cache import scene_take

    reason = take_unavailable(context)
    if reason:
        return reason
    state = context.scene.chutescope_fea
    take = scene_take(context.scene)
    clouds = take.paths.clouds
    if not (clouds.is_dir() and finished_frames(clouds)):
        return "The take has no point clouds: Reconstruct first"
    if state.align != "none" and not (take.paths.tracks / "vent.csv").is_file():
        return "No vent track (needed to align): Track Vent first, or Align None"
    if not state.mesh_path.strip():
        return "Choose the FEA mesh (file, folder of steps or .pvd)"
    return None


def compare_unavailable(context) -> str | None:
    """Why Compare Moved Overlay cannot run now, or None."""
    scene = context.scene
    if not fea_objects(scene) or distance_cloud(scene) is None:
        return "No FEA overlay yet: press Overlay FEA"
    if fea_object_at(scene, scene.frame_current) is None:
        return f"Frame {scene.frame_current} was not compared with the FEA mesh"
    return None


_MESH_CACHE: dict = {}   # (path, mtime, units) -> SurfaceMesh: a moved comparison re-reads nothing


def cached_mesh(path: str, units: str):
    import os

    from ..core.meshes.fea_mesh import read_fea_mesh

    try:
        stamp = os.stat(path).st_mtime_ns
    except OSError:
        stamp = None
    key = (path, stamp, units)
    if stamp is None or key not in _MESH_CACHE:
        mesh = read_fea_mesh(path, units=units)   # raises InputError naming the file
        _MESH_CACHE.clear()
        _MESH_CACHE[key] = mesh
    return _MESH_CACHE[key]


def compare_moved_overlay(scene, frame: int) -> tuple[dict, dict | None]:
    """Frame `frame` compared again under the FEA object's matrix as the user left it: the
    cloud's colours and the frame's statistics follow, and the placement is keyed at the frame.
    Returns (the new statistics, those before)."""
    from ..core.errors import InputError
    from ..core.fea.fea_overlay import compare_at_transform
    from .take_cache import scene_take

    obj, cloud = fea_object_at(scene, frame), distance_cloud(scene)
    if obj is None or cloud is None:
        raise InputError(f"frame {frame} has no FEA overlay", fix="press Overlay FEA first")
    T = np.array(obj.matrix_world, dtype=float)
    root = cloud.get("chutescope_take", "") or str(scene_take(scene).root)
    units, mesh_path = obj.get("chutescope_fea_units", "m"), obj["chutescope_fea_mesh"]
    try:
        res = compare_at_transform(root, mesh_path, frame, T, units=units,
                                   kind=obj.get("chutescope_fea_kind", "triplet"), mesh=cached_mesh(mesh_path, units))
        before = frame_stats(scene, frame)
        update_frame(cloud, frame, res["distances"], res["stats"])
    except ValueError as exc:
        raise InputError(f"{exc}: the cloud changed since the overlay was built",
                         fix="press Overlay FEA again") from exc
    key_transform_at(obj, frame, T)
    return res["stats"], before
