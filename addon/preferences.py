"""Add-on preferences: worker count, the footage cache, default SIFT settings, a Dask
scheduler, and a check of the Python packages the core needs (what is missing and how to get
it). Tests register the add-on without addon_utils, where Blender keeps no preferences for
it: settings() then gives the defaults."""

import importlib.metadata
import importlib.util
from types import SimpleNamespace

import bpy

from ..core.reconstruction.sift_options import SiftOptions
from ..core.runtime.worker_bootstrap import PACKAGE

# the add-on's module name: "chutescope" as a legacy add-on, "bl_ext.<repo>.chutescope" as an extension
ADDON_ID = PACKAGE

# import name -> distribution name, for the packages the core imports (numpy comes with Blender)
DEPENDENCIES = {
    "numpy": "numpy", "cv2": "opencv-contrib-python-headless", "scipy": "scipy", "pycolmap": "pycolmap",
    "open3d": "open3d", "shapely": "shapely", "meshio": "meshio", "matplotlib": "matplotlib",
    "jinja2": "Jinja2", "tomli_w": "tomli-w", "tqdm": "tqdm", "dask": "dask", "pycpd": "pycpd",
}
_SIFT = SiftOptions()
_dependency_report: list[tuple[str, str, str | None]] | None = None


class ChuteScopePreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    workers: bpy.props.IntProperty(
        name="Workers", default=0, min=0, max=256,
        description="Worker processes for per-frame work when a step's own Workers is 0 (0 = one per usable CPU)")
    cache_dir: bpy.props.StringProperty(
        name="Footage Cache", subtype="DIR_PATH", default="",
        description="Folder for the re-timed display footage Import Take writes (empty = inside the take: "
                    "TAKE/analysis/blender/footage); a take gets its own subfolder")
    scheduler: bpy.props.StringProperty(
        name="Dask Scheduler", default="",
        description="Address of a Dask scheduler (tcp://host:8786) to run the per-frame work on a cluster "
                    "(empty = worker processes on this machine)")
    sift_max_features: bpy.props.IntProperty(
        name="Max Features", default=_SIFT.max_features, min=0,
        description="SIFT features kept per image, strongest first (0 = every feature found)")
    sift_contrast_threshold: bpy.props.FloatProperty(
        name="Contrast Threshold", default=_SIFT.contrast_threshold, min=0.0, soft_max=0.1, precision=3,
        description="SIFT contrast threshold (OpenCV's default 0.04 finds too few features on dark fabric)")
    sift_edge_threshold: bpy.props.FloatProperty(
        name="Edge Threshold", default=_SIFT.edge_threshold, min=1.0, soft_max=30.0,
        description="SIFT edge threshold: larger keeps more edge-like features")
    sift_gamma: bpy.props.FloatProperty(
        name="Gamma", default=_SIFT.gamma, min=0.05, max=4.0,
        description="8-bit mapping brightness**gamma before SIFT (below 1 stretches a dark canopy)")

    def draw(self, context):
        layout = self.layout
        col = layout.column()
        col.prop(self, "workers")
        col.prop(self, "cache_dir")
        col.prop(self, "scheduler")
        box = layout.box()
        box.label(text="Default SIFT settings (Reconstruct)")
        box.prop(self, "sift_max_features")
        box.prop(self, "sift_contrast_threshold")
        box.prop(self, "sift_edge_threshold")
        box.prop(self, "sift_gamma")
        draw_dependencies(layout.box())


def settings(context=None) -> SimpleNamespace | ChuteScopePreferences:
    """The add-on's preferences, or their defaults when Blender keeps none for it."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_ID)
    if addon is not None and addon.preferences is not None:
        return addon.preferences
    return SimpleNamespace(**{name: prop.default for name, prop in ChuteScopePreferences.bl_rna.properties.items()
                              if name != "rna_type" and hasattr(prop, "default")})


def footage_cache_dir(prefs, take):
    """Where Import Take writes the take's display footage: None = inside the take."""
    if not prefs.cache_dir:
        return None
    from pathlib import Path

    return Path(bpy.path.abspath(prefs.cache_dir)) / take.name / "footage"


def job_workers(step_workers: int, prefs) -> int | None:
    """Worker processes for a step's per-frame work: the step's own count, else the
    preferences', else automatic — every usable CPU under `blender -b` (None), and all but one
    in the UI, which keeps a CPU for Blender's own drawing while the job runs."""
    if step_workers or prefs.workers:
        return step_workers or prefs.workers
    if bpy.app.background:
        return None
    from ..core.runtime.frame_runner import usable_cpus

    return max(1, usable_cpus() - 1)


def _as_typed(value: float) -> float:
    """A float property's value as the user typed it: Blender stores single precision, and
    0.02 must reach SIFT as the command line's 0.02, not 0.0199999995."""
    return float(f"{value:.6g}")


def sift_options(prefs) -> SiftOptions:
    return SiftOptions(max_features=prefs.sift_max_features,
                       contrast_threshold=_as_typed(prefs.sift_contrast_threshold),
                       edge_threshold=_as_typed(prefs.sift_edge_threshold), gamma=_as_typed(prefs.sift_gamma))


def check_dependencies() -> list[tuple[str, str, str | None]]:
    """(import name, distribution, installed version or None) of every package the core needs."""
    report = []
    for module, dist in DEPENDENCIES.items():
        if importlib.util.find_spec(module) is None:
            report.append((module, dist, None))
            continue
        try:
            version = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            version = "installed"
        report.append((module, dist, version))
    return report


def missing_dependencies_fix() -> str:
    if ADDON_ID.startswith("bl_ext."):
        return "install the ChuteScope extension zip built for this platform (bin/chutescope dist): it bundles them"
    return ("run tools/setup.sh in the ChuteScope checkout and add its .venv site-packages to Blender's "
            "sys.path, or pip install -r requirements.txt with Blender's Python")


def draw_dependencies(box) -> None:
    global _dependency_report
    row = box.row()
    row.label(text="Python packages", icon="SCRIPT")
    row.operator("chutescope.check_dependencies", text="Check Again", icon="FILE_REFRESH")
    if _dependency_report is None:
        _dependency_report = check_dependencies()
    missing = [dist for _m, dist, version in _dependency_report if version is None]
    grid = box.grid_flow(columns=2, even_columns=True)
    for module, dist, version in _dependency_report:
        grid.label(text=f"{dist} {version}" if version else f"{dist}: missing",
                   icon="CHECKMARK" if version else "ERROR")
    if missing:
        box.label(text=f"Missing: {', '.join(missing)}", icon="ERROR")
        box.label(text="To get them: " + missing_dependencies_fix())


class CHUTESCOPE_OT_check_dependencies(bpy.types.Operator):
    """Look again for the Python packages ChuteScope needs, and report what is missing"""

    bl_idname = "chutescope.check_dependencies"
    bl_label = "Check Dependencies"

    def execute(self, context):
        global _dependency_report
        _dependency_report = check_dependencies()
        missing = [dist for _m, dist, version in _dependency_report if version is None]
        if missing:
            self.report({"WARNING"}, f"missing: {', '.join(missing)}; to get them: {missing_dependencies_fix()}")
        else:
            self.report({"INFO"}, f"all {len(_dependency_report)} packages ChuteScope needs are installed")
        return {"FINISHED"}


CLASSES = (ChuteScopePreferences, CHUTESCOPE_OT_check_dependencies)
