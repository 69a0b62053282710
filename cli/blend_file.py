"""A .blend of a take, built blocking and without UI: for `blender -b`, the bpy module and the
command line (`blend`, `demo`)."""
from __future__ import annotations

import os
from pathlib import Path

import bpy

from ..core.footage.take import load_take


def build_blend(take_path: str | Path, blend_path: str | Path, *, footage: bool = True, results: bool = False) -> dict:
    """Build the take's scene in a fresh file and save it to blend_path (written atomically);
    with `results`, the take's results on disk too (clouds, track empties, product keys)."""
    from ..addon.scene_builder import build_take_scene
    from ..registration import register, unregister

    take = load_take(take_path)
    take.validate()  # before touching the open file: a bad take changes nothing
    bpy.ops.wm.read_homefile(use_empty=True)
    registered = hasattr(bpy.types.Scene, "chutescope")
    if not registered:
        register()
    try:
        built = build_take_scene(take, bpy.context.scene, footage=footage)
        built["imported"] = import_results(bpy.context.scene, take, built["notes"]) if results else []
        blend_path = Path(blend_path).resolve()
        blend_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = blend_path.with_name(f".{blend_path.stem}.partial.blend")
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), check_existing=False, relative_remap=False)
        os.replace(tmp, blend_path)
    finally:
        if not registered:
            unregister()
    return {"blend": blend_path, "cameras": list(built["cameras"]), "n_sets": built["time_base"]["n_sets"],
            "notes": built["notes"], "imported": built["imported"]}


def import_results(scene, take, notes: list) -> list[str]:
    """Whatever results the take has on disk, into the scene: the animated clouds, the track
    empties, the product keys and skirt curves. A result that is missing or unreadable is a note,
    and the others still come in."""
    from ..core.errors import ChuteScopeError
    from ..addon.point_cloud import import_take_clouds
    from ..addon.product_keys import import_take_products
    from ..addon.track_empties import import_take_tracks

    imported = []
    steps = (("clouds", take.paths.clouds, lambda: [", ".join(import_take_clouds(take.root, scene=scene))]),
             ("tracks", take.paths.tracks, lambda: import_take_tracks(scene, take, warn=notes.append)),
             ("products", take.paths.products, lambda: import_take_products(scene, take)))
    for what, folder, run in steps:
        if not folder.is_dir():
            continue
        try:
            imported += [f"{what}: {line}" for line in run()]
        except ChuteScopeError as exc:
            notes.append(f"{what} not imported: {exc}")
    return imported
