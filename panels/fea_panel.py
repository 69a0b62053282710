"""FEA panel: the FEA mesh and its options, Overlay FEA and Compare Moved Overlay (with the
reason when they cannot run), the status, the current frame's signed-distance statistics and
the colour legend."""
import bpy

from .base import ChuteScopePanel, draw_step_state


def _mm(x) -> str:
    return f"{1e3 * x:+.1f}"


def frame_lines(scene, frame: int) -> list[str]:
    """The lines the panel shows for `frame`: the signed-distance statistics in mm and the legend."""
    from ..addon.fea_overlay import distance_cloud, fea_object_at, frame_stats, legend_range_m

    cloud = distance_cloud(scene)
    if cloud is None:
        return ["No FEA overlay yet"]
    lines = [f"Frame {frame}"]
    st = frame_stats(scene, frame)
    if st is None:
        lines.append("  not compared with the FEA mesh")
    else:
        moved = frame in [int(k) for k in cloud.get("chutescope_fea_moved_frames", [])]
        lines.append(f"  {st['n_points']} points" + ("  (moved overlay)" if moved else ""))
        lines.append(f"  mean {_mm(st['mean_signed_m'])}  std {1e3 * st['std_m']:.1f}  "
                     f"RMS {1e3 * st['rms_m']:.1f} mm")
        lines.append(f"  p05 {_mm(st['p05_m'])}  p50 {_mm(st['p50_m'])}  p95 {_mm(st['p95_m'])} mm")
        obj = fea_object_at(scene, frame)
        if obj is not None and obj.get("chutescope_fea_step"):
            lines.append(f"  FEA step {obj['chutescope_fea_step']}")
    r = legend_range_m(scene)
    lines.append(f"Colours: blue {_mm(-r)} mm (inside)  white 0  red {_mm(r)} mm (outside)")
    return lines


class CHUTESCOPE_PT_fea(ChuteScopePanel, bpy.types.Panel):
    bl_label = "FEA"
    bl_idname = "CHUTESCOPE_PT_fea"

    def draw(self, context):
        from ..addon.fea_overlay import compare_unavailable, overlay_unavailable

        layout = self.layout
        scene = context.scene
        state = scene.chutescope_fea
        col = layout.column()
        col.prop(state, "mesh_path")
        row = col.row(align=True)
        row.prop(state, "units")
        row.prop(state, "align")
        col.prop(state, "opacity")
        col.operator("chutescope.overlay_fea", icon="MOD_CLOTH")
        why = overlay_unavailable(context)
        if why:
            col.label(text=why, icon="INFO")
        col.operator("chutescope.fea_compare_moved", icon="ORIENTATION_GLOBAL")
        why = compare_unavailable(context)
        if why:
            col.label(text=why, icon="INFO")
        draw_step_state(col, state, "chutescope_fea")
        box = layout.box()
        for line in frame_lines(scene, scene.frame_current):
            box.label(text=line)


CLASSES = (CHUTESCOPE_PT_fea,)
