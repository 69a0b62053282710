"""The calibration footage with its detections behind each camera, and back to the take's footage."""
import bpy

from .compat import show_behind_the_scene


def toggle_detections(scene, take) -> bool:
    """Show the detection overlays (calibration.calibration_overlay) behind each camera, or, when
    they show, the take's footage again. Returns whether the detections show now."""
    from ..core.calibration.calibration_overlay import write_overlays
    from .scene_builder import take_cameras

    showing = scene.chutescope_calibration.showing_detections
    first = {} if showing else write_overlays(take.paths.calibration, take.calibration_sources, take.calibration_board)
    for name, obj in take_cameras(scene).items():
        backgrounds = obj.data.background_images
        overlay = next((bg for bg in backgrounds if bg.clip and bg.clip.name.endswith(":detections")), None)
        if not showing and name in first:
            if overlay is None:
                overlay = backgrounds.new()
                overlay.source = "MOVIE_CLIP"
                overlay.clip = bpy.data.movieclips.load(str(first[name]))
                overlay.clip.name = f"{name}:detections"
                overlay.frame_method = "STRETCH"
                show_behind_the_scene(overlay)
            overlay.clip.frame_start = 0
            overlay.show_background_image = True
            obj.data.show_background_images = True
        for bg in backgrounds:  # the take's footage: hidden while the detections show
            if not (bg.clip and bg.clip.name.endswith(":detections")):
                bg.show_background_image = showing
        if showing and overlay is not None:
            overlay.show_background_image = False
    scene.chutescope_calibration.showing_detections = not showing
    return not showing
