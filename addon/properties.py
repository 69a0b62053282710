"""Scene-level state of ChuteScope, shown by the panels."""
import bpy


class ChuteScopeSceneState(bpy.types.PropertyGroup):
    take_path: bpy.props.StringProperty(name="Take", subtype="FILE_PATH",
                                        description="take.toml of the take in this scene")
    take_name: bpy.props.StringProperty(name="Take name")
    n_sets: bpy.props.IntProperty(name="Frame sets", description="Synchronized frame sets in the time base")
    dropped_frames: bpy.props.IntProperty(name="Dropped frames",
                                          description="Frames the cameras dropped, found by resequencing")
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")
    # the last long job run from the UI: how responsive the UI stayed while it ran
    job_label: bpy.props.StringProperty(name="Last Job")
    job_ticks: bpy.props.IntProperty(name="Timer Ticks", description="Timer ticks the last job's modal loop saw")
    job_max_tick_gap_ms: bpy.props.FloatProperty(
        name="Longest UI Gap", precision=1,
        description="Longest time between two timer ticks while the last job ran, milliseconds "
                    "(how long the UI could not redraw)")
    job_max_handler_ms: bpy.props.FloatProperty(
        name="Longest Handler", precision=1,
        description="Longest time ChuteScope's own code took on one timer tick of the last job, milliseconds "
                    "(the rest of a gap is Blender redrawing)")


class ChuteScopeCameraResult(bpy.types.PropertyGroup):
    name: bpy.props.StringProperty(name="Camera")
    rms_px: bpy.props.FloatProperty(name="RMS", description="Reprojection error of the calibration, pixels")
    views: bpy.props.IntProperty(name="Views", description="Board views used")
    fx: bpy.props.FloatProperty(name="fx")
    fy: bpy.props.FloatProperty(name="fy")


class ChuteScopeCalibrationState(bpy.types.PropertyGroup):
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")
    rms_px: bpy.props.FloatProperty(name="RMS", description="Reprojection error over all points, pixels")
    warn_px: bpy.props.FloatProperty(name="Warn above", default=0.5, min=0.0,
                                     description="Warn when a camera's reprojection error exceeds this, pixels")
    model: bpy.props.EnumProperty(name="Distortion", default="k1k2p1p2k3", items=[
        ("k1k2", "k1 k2", "Radial, two terms"), ("k1k2p1p2", "k1 k2 p1 p2", "Radial and tangential"),
        ("k1k2p1p2k3", "k1 k2 p1 p2 k3", "OpenCV's five-term model"), ("rational", "Rational", "k1..k6, p1 p2")])
    report_path: bpy.props.StringProperty(name="Report", subtype="FILE_PATH")
    progress: bpy.props.StringProperty(name="Progress")
    showing_detections: bpy.props.BoolProperty(name="Showing detections", default=False)
    cameras: bpy.props.CollectionProperty(type=ChuteScopeCameraResult)


def _display_updater(*settings):
    def update(self, context):
        from .point_cloud import apply_scene_display

        apply_scene_display(context.scene, settings=settings)
    return update


class ChuteScopeReconstructionState(bpy.types.PropertyGroup):
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")
    progress: bpy.props.StringProperty(name="Progress")
    use_frame_range: bpy.props.BoolProperty(name="Frame Range", default=False,
                                            description="Reconstruct only the frame sets from First to Last "
                                                        "(otherwise every frame set of the take)")
    frame_first: bpy.props.IntProperty(name="First", default=0, min=0, description="First frame set to reconstruct")
    frame_last: bpy.props.IntProperty(name="Last", default=0, min=0, description="Last frame set to reconstruct")
    workers: bpy.props.IntProperty(name="Workers", default=0, min=0, max=256,
                                   description="Worker processes for the per-frame work "
                                               "(0 = the add-on preferences' worker count)")
    show_pairwise: bpy.props.BoolProperty(name="Pairwise", default=True, update=_display_updater("visibility"),
                                          description="Show the pairwise cloud (every cleaned two-view match)")
    show_triplet: bpy.props.BoolProperty(name="Triplet", default=True, update=_display_updater("visibility"),
                                         description="Show the triplet cloud (cycle-consistent tracks of 3+ views)")
    trailing_frames: bpy.props.IntProperty(name="Trailing Frames", default=1, min=1, soft_max=100,
                                           update=_display_updater("trailing_frames"),
                                           description="Frames shown up to the current one (1 = current frame only)")
    point_radius: bpy.props.FloatProperty(name="Point Radius", default=0.03, min=0.0, soft_max=0.5, precision=3,
                                          subtype="DISTANCE", unit="LENGTH", update=_display_updater("point_radius"),
                                          description="Radius of the displayed points, metres")
    color_by: bpy.props.EnumProperty(name="Color By", default="depth", update=_display_updater("color_by"), items=[
        ("depth", "Depth", "Distance along camera 1's optical axis, metres"),
        ("reprojection", "Reprojection Error", "RMS reprojection error of the point, pixels"),
        ("views", "Views", "Cameras the point is triangulated from"),
        ("intensity", "Intensity", "Mean image brightness at the observations")])


    def job_config(self, context):
        """The panel and the preferences as the reconstruct job's config (core.jobs)."""
        from ..core.errors import InputError
        from ..core.reconstruction.reconstruct_job import ReconstructConfig
        from .preferences import job_workers, settings, sift_options

        frames = None
        if self.use_frame_range:
            if self.frame_last < self.frame_first:
                raise InputError(f"frame range {self.frame_first}..{self.frame_last} is empty",
                                 fix="set Last to First or later")
            frames = list(range(self.frame_first, self.frame_last + 1))
        prefs = settings(context)
        config = ReconstructConfig(frames=frames, workers=job_workers(self.workers, prefs),
                                   scheduler=prefs.scheduler or None)
        config.options.sift = sift_options(prefs)
        return config


