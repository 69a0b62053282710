"""`bin/chutescope dist`: the linux-x64 zip validates, carries its wheels (never numpy), installs
into a clean Blender user folder with Blender's own operator, enables, and its operator works."""
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

from chutescope.cli.dist import DistError, build_dist  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]
MODULE = "bl_ext.user_default.chutescope"


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dist")
    try:  # wheels come from the shared cache build/wheels/linux-x64/ (downloaded on first use)
        built = build_dist(tmp / "dist", ["linux-x64"], stage_dir=tmp / "stage", log=lambda *a: None)
    except DistError as exc:
        if exc.network:
            pytest.skip(f"PyPI cannot be reached and build/wheels/ lacks wheels: {exc}")
        raise
    assert [b.platform for b in built] == ["linux-x64"]
    yield built[0]
    shutil.rmtree(tmp, ignore_errors=True)  # 0.6 GB zip, 0.6 GB staged copy


def test_linux_zip_validates_and_carries_the_wheels_but_not_numpy(linux_zip):
    assert linux_zip.validated, linux_zip.validator_output
    with zipfile.ZipFile(linux_zip.path) as z:
        names = z.namelist()
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
    wheels = {n.split("/")[1].split("-")[0].lower() for n in names if n.startswith("wheels/")}
    assert {"open3d", "opencv_contrib_python_headless", "pycolmap", "scipy", "shapely", "tomli_w", "dask",
            "distributed", "matplotlib", "jinja2", "pycpd", "meshio", "tqdm"} <= wheels
    assert "numpy" not in wheels and not any(n.startswith("numpy/") for n in names)
    assert not [n for n in names if n.startswith("wheels/") and ("win_amd64" in n or "macosx" in n)]
    assert manifest["build"]["generated"]["platforms"] == ["linux-x64"]
    assert len(manifest["wheels"]) == len(linux_zip.wheels)
    tops = {n.split("/")[0] for n in names}
    assert {"__init__.py", "blender_manifest.toml", "addon", "operators", "panels", "core"} <= tops
    assert not tops & {"tests", ".venv", "build", "dist", "demo", "bin", "tools", ".git", ".ci", ".gitignore",
                       ".pytest_cache", "requirements.txt", "requirements.lock"}
    assert not [n for n in names if "__pycache__" in n]
    assert "wheels" not in tomllib.loads((ROOT / "blender_manifest.toml").read_text())  # the source stays as it is


CHILD = r"""
import importlib, json, os, sys
user, zip_path, take = sys.argv[1:4]
site = os.path.join(user, "extensions", ".local", "lib", "python3.11", "site-packages")
os.makedirs(site, exist_ok=True)
sys.path.insert(0, site)  # the bundled wheels shadow the venv's (Blender appends this folder)
import bpy

res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
importlib.invalidate_caches()
out = {"install": sorted(res), "enabled": [a.module for a in bpy.context.preferences.addons]}
mod = sys.modules["bl_ext.user_default.chutescope"]
out["addon_files"] = sorted({m.__file__ for n, m in list(sys.modules.items())
                             if n.startswith("bl_ext.user_default.chutescope") and getattr(m, "__file__", None)})
out["import_take"] = sorted(bpy.ops.chutescope.import_take(filepath=take))
coll = next(c for c in bpy.data.collections if c.name.startswith("ChuteScope"))
out["cameras"] = sorted(o.name for o in coll.objects if o.type == "CAMERA")
import cv2, open3d, pycolmap, scipy, shapely, tomli_w, numpy
out["modules"] = {m.__name__: m.__file__ for m in (cv2, open3d, pycolmap, scipy, shapely, tomli_w, numpy)}
print("RESULT " + json.dumps(out))
"""


def test_zip_installs_enables_and_imports_a_take_in_a_clean_user_folder(linux_zip, tmp_path):
    from chutescope.core.synth.uplook import make_uplook_take

    take = make_uplook_take(tmp_path / "take", width=160, height=100, n_frames=4, drops_per_camera=1)
    user = tmp_path / "user"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user), BLENDER_USER_CONFIG=str(user / "config"),
               BLENDER_USER_SCRIPTS=str(user / "scripts"), BLENDER_USER_DATAFILES=str(user / "datafiles"),
               BLENDER_USER_EXTENSIONS=str(user / "extensions"))
    try:
        res = subprocess.run([sys.executable, "-c", CHILD, str(user), str(linux_zip.path), str(take)], env=env,
                             cwd=tmp_path, capture_output=True, text=True, timeout=900)
        _check_install(res, user, take)
    finally:
        shutil.rmtree(user, ignore_errors=True)  # 2.2 GB installed


def _check_install(res, user, take):
    from chutescope.core.footage.take import load_take

    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")]
    assert res.returncode == 0 and lines, res.stdout[-3000:] + res.stderr[-3000:]
    out = json.loads(lines[-1][len("RESULT "):])
    assert out["install"] == ["FINISHED"] and MODULE in out["enabled"]
    installed = user / "extensions" / "user_default" / "chutescope"
    assert (installed / "blender_manifest.toml").is_file()
    assert out["addon_files"] and all(Path(f).is_relative_to(installed) for f in out["addon_files"])
    assert str(installed / "__init__.py") in out["addon_files"]
    assert out["import_take"] == ["FINISHED"]
    assert out["cameras"] == sorted(load_take(take).camera_names)
    site = user / "extensions" / ".local" / "lib" / "python3.11" / "site-packages"
    for name, path in out["modules"].items():  # the add-on ran on its bundled wheels; numpy is Blender's
        assert Path(path).is_relative_to(site) == (name != "numpy"), (name, path)
