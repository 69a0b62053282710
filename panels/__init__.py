"""The sidebar UI: 3D View > N panel, tab "ChuteScope", one panel per step."""