class ChuteScopeTrackingState(bpy.types.PropertyGroup):
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")
    progress: bpy.props.StringProperty(name="Progress")
    start_frame: bpy.props.IntProperty(name="Start Frame", default=-1, min=-1,
                                       description="Frame set where the vent tracking starts "
                                                   "(-1 = automatic: the tracker finds the vent itself)")
    vent_radius_px: bpy.props.FloatProperty(name="Vent Radius", default=0.0, min=0.0, soft_max=200.0, precision=1,
                                            description="Radius of the vent hole in the images, pixels "
                                                        "(0 = automatic)")
    max_reproj_px: bpy.props.FloatProperty(name="Max Reprojection", default=1.0, min=0.01, soft_max=10.0,
                                           precision=2,
                                           description="A view whose reprojection error exceeds this, pixels, "
                                                       "is dropped while a majority of views remains")
    find_confluence: bpy.props.BoolProperty(
        name="Pivot from the Lines", default=True,
        description="Measure the tilt about the suspension lines' confluence, found in the footage (off: about the "
                    "rig origin; the Products panel's Pivot overrides either)")
    body_contrast: bpy.props.EnumProperty(
        name="Bodies", default="sky",
        items=[("sky", "Differ from the sky", "Canopy and payload are what differs from a fitted sky in colour or "
                                              "brightness (white and coloured gores alike)"),
               ("dark", "Darker than the sky", "The paper's rule: bodies darker than the sky")],
        description="Ground cameras: what makes canopy and payload stand out")
    canopy_centre: bpy.props.EnumProperty(
        name="Canopy Centre", default="darkest-spot",
        items=[("darkest-spot", "Darkest spot", "The paper's tracker"),
               ("silhouette", "Silhouette", "The filled outline's centroid: for striped canopies")],
        description="Ground cameras: which point of the canopy is tracked")
    panels: bpy.props.StringProperty(
        name="Panels", default="red,green",
        description="Upward camera: the two panel colours, FIRST,SECOND (red, orange, yellow, green, cyan, blue, "
                    "magenta or hues in degrees); the twist is the direction from SECOND to FIRST; clip tracks named "
                    "after them are hand markers")

    def vent_config(self, scene, take) -> dict:
        """The panel as the track-vent job's config (automatic settings left out); a clip track
        named "vent" gives the start frame and the click hints (addon.clip_tracks.clip_hints)."""
        from .clip_tracks import clip_hints

        config = {"max_reproj_px": float(self.max_reproj_px)}
        if self.vent_radius_px > 0:
            config["vent_radius_px"] = float(self.vent_radius_px)
        if not self.find_confluence:
            config["confluence"] = False
        start = self.start_frame if self.start_frame >= 0 else None
        config["hints"], start = clip_hints(scene, take, start)
        if start is not None:
            config["start"] = start
        return config

    def system_config(self, scene, take) -> dict:
        """The track-system job's config: the panel's gate is the vent's (1 px default); ground
        cameras' pointing noise needs more. Clip tracks named canopy and payload are hand
        markers (addon.clip_tracks.clip_marker_hints)."""
        config = {"middle": self.start_frame if self.start_frame >= 0 else None,
                  "max_reproj_px": max(float(self.max_reproj_px), 3.0), "body_contrast": self.body_contrast,
                  "scoring": {"canopy_centre": self.canopy_centre}}
        from .clip_tracks import hints_file_for

        config["hints"] = hints_file_for(scene, take, ("canopy", "payload"), "track-system")
        return config

    def canopy_relative_config(self, scene, take) -> dict:
        """The track-canopy-relative job's config: the panel colours, and clip tracks named after
        them (red and green by default) in the upward camera's clip as hand markers."""
        from ..core.tracking.canopy_colour import check_panels
        from .clip_tracks import hints_file_for

        panels = check_panels(self.panels.split(","))
        return {"panels": panels, "hints": hints_file_for(scene, take, panels, "track-canopy-relative")}


