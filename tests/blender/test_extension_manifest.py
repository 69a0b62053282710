"""The extension manifest passes the validator that ships in the bpy wheel."""
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")
ROOT = Path(__file__).resolve().parents[2]


def test_manifest_is_valid_for_blender():
    scripts = Path(bpy.__file__).resolve().parents[2]  # bpy/5.0/scripts/modules/bpy/__init__.py
    validator = scripts / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    res = subprocess.run([sys.executable, str(validator), "validate", str(ROOT)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Success" in res.stdout
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    assert manifest["id"] == "chutescope" and manifest["blender_version_min"] == "4.2.0"


def test_extension_registers_and_unregisters_cleanly(clean_blend):
    assert hasattr(bpy.types, "CHUTESCOPE_OT_import_take") or "chutescope.import_take" in dir(bpy.ops.chutescope)
    assert hasattr(bpy.context.scene, "chutescope")
    assert "CHUTESCOPE_PT_take" in dir(bpy.types)
