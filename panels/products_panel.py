"""Products panel: compute, import, open the report, the settings, and the current frame's
values read from the keyed custom properties of "ChuteScope Products"."""
import bpy

from .base import ChuteScopePanel, draw_step_state

NOT_COMPUTED = "not computed"


def _f(value, digits: int) -> str:
    return f"{value:.{digits}f}"


def _why(obj, table: str, frame: int) -> str:
    """Why a table has no value at the frame: its row's status, or that it has no row."""
    from ..addon.product_keys import has_table, product_status_at

    if not has_table(obj, table):
        return NOT_COMPUTED
    status = product_status_at(obj, table, frame)
    if status and status != "ok":
        return status
    return "no value at this frame"


def frame_lines(obj, frame: int) -> list[tuple[str, str]]:
    """(heading, text) lines of the products at a scene frame, with units; obj None: not computed."""
    from ..addon.product_keys import has_table, product_values_at

    if obj is None:
        return [("Products", NOT_COMPUTED)]
    v = product_values_at(obj, frame)
    lines = []
    if v["area_m2"] is not None:
        text = f"{_f(v['area_m2'], 3)}"
        text += f" ± {_f(v['area_sigma_m2'], 3)} m²" if v["area_sigma_m2"] is not None else " m²"
        lines.append(("Area", text))
        parts = []
        if v["area_hull_m2"] is not None:
            parts.append(f"hull {_f(v['area_hull_m2'], 3)}")
        if v["area_tight_m2"] is not None:
            parts.append(f"tight {_f(v['area_tight_m2'], 3)}")
        if v["area_smooth_m2"] is not None:
            parts.append(f"smooth {_f(v['area_smooth_m2'], 3)}")
        if parts:
            lines.append(("", "  ".join(parts) + " m²"))
        if v["area_silhouette_m2"] is not None:
            lines.append(("", f"from the silhouettes {_f(v['area_silhouette_m2'], 3)} m²"))
        if v["area_sigma_mc_m2"] is not None:
            lines.append(("", f"σ Monte Carlo {_f(v['area_sigma_mc_m2'], 3)} m²"))
    else:
        lines.append(("Area", _why(obj, "area", frame)))
    if v["tilt_deg"] is not None:
        text = f"{_f(v['tilt_deg'], 2)}°"
        if v["tilt_azimuth_deg"] is not None:
            text += f"  azimuth {_f(v['tilt_azimuth_deg'], 1)}°"
        lines.append(("Tilt", text))
    else:
        lines.append(("Tilt", _why(obj, "tilt", frame)))
    if v["skirt_diameter_m"] is not None:
        text = f"diameter {_f(v['skirt_diameter_m'], 3)} m"
        if v["skirt_height_m"] is not None:
            text += f"  height {_f(v['skirt_height_m'], 3)} m"
        lines.append(("Skirt", text))
    else:
        lines.append(("Skirt", _why(obj, "skirt", frame)))
    for method, label in (("klt", "KLT"), ("cpd", "CPD")):
        median = v[f"speed_{method}_m_s"]
        if median is not None:
            text = f"median {_f(median, 3)} m/s"
            if v[f"speed_{method}_p95_m_s"] is not None:
                text += f"  p95 {_f(v[f'speed_{method}_p95_m_s'], 3)}"
            if v[f"speed_{method}_rel_m_s"] is not None:
                text += f"  rel. vent {_f(v[f'speed_{method}_rel_m_s'], 3)}"
            lines.append((label, text))
        elif has_table(obj, f"velocity_{method}"):
            lines.append((label, f"no value for frames {frame}-{frame + 1}"))
        else:
            lines.append((label, NOT_COMPUTED))
    return lines


class CHUTESCOPE_PT_products(ChuteScopePanel, bpy.types.Panel):
    bl_label = "Products"
    bl_idname = "CHUTESCOPE_PT_products"

    def draw(self, context):
        from ..addon.product_keys import products_object

        layout = self.layout
        scene = context.scene
        state = scene.chutescope_products
        col = layout.column()
        row = col.row(align=True)
        row.prop(state, "use_pivot")
        sub = row.row(align=True)
        sub.enabled = state.use_pivot
        sub.prop(state, "pivot", text="")
        row = col.row(align=True)
        row.prop(state, "velocity")
        row.prop(state, "report")
        col.prop(state, "reference_profile")
        for i, item in enumerate(state.series):
            row = col.row(align=True)
            row.prop(item, "name", text="")
            row.prop(item, "path", text="")
            row.operator("chutescope.products_remove_series", text="", icon="X").index = i
        col.operator("chutescope.products_add_series", icon="ADD")
        row = col.row(align=True)
        row.operator("chutescope.run_products", icon="PLAY")
        row.operator("chutescope.import_products", icon="IMPORT")
        col.operator("chutescope.open_report", icon="URL")
        draw_step_state(col, state, "chutescope_products")
        col = layout.column()
        col.prop(state, "skirt_trailing_frames")
        col.prop(state, "skirt_line_radius")

        obj = products_object(scene)
        box = layout.box()
        box.label(text=f"Frame {scene.frame_current}")
        for heading, text in frame_lines(obj, scene.frame_current):
            box.label(text=f"{heading}: {text}" if heading else f"    {text}")


CLASSES = (CHUTESCOPE_PT_products,)
