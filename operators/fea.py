"""FEA overlay: Overlay FEA (core.fea.fea_job.run_fea through core.fea.fea_overlay.prepare_overlay in a
worker, then the collection "ChuteScope FEA": the FEA canopy keyed to each frame's alignment
and the measured cloud coloured by signed distance) and Compare Moved Overlay (the current
frame compared again under the FEA object's matrix as the user left it)."""
from __future__ import annotations

import os

import bpy
import numpy as np

from ..addon.job_operator import JobProgress, ModalJobOperator, error_text, fail, job_failed, step_running
from ..addon.jobs import Job
from ..addon.take_cache import scene_take
from ..core.errors import ChuteScopeError, InputError
from ..core.jobs import run_job_at

_MESH_CACHE: dict = {}   # (path, mtime, units) -> SurfaceMesh: a moved comparison re-reads nothing


def _mm(x, sign: str = "+") -> str:
    return "—" if x is None or not np.isfinite(x) else f"{1e3 * x:{sign}.1f} mm"


def _cached_mesh(path: str, units: str):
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


class CHUTESCOPE_OT_overlay_fea(ModalJobOperator, bpy.types.Operator):
    """Read the FEA canopy, align it to each frame set's measured cloud and compare them
    (TAKE/analysis/fea), then show the FEA surface and the cloud coloured by signed distance"""

    bl_idname = "chutescope.overlay_fea"
    bl_label = "Overlay FEA"
    bl_options = {"REGISTER"}
    job_label = "comparing with the FEA canopy"

    kind = "triplet"

    @classmethod
    def poll(cls, context):
        from ..addon.fea_overlay import overlay_unavailable

        reason = overlay_unavailable(context) or step_running(context, cls.job_step)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

    job_step = "chutescope_fea"

    def execute(self, context):
        state = context.scene.chutescope_fea
        try:
            take = scene_take(context.scene)
            if not state.mesh_path.strip():
                raise InputError("no FEA mesh chosen", fix="choose the FEA canopy file, a folder of steps or a .pvd")
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        mesh_path = bpy.path.abspath(state.mesh_path.strip())
        self._tracker = JobProgress()
        job = Job(run_job_at, "fea-overlay", str(take.file),
                  {"mesh": mesh_path, "units": state.units, "align": state.align, "kind": self.kind},
                  on_progress=self._tracker)
        state.status, state.message, state.progress = "running", "", ""
        return self.start_job(context, job)

    def finish_job(self, context, job):
        from ..addon.fea_overlay import build_fea_overlay

        scene = context.scene
        state = scene.chutescope_fea
        state.progress = ""
        failed = job_failed(self, state, job, "Overlay FEA")
        if failed is not None:
            return failed
        result = job.result
        try:
            build_fea_overlay(scene, result, opacity=state.opacity,
                                      take_path=str(scene_take(scene).root))
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        except Exception as exc:  # never a traceback pop-up
            return fail(self, state, error_text(exc), "Overlay FEA failed: ")
        summary = result["summary"]
        window = summary.get("window", {})
        n_steps = len(result["steps"])
        parts = [f"{len(result['frames'])} frames compared"
                 + (f" with {n_steps} steps" if result["series"] else "")
                 + f" (align {result['align']})",
                 f"window mean {_mm(window.get('mean_signed_m'))}, RMS {_mm(window.get('rms_m'), '')}",
                 f"colours ±{1e3 * result['range_m']:.1f} mm"]
        failed_frames = summary.get("failed", {})
        if failed_frames:
            parts.append(f"{len(failed_frames)} frames not compared")
            for k, why in list(failed_frames.items())[:5]:
                self.report({"WARNING"}, f"FEA frame {k}: {why}")
        state.status, state.message = "done", "; ".join(parts)
        self.report({"INFO"}, "FEA overlay: " + state.message)
        return {"FINISHED"}


class CHUTESCOPE_OT_fea_compare_moved(bpy.types.Operator):
    """Compare the current frame again with the FEA overlay where it is now (move, turn or scale
    the FEA object first): the cloud's colours and the panel's statistics follow, and the new
    placement is keyed at this frame"""

    bl_idname = "chutescope.fea_compare_moved"
    bl_label = "Compare Moved Overlay"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        from ..addon.fea_overlay import compare_unavailable

        reason = compare_unavailable(context)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

    def execute(self, context):
        from ..addon.fea_overlay import (distance_cloud, fea_object_at, frame_stats, key_transform_at,
                                         update_frame)
        from ..core.fea.fea_overlay import compare_at_transform

        scene = context.scene
        state = scene.chutescope_fea
        frame = int(scene.frame_current)
        obj, cloud = fea_object_at(scene, frame), distance_cloud(scene)
        if obj is None or cloud is None:
            return fail(self, state, f"frame {frame} has no FEA overlay: press Overlay FEA first")
        context.view_layer.update()   # the user's edit into matrix_world (keeps unkeyed changes)
        T = np.array(obj.matrix_world, dtype=float)
        root = cloud.get("chutescope_take", "")
        try:
            if not root:
                root = str(scene_take(scene).root)
            units = obj.get("chutescope_fea_units", "m")
            mesh_path = obj["chutescope_fea_mesh"]
            res = compare_at_transform(root, mesh_path, frame, T, units=units,
                                       kind=obj.get("chutescope_fea_kind", "triplet"),
                                       mesh=_cached_mesh(mesh_path, units))
            before = frame_stats(scene, frame)
            update_frame(cloud, frame, res["distances"], res["stats"])
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        except ValueError as exc:
            return fail(self, state, f"{exc}: the cloud changed since the overlay was built; press Overlay FEA again")
        except Exception as exc:
            return fail(self, state, error_text(exc), "Compare Moved Overlay failed: ")
        key_transform_at(obj, frame, T)
        st = res["stats"]
        was = f" (was {_mm(before['mean_signed_m'])})" if before else ""
        state.status = "done"
        state.message = (f"Frame {frame} under the moved overlay: mean {_mm(st['mean_signed_m'])}{was}; "
                         f"RMS {_mm(st['rms_m'], '')}; placement keyed at frame {frame}")
        self.report({"INFO"}, state.message)
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_overlay_fea, CHUTESCOPE_OT_fea_compare_moved)