def _skirt_display_updater(setting):
    def update(self, context):
        from .skirt_curves import set_skirt_display, skirt_object

        obj = skirt_object(context.scene)
        if obj is not None:
            set_skirt_display(obj, **{setting: getattr(self, "skirt_" + setting)})
    return update


class ChuteScopeSeriesItem(bpy.types.PropertyGroup):
    name: bpy.props.StringProperty(name="Name", description="Name of the time series (letters, digits, - and _), "
                                                             "e.g. load")
    path: bpy.props.StringProperty(name="File", subtype="FILE_PATH",
                                   description="CSV with a header and rows time_s,value (seconds, any unit)")


class ChuteScopeProductsState(bpy.types.PropertyGroup):
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")
    progress: bpy.props.StringProperty(name="Progress")
    report_path: bpy.props.StringProperty(name="Report", subtype="FILE_PATH")
    use_pivot: bpy.props.BoolProperty(name="Pivot", default=False,
                                      description="Measure the tilt and the canopy axis about the point below "
                                                  "(otherwise the tracking's pivot, or the rig origin)")
    pivot: bpy.props.FloatVectorProperty(name="Pivot", size=3, subtype="XYZ", unit="LENGTH", precision=3,
                                         description="World point the canopy swings about, e.g. the line "
                                                     "confluence: world frame = camera 1, metres, OpenCV axes")
    velocity: bpy.props.BoolProperty(name="Velocities", default=True,
                                     description="Canopy surface velocities by KLT and coherent point drift "
                                                 "(the slowest product)")
    report: bpy.props.BoolProperty(name="Report", default=True,
                                   description="Write TAKE/analysis/report.html with the products")
    reference_profile: bpy.props.StringProperty(name="Reference Profile", subtype="FILE_PATH",
                                                description="Optional CSV r,z (metres) of a reference canopy "
                                                            "profile, e.g. from FEA")
    series: bpy.props.CollectionProperty(type=ChuteScopeSeriesItem, name="Series",
                                         description="Time series (e.g. the load) set against the area")
    skirt_trailing_frames: bpy.props.IntProperty(name="Skirt Trailing Frames", default=1, min=1, soft_max=200,
                                                 update=_skirt_display_updater("trailing_frames"),
                                                 description="Skirt contours shown up to the current frame "
                                                             "(1 = the current frame's only)")
    skirt_line_radius: bpy.props.FloatProperty(name="Skirt Line Radius", default=0.0, min=0.0, soft_max=0.5,
                                               precision=3, subtype="DISTANCE", unit="LENGTH",
                                               update=_skirt_display_updater("line_radius"),
                                               description="Radius of the skirt contour tubes, metres "
                                                           "(0 = automatic: 0.25% of the median skirt diameter)")

    def job_config(self) -> dict:
        """The panel as the products job's config: the canopy products' options the panel sets
        (automatic ones and Velocities on, the default, left out: the job refuses canopy options on
        takes without clouds, core.jobs.check_products_options). Raises InputError for a series row
        without a name or a file."""
        from ..core.errors import InputError

        config = {"report": bool(self.report)}
        if not self.velocity:
            config["velocity"] = False
        if self.use_pivot:
            config["pivot"] = [float(v) for v in self.pivot]
        if self.reference_profile.strip():
            config["reference_profile"] = bpy.path.abspath(self.reference_profile.strip())
        series = {}
        for i, item in enumerate(self.series, start=1):
            name, path = item.name.strip(), item.path.strip()
            if not name and not path:
                continue
            if not name or not path:
                raise InputError(f"series {i}: give both a name and a file (name {name!r}, file {path!r})",
                                 fix="fill in the series row or remove it")
            if name in series:
                raise InputError(f"series name {name!r} is given twice", fix="name each series once")
            series[name] = bpy.path.abspath(path)
        if series:
            config["series"] = series
        return {"canopy": config}


