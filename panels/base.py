"""What every ChuteScope panel shares: the 3D View sidebar tab "ChuteScope"."""


class ChuteScopePanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ChuteScope"
