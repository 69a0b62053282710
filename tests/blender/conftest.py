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


@pytest.fixture
def checking_panel():
    """A stand-in `self` for a panel's draw(): its layout records nothing, only checks that
    every property drawn exists on the data it is drawn from."""
    import types

    class Layout:
        def __getattr__(self, name):
            return lambda *a, **k: Layout()

        def __setattr__(self, name, value):
            pass

        def prop(self, data, prop, **k):
            assert prop in data.bl_rna.properties, prop
            return Layout()

    return types.SimpleNamespace(layout=Layout())
