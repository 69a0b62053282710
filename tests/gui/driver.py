"""Runs inside a real Blender window (started by tests/gui/test_gui.py under Xvfb): enables
the add-on, drives it through the UI the way a user does — the sidebar tab, the panels'
operators in the window's context, Esc to cancel a modal job — and writes what the UI showed
to OUT/result.json with screenshots beside it. Every step is a timer callback, so the window
redraws between steps exactly as it does for a user.

Environment: CHUTESCOPE_GUI_TAKE (take.toml), CHUTESCOPE_GUI_OUT (folder),
CHUTESCOPE_GUI_SITE (site-packages with the core's dependencies)."""
import json
import os
import sys
import time
import traceback

sys.path.append(os.environ["CHUTESCOPE_GUI_SITE"])

import bpy  # noqa: E402

OUT = os.environ["CHUTESCOPE_GUI_OUT"]
TAKE = os.environ["CHUTESCOPE_GUI_TAKE"]
CANCEL_AFTER_FRAMES = 3
DEADLINE_S = float(os.environ.get("CHUTESCOPE_GUI_DEADLINE_S", "240"))  # the whole run; then it fails, never hangs
result = {"steps": [], "blender": bpy.app.version_string}


def window():
    return bpy.context.window_manager.windows[0]


def area(kind="VIEW_3D"):
    return next(a for a in window().screen.areas if a.type == kind)


def region(a, kind):
    return next(r for r in a.regions if r.type == kind)


def override():
    a = area()
    return bpy.context.temp_override(window=window(), screen=window().screen, area=a, region=region(a, "WINDOW"))


def simulate(event, value, x, y, **modifiers):
    window().event_simulate(event, value, x=int(x), y=int(y), **modifiers)


def screenshot(name):
    path = os.path.join(OUT, name)
    with bpy.context.temp_override(window=window(), screen=window().screen, area=area()):
        bpy.ops.screen.screenshot(filepath=path)
    result.setdefault("screenshots", []).append(name)


class Gaps:
    """A 10 ms timer: the longest time the main thread did not get back to it; optionally
    tagging a region of the 3D view for redraw on every tick (the cost of one redraw)."""

    def __init__(self):
        self.last = None
        self.max_ms = 0.0
        self.ticks = 0
        self.running = False
        self.redraw = None

    def start(self, redraw=None):
        self.last, self.max_ms, self.ticks, self.running = time.perf_counter(), 0.0, 0, True
        self.redraw = redraw
        bpy.app.timers.register(self.tick, first_interval=0.01)

    def tick(self):
        now = time.perf_counter()
        self.max_ms = max(self.max_ms, 1000 * (now - self.last))
        self.last, self.ticks = now, self.ticks + 1
        if self.redraw:
            region(area(), self.redraw).tag_redraw()
        return 0.01 if self.running else None


gaps = Gaps()


# ---- the steps: each returns the seconds to wait before the next, or a step to repeat -----
def close_splash():
    simulate("ESC", "PRESS", 10, 10)
    simulate("ESC", "RELEASE", 10, 10)
    return 0.5


def enable_addon():
    bpy.ops.preferences.addon_enable(module="chutescope")
    assert hasattr(bpy.ops.chutescope, "reconstruct"), "the add-on did not register its operators"
    from chutescope.addon.preferences import ADDON_ID, settings
    prefs = settings()
    if os.environ.get("CHUTESCOPE_GUI_WORKERS"):
        prefs.workers = int(os.environ["CHUTESCOPE_GUI_WORKERS"])
    result["addon"] = {"id": ADDON_ID, "preferences": type(prefs).__name__, "workers": prefs.workers}
    return 0.5


drawn = {"take": 0}


def open_sidebar_tab():
    """Show the sidebar and click down its strip of tabs, as a user does, until the Take panel
    draws (Blender 3.4 has no API to pick the tab; the tabs' positions depend on their labels)."""
    from chutescope.panels.take_panel import CHUTESCOPE_PT_take

    original = CHUTESCOPE_PT_take.draw

    def counting_draw(self, context):
        drawn["take"] += 1
        original(self, context)

    CHUTESCOPE_PT_take.draw = counting_draw
    a = area()
    a.spaces.active.show_region_ui = True
    a.tag_redraw()
    state = {"tries": 0}

    def click_next_tab():
        ui = region(area(), "UI")
        if drawn["take"]:
            result["sidebar_tab_tries"] = state["tries"]
            return None
        y = ui.y + ui.height - 12 - 20 * state["tries"]
        if y < ui.y:
            raise AssertionError("no tab of the sidebar shows the ChuteScope panels")
        x = ui.x + ui.width - 10  # the tab strip along the region's right edge
        simulate("MOUSEMOVE", "NOTHING", x, y)
        simulate("LEFTMOUSE", "PRESS", x, y)
        simulate("LEFTMOUSE", "RELEASE", x, y)
        state["tries"] += 1
        if os.environ.get("CHUTESCOPE_GUI_DEBUG"):
            screenshot(f"tab_try_{state['tries']}.png")
        return 0.3
    return click_next_tab


