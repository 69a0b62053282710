"""What every ChuteScope panel shares: the 3D View sidebar tab "ChuteScope", and the block
showing a step's state (not run / running with its progress and a Cancel button / done /
failed or cancelled with the reason)."""

STATUS_ICONS = {"failed": "ERROR", "done": "CHECKMARK", "running": "SORTTIME", "cancelled": "CANCEL"}


class ChuteScopePanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ChuteScope"


def draw_step_state(layout, state, step: str, max_lines: int = 6) -> None:
    """The step's status, its progress and Cancel while running, and its message, one line per
    '; '-separated part. `step` is the state's scene property (e.g. "chutescope_reconstruction")."""
    row = layout.row()
    row.label(text=f"Status: {state.status}", icon=STATUS_ICONS.get(state.status, "INFO"))
    if state.status == "running":
        row.operator("chutescope.cancel_job", text="Cancel", icon="CANCEL").step = step
        if state.progress:
            layout.label(text=state.progress)
    if state.message:
        for line in state.message.split("; ")[:max_lines]:
            layout.label(text=line)