def _fea_opacity_update(self, context):
    from .fea_overlay import set_opacity

    set_opacity(self.opacity)


class ChuteScopeFEAState(bpy.types.PropertyGroup):
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")
    progress: bpy.props.StringProperty(name="Progress")
    mesh_path: bpy.props.StringProperty(name="FEA Mesh", subtype="FILE_PATH",
                                        description="FEA canopy: a mesh file (.inp .bdf .vtk .vtu .msh .obj .stl "
                                                    ".ply, LS-DYNA .k, profile .csv r,z), or a time series "
                                                    "(a folder of step files or a .pvd)")
    units: bpy.props.EnumProperty(name="Units", default="m", description="Length unit of the FEA file", items=[
        ("m", "m", "Metres"), ("mm", "mm", "Millimetres"), ("in", "in", "Inches")])
    align: bpy.props.EnumProperty(name="Align", default="icp", items=[
        ("none", "None", "Compare the mesh as given, in the take's world frame"),
        ("axis", "Axis", "Put the FEA vent on the smoothed vent and its axis on pivot -> vent"),
        ("icp", "Axis + ICP", "The axis step, then point-to-plane ICP of the measured cloud (scale held)")])
    opacity: bpy.props.FloatProperty(name="Opacity", default=0.35, min=0.0, max=1.0, subtype="FACTOR",
                                     update=_fea_opacity_update,
                                     description="Opacity of the FEA surface (0 clear, 1 opaque)")

    def job_config(self, kind: str = "triplet") -> dict:
        """The panel as the fea-overlay job's config."""
        from ..core.errors import InputError

        if not self.mesh_path.strip():
            raise InputError("no FEA mesh chosen", fix="choose the FEA canopy file, a folder of steps or a .pvd")
        return {"mesh": bpy.path.abspath(self.mesh_path.strip()), "units": self.units, "align": self.align,
                "kind": kind}


class ChuteScopeExportState(bpy.types.PropertyGroup):
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")
    progress: bpy.props.StringProperty(name="Progress")
    folder: bpy.props.StringProperty(name="Folder", subtype="DIR_PATH", description="Where the last export wrote")


CLASSES = (ChuteScopeSceneState, ChuteScopeCameraResult, ChuteScopeCalibrationState, ChuteScopeReconstructionState,
           ChuteScopeTrackingState, ChuteScopeSeriesItem, ChuteScopeProductsState, ChuteScopeFEAState,
           ChuteScopeExportState)


STEP_STATES = ("chutescope_calibration", "chutescope_reconstruction", "chutescope_tracking", "chutescope_products",
               "chutescope_fea", "chutescope_export")


@bpy.app.handlers.persistent
def _no_job_survives_a_file_load(_dummy):
    """A step saved while its job ran shows "running" in the file; no job runs after a load."""
    for scene in bpy.data.scenes:
        for step in STEP_STATES:
            state = getattr(scene, step, None)
            if state is not None and state.status == "running":
                state.status, state.progress = "cancelled", ""
                state.message = "The file was saved while this step ran; its finished frames are kept: run it again"


def register():
    bpy.app.handlers.load_post.append(_no_job_survives_a_file_load)
    bpy.types.Scene.chutescope = bpy.props.PointerProperty(type=ChuteScopeSceneState)
    bpy.types.Scene.chutescope_calibration = bpy.props.PointerProperty(type=ChuteScopeCalibrationState)
    bpy.types.Scene.chutescope_reconstruction = bpy.props.PointerProperty(type=ChuteScopeReconstructionState)
    bpy.types.Scene.chutescope_tracking = bpy.props.PointerProperty(type=ChuteScopeTrackingState)
    bpy.types.Scene.chutescope_products = bpy.props.PointerProperty(type=ChuteScopeProductsState)
    bpy.types.Scene.chutescope_fea = bpy.props.PointerProperty(type=ChuteScopeFEAState)
    bpy.types.Scene.chutescope_export = bpy.props.PointerProperty(type=ChuteScopeExportState)


def unregister():
    if _no_job_survives_a_file_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_no_job_survives_a_file_load)
    del bpy.types.Scene.chutescope_export
    del bpy.types.Scene.chutescope_fea
    del bpy.types.Scene.chutescope_products
    del bpy.types.Scene.chutescope_tracking
    del bpy.types.Scene.chutescope_reconstruction
    del bpy.types.Scene.chutescope_calibration
    del bpy.types.Scene.chutescope
