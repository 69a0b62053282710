"""Registration of the Blender layer: properties and preferences (addon/), operators (operators/),
panels (panels/), in the order Blender needs them.

Without the Python packages the core needs (numpy and OpenCV among them), only the
preferences and a panel saying what is missing and how to get it are registered, so that
Blender starts and the user is told, instead of the add-on failing to enable."""
import bpy

from .addon import compat, preferences

_registered: list = []


def _modules():
    from .addon import properties
    from .operators import calibrate_rig, cancel_job, clip_guidance, export, fea, import_take, look_through, products
    from .operators import reconstruct, report, series, track
    from .panels import calibration_panel, export_panel, fea_panel, products_panel, reconstruction_panel
    from .panels import take_panel, tracking_panel

    return (properties, import_take, look_through, calibrate_rig, reconstruct, track, clip_guidance, take_panel,
            calibration_panel, reconstruction_panel, tracking_panel, products, report, series, products_panel, fea,
            fea_panel, export, export_panel,
            cancel_job)


def register():
    compat.drop_multiprocessing_main_alias()
    compat.point_worker_processes_at_blenders_python()
    modules = [preferences]
    missing = [dist for _module, dist, version in preferences.check_dependencies() if version is None]
    if missing:
        from .panels import missing_dependencies_panel

        modules.append(missing_dependencies_panel)
        print(f"ChuteScope: missing Python packages {', '.join(missing)}; to get them: "
              f"{preferences.missing_dependencies_fix()}")
    else:
        modules.extend(_modules())
    for module in modules:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
        if hasattr(module, "register"):
            module.register()
        _registered.append(module)


def unregister():
    if _registered and _registered[-1] is not preferences:   # the full add-on: no job outlives it
        from .addon.job_operator import stop_all_jobs

        stop_all_jobs()
    while _registered:
        module = _registered.pop()
        if hasattr(module, "unregister"):
            module.unregister()
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
