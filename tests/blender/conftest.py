import pytest

bpy = pytest.importorskip("bpy", reason="the bpy module (pip install bpy==5.0.1) is needed for Blender tests")


@pytest.fixture
def clean_blend():
    """An empty scene with ChuteScope registered; unregistered again afterwards."""
    import chutescope

    bpy.ops.wm.read_homefile(use_empty=True)
    chutescope.register()
    yield bpy
    chutescope.unregister()