def import_take():
    for name in ("Cube", "Light", "Camera"):   # the start-up scene's, not the take's
        if name in bpy.data.objects:
            bpy.data.objects.remove(bpy.data.objects[name])
    with override():
        outcome = bpy.ops.chutescope.import_take(filepath=TAKE)
    cams = sorted(o.name for o in bpy.context.scene.objects if o.get("chutescope_role") == "camera")
    result["import"] = {"outcome": sorted(outcome), "cameras": cams,
                        "n_sets": bpy.context.scene.chutescope.n_sets,
                        "backgrounds": {c: len(bpy.data.objects[c].data.background_images) for c in cams}}
    bpy.context.scene.frame_set(1)
    return 1.0


def finished_frames():
    from chutescope.core.reconstruction.cloud_store import finished_frames as ff
    from pathlib import Path
    d = Path(TAKE).parent / "analysis" / "clouds"
    return ff(d) if d.is_dir() else []


def clouds_in_scene():
    from chutescope.addon.point_cloud import scene_clouds
    return {o.get("chutescope_kind"): len(o.data.vertices) for o in scene_clouds(bpy.context.scene)}


def live_stats():
    from chutescope.addon.live_clouds import LiveClouds
    live = LiveClouds.last
    return {"updates": live.updates, "max_update_ms": live.max_update_ms} if live else None


def reconstruct_then_cancel():
    state = bpy.context.scene.chutescope_reconstruction
    gaps.start()
    with override():
        outcome = bpy.ops.chutescope.reconstruct()
    assert outcome == {"RUNNING_MODAL"}, outcome
    watch = {"pressed": False, "live": None}

    def wait():
        done = len(finished_frames())
        live = __import__("chutescope.addon.live_clouds", fromlist=["LiveClouds"]).LiveClouds.last
        shown = live is not None and live.shown is not None
        # Esc once enough frames are done and the live display has shown some (it checks the
        # disk every LIVE_PERIOD_S: frames may land between two checks)
        if not watch["pressed"] and done >= CANCEL_AFTER_FRAMES and (shown or state.status != "running"):
            if watch["live"] is None:          # the clouds shown while the job runs
                watch["live"] = clouds_in_scene()
                screenshot("reconstruct_running.png")
            ui = region(area(), "UI")
            simulate("MOUSEMOVE", "NOTHING", ui.x + 20, ui.y + 20)
            simulate("ESC", "PRESS", ui.x + 20, ui.y + 20)
            simulate("ESC", "RELEASE", ui.x + 20, ui.y + 20)
            watch["pressed"] = time.monotonic()
            watch["frames_at_esc"] = done
            return 0.05
        if watch["pressed"] and "esc_seen_s" not in watch:
            from chutescope.addon.job_operator import LAST_JOBS
            job = LAST_JOBS.get("chutescope_reconstruction")
            if job is not None and job._cancelled_at is not None:   # the operator got the Esc
                watch["esc_seen_s"] = job._cancelled_at - watch["pressed"]
                watch["frames_at_esc_seen"] = len(finished_frames())
        if state.status == "running":
            return 0.05
        if "esc_seen_s" not in watch:   # the job ended before this callback saw the Esc arrive
            from chutescope.addon.job_operator import LAST_JOBS
            job = LAST_JOBS.get("chutescope_reconstruction")
            if job is not None and job._cancelled_at is not None:
                watch["esc_seen_s"] = job._cancelled_at - watch["pressed"]
        gaps.running = False
        general = bpy.context.scene.chutescope
        result["cancel"] = {"operator_max_gap_ms": general.job_max_tick_gap_ms, "probe_max_gap_ms": gaps.max_ms,
                            "operator_max_handler_ms": general.job_max_handler_ms,
                            "probe_ticks": gaps.ticks, "live": live_stats(), "status": state.status,
                            "message": state.message, "frames_at_esc": watch.get("frames_at_esc"),
                            "esc_seen_s": watch.get("esc_seen_s"), "frames_at_esc_seen": watch.get("frames_at_esc_seen"),
                            "esc_to_end_s": time.monotonic() - watch["pressed"],
                            "frames_kept": len(finished_frames()), "live_clouds": watch["live"],
                            "clouds_after": clouds_in_scene()}
        return None
    return wait


def reconstruct_to_the_end():
    state = bpy.context.scene.chutescope_reconstruction
    gaps.start()
    t0 = time.perf_counter()
    with override():
        outcome = bpy.ops.chutescope.reconstruct()
    assert outcome == {"RUNNING_MODAL"}, outcome

    def wait():
        if state.status == "running":
            return 0.1
        gaps.running = False
        general = bpy.context.scene.chutescope
        result["reconstruct"] = {"status": state.status, "message": state.message, "seconds": time.perf_counter() - t0,
                                 "frames": len(finished_frames()), "clouds": clouds_in_scene(),
                                 "operator_ticks": general.job_ticks, "operator_max_gap_ms": general.job_max_tick_gap_ms,
                                 "operator_max_handler_ms": general.job_max_handler_ms,
                                 "probe_ticks": gaps.ticks, "probe_max_gap_ms": gaps.max_ms, "live": live_stats()}
        return None
    return wait


