"""Blocking, UI-free jobs for `blender -b`, the bpy module and the command line."""
from __future__ import annotations

import os
from pathlib import Path

import bpy

from ..core.take import load_take


def build_blend(take_path: str | Path, blend_path: str | Path, *, footage: bool = True) -> dict:
    """Build the take's scene in a fresh file and save it to blend_path (written atomically)."""
    from .. import register, unregister
    from .scene_builder import build_take_scene

    take = load_take(take_path)
    take.validate()  # before touching the open file: a bad take changes nothing
    bpy.ops.wm.read_homefile(use_empty=True)
    registered = hasattr(bpy.types.Scene, "chutescope")
    if not registered:
        register()
    try:
        built = build_take_scene(take, bpy.context.scene, footage=footage)
        blend_path = Path(blend_path).resolve()
        blend_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = blend_path.with_name(f".{blend_path.stem}.partial.blend")
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), check_existing=False, relative_remap=False)
        os.replace(tmp, blend_path)
    finally:
        if not registered:
            unregister()
    return {"blend": blend_path, "cameras": list(built["cameras"]), "n_sets": built["time_base"]["n_sets"],
            "notes": built["notes"]}
