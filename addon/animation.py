"""Bulk keyframes: one F-curve per channel filled with foreach_set, never keyframe_insert per
frame (hundreds of times slower for tracks of thousands of frames).

Blender 4.4+ stores F-curves in slotted actions (action → slot → channelbag; 5.0 removed
`Action.fcurves`); 4.2–4.3 and older keep them on the action. The path is picked by what the
running Blender has, not by its version number.
"""
from __future__ import annotations

import bpy
import numpy as np

INTERPOLATION = {"CONSTANT": 0, "LINEAR": 1, "BEZIER": 2}  # RNA enum values of Keyframe.interpolation


def fresh_action(obj: bpy.types.Object, name: str):
    """A new empty action assigned to obj (the previous one removed when nothing else uses
    it); returns new_fcurve(data_path, index, group)."""
    adt = obj.animation_data or obj.animation_data_create()
    old = adt.action
    adt.action = None
    if old is not None and old.users == 0:
        bpy.data.actions.remove(old)
    action = bpy.data.actions.new(name)
    try:
        from bpy_extras.anim_utils import action_ensure_channelbag_for_slot
    except ImportError:
        action_ensure_channelbag_for_slot = None
    if action_ensure_channelbag_for_slot is not None and hasattr(action, "slots"):
        slot = action.slots.new(id_type=getattr(obj, "id_type", "OBJECT"), name=obj.name)
        adt.action = action
        adt.action_slot = slot
        fcurves = action_ensure_channelbag_for_slot(action, slot).fcurves
        return lambda path, index, group: fcurves.new(path, index=index, group_name=group)
    adt.action = action
    return lambda path, index, group: action.fcurves.new(path, index=index, action_group=group)


def key_channel(new_fcurve, data_path: str, index: int, frames: np.ndarray, values: np.ndarray,
                 interpolation: int, group: str) -> None:
    keep = np.isfinite(values)
    fc = new_fcurve(data_path, index, group)
    n = int(keep.sum())
    if n == 0:
        return
    co = np.empty((n, 2), np.float32)
    co[:, 0] = frames[keep]
    co[:, 1] = values[keep]
    points = fc.keyframe_points
    points.add(n)
    points.foreach_set("co", co.ravel())
    points.foreach_set("interpolation", np.full(n, interpolation, np.int32))
    fc.update()  # sorts the keys and computes their handles


def key_track(obj: bpy.types.Object, frames, location, props: dict | None = None, *,
              action_name: str | None = None, interpolation: str = "LINEAR") -> bpy.types.Action:
    """Animate obj: location (n, 3) at scene frames (n,); a row with any NaN (a rejected
    frame) gets no key. props: name -> (n,) values keyed as custom properties of obj (created
    here, so they show in the Graph Editor), NaN = no key. Earlier animation of obj is
    replaced. Linear interpolation: a measured track must not overshoot between frames."""
    frames = np.asarray(frames, np.float64).ravel()
    location = np.asarray(location, np.float64).reshape(-1, 3)
    if len(location) != len(frames):
        raise ValueError(f"{len(frames)} frames but {len(location)} locations")
    code = INTERPOLATION[interpolation]
    new_fcurve = fresh_action(obj, action_name or f"{obj.name} track")
    rejected = ~np.all(np.isfinite(location), axis=1)
    first = location[~rejected][0] if (~rejected).any() else None
    if first is not None:
        obj.location = first.tolist()  # the unanimated value, should the action be removed
    for axis in range(3):
        values = np.where(rejected, np.nan, location[:, axis])
        key_channel(new_fcurve, "location", axis, frames, values, code, "Object Transforms")
    for name, values in (props or {}).items():
        values = np.asarray(values, np.float64).ravel()
        if len(values) != len(frames):
            raise ValueError(f"property {name!r}: {len(values)} values for {len(frames)} frames")
        finite = values[np.isfinite(values)]
        obj[name] = float(finite[0]) if len(finite) else 0.0
        key_channel(new_fcurve, f'["{name}"]', 0, frames, values, code, "")
    return obj.animation_data.action


def key_pose(obj: bpy.types.Object, frames, location, quaternion, props: dict | None = None, *,
             action_name: str | None = None) -> None:
    """Animate obj's location (n, 3) and rotation quaternion (n, 4: w, x, y, z) at scene frames
    (a moving camera: a gimbal's pointing); props: name -> (frames, values) keyed as custom
    properties, NaN = no key. Earlier animation of obj is replaced."""
    frames = np.asarray(frames, np.float64).ravel()
    location = np.asarray(location, np.float64).reshape(-1, 3)
    quaternion = np.asarray(quaternion, np.float64).reshape(-1, 4)
    obj.rotation_mode = "QUATERNION"
    new_fcurve = fresh_action(obj, action_name or f"{obj.name} pointing")
    code = INTERPOLATION["LINEAR"]
    if len(frames):
        obj.location = location[0].tolist()
        obj.rotation_quaternion = quaternion[0].tolist()
    for axis in range(3):
        key_channel(new_fcurve, "location", axis, frames, location[:, axis], code, "Object Transforms")
    for axis in range(4):
        key_channel(new_fcurve, "rotation_quaternion", axis, frames, quaternion[:, axis], code, "Object Transforms")
    for name, (prop_frames, values) in (props or {}).items():
        values = np.asarray(values, np.float64).ravel()
        finite = values[np.isfinite(values)]
        obj[name] = float(finite[0]) if len(finite) else 0.0
        key_channel(new_fcurve, f'["{name}"]', 0, np.asarray(prop_frames, np.float64).ravel(), values, code, "")


def key_property(id_block, data_path: str, frames, values, *, action_name: str) -> None:
    """Animate one float property of any ID (e.g. a camera's `lens` for zoom) at scene frames."""
    frames = np.asarray(frames, np.float64).ravel()
    values = np.asarray(values, np.float64).ravel()
    new_fcurve = fresh_action(id_block, action_name)
    key_channel(new_fcurve, data_path, 0, frames, values, INTERPOLATION["LINEAR"], "")


def fcurve_of(obj: bpy.types.Object, data_path: str, index: int = 0):
    """The F-curve animating data_path[index] of obj, or None (either action layout)."""
    adt = obj.animation_data
    action = adt.action if adt else None
    if action is None:
        return None
    if hasattr(action, "fcurves") and not hasattr(action, "layers"):
        return action.fcurves.find(data_path, index=index)
    from bpy_extras.anim_utils import action_get_channelbag_for_slot

    bag = action_get_channelbag_for_slot(action, adt.action_slot)
    return bag.fcurves.find(data_path, index=index) if bag else None