def redraw_cost():
    """The longest tick gaps with no job running: idle, and with the sidebar or the viewport
    redrawn on every tick — what one redraw costs on this machine's OpenGL."""
    plan = [("idle", None), ("sidebar", "UI"), ("viewport", "WINDOW")]
    costs = {}
    state = {"t0": None}

    def measure():
        now = time.perf_counter()
        if state["t0"] is not None and now - state["t0"] < 2.0:
            return 0.1
        if state["t0"] is not None:
            gaps.running = False
            costs[plan.pop(0)[0]] = {"max_gap_ms": gaps.max_ms, "ticks": gaps.ticks}
        if not plan:
            result["redraw_cost"] = costs
            return None
        gaps.start(plan[0][1])
        state["t0"] = now
        return 0.1
    return measure


def track_vent():
    state = bpy.context.scene.chutescope_tracking
    with override():
        outcome = bpy.ops.chutescope.track_vent()
    assert outcome == {"RUNNING_MODAL"}, outcome

    def wait():
        if state.status == "running":
            return 0.1
        vent = bpy.context.scene.objects.get("vent")
        result["track"] = {"status": state.status, "message": state.message, "vent": vent is not None,
                           "vent_keys": len(vent.animation_data.action.fcurves[0].keyframe_points)
                           if vent is not None and vent.animation_data else 0}
        return None
    return wait


def frame_view_on_clouds(clouds):
    import numpy as np
    from mathutils import Euler, Vector

    xyz = np.concatenate([np.array([v.co[:] for v in obj.data.vertices]) for obj in clouds])
    r3d = area().spaces.active.region_3d
    r3d.view_perspective = "PERSP"
    r3d.view_location = Vector(np.median(xyz, axis=0))
    r3d.view_distance = 2.0 * float(np.percentile(np.linalg.norm(xyz - np.median(xyz, axis=0), axis=1), 90))
    r3d.view_rotation = Euler((1.1, 0.0, 0.6)).to_quaternion()


def scrub():
    from chutescope.addon.point_cloud import points_in_window, scene_clouds

    scene = bpy.context.scene
    seen = {}
    frames = [0, 10, 20, 30, 39]
    state = {"i": 0}

    def next_frame():
        if state["i"] >= len(frames):
            result["scrub"] = seen
            return None
        f = frames[state["i"]]
        scene.frame_set(f)
        if state["i"] == 0:    # frame the clouds (from the points: 3.4's View All gets no bounds from them)
            scene.chutescope_reconstruction.point_radius = 0.12
            frame_view_on_clouds(scene_clouds(scene))
        vent = scene.objects.get("vent")
        seen[str(f)] = {"points": {o.get("chutescope_kind"): points_in_window(o, f, 1) for o in scene_clouds(scene)},
                        "vent": list(vent.matrix_world.translation) if vent else None}
        if f == 20:
            screenshot("sidebar_and_viewport.png")
        state["i"] += 1
        return 0.3
    return next_frame


def look_through_camera():
    scene = bpy.context.scene
    scene.frame_set(20)
    with override():
        bpy.ops.chutescope.look_through(camera="cam1")
    result["look_through"] = {"scene_camera": scene.camera.name if scene.camera else None,
                              "view": area().spaces.active.region_3d.view_perspective}
    return 1.0


def camera_screenshot():
    screenshot("look_through_cam1.png")
    return 0.2


STEPS = [close_splash, enable_addon, open_sidebar_tab, import_take, reconstruct_then_cancel, reconstruct_to_the_end,
         redraw_cost, track_vent, scrub, look_through_camera, camera_screenshot]


def finish(error=None):
    result["error"] = error
    with open(os.path.join(OUT, "result.json"), "w") as f:
        json.dump(result, f, indent=1)
    bpy.ops.wm.quit_blender()


def run_steps():
    queue = list(STEPS)
    current = {"fn": None}

    t0 = time.monotonic()

    def advance():
        try:
            if time.monotonic() - t0 > DEADLINE_S:
                raise TimeoutError(f"the GUI run passed {DEADLINE_S:.0f} s in step {result['steps'][-1]}")
            if current["fn"] is not None:
                wait = current["fn"]()
                if wait is not None:
                    return wait
                current["fn"] = None
            if not queue:
                finish()
                return None
            step = queue.pop(0)
            result["steps"].append(step.__name__)
            wait = step()
            if callable(wait):
                current["fn"] = wait
                return 0.05
            return wait
        except Exception:
            finish(traceback.format_exc())
            return None
    bpy.app.timers.register(advance, first_interval=1.0)


run_steps()
