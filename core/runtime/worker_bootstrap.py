"""Code that makes a fresh Python process load ChuteScope under the name this process knows it
by, before it unpickles anything of ChuteScope's.

Worker processes are spawned: they import what they run by module name. Inside Blender the
package is "chutescope" (legacy add-on) or "bl_ext.<repo>.chutescope" (extension), and a
fresh interpreter can import neither by itself; so every worker first runs this code, which
loads the package from this process's own files under this process's own name."""
from __future__ import annotations

import sys
import types
from contextlib import contextmanager
from pathlib import Path

PACKAGE = __name__.rpartition(".core.")[0]          # "chutescope", or "bl_ext.user_default.chutescope"
ROOT = str(Path(__file__).resolve().parents[2])      # the folder holding the package's __init__.py

_TEMPLATE = '''
import importlib.util as _util, sys as _sys, types as _types
_name, _root = {package!r}, {root!r}
if _name not in _sys.modules:
    _parts = _name.split(".")
    for _i in range(1, len(_parts)):                 # bl_ext, bl_ext.user_default: plain namespaces
        _sys.modules.setdefault(".".join(_parts[:_i]), _types.ModuleType(".".join(_parts[:_i]))).__path__ = []
    _spec = _util.spec_from_file_location(_name, _root + "/__init__.py", submodule_search_locations=[_root])
    _sys.modules[_name] = _util.module_from_spec(_spec)
    _spec.loader.exec_module(_sys.modules[_name])
'''


def bootstrap_code(then: str = "") -> str:
    """Python source: load the package (when the process has not), then run `then`, in which
    the package is importable as PACKAGE."""
    return _TEMPLATE.format(package=PACKAGE, root=ROOT) + then


@contextmanager
def main_script_hidden():
    """While it lasts, spawned processes do not re-run this process's main script.

    A spawned child imports the parent's `__main__` file first (as `__mp_main__`). A script
    run by `blender -b --python script.py` is that file, is not written for it (no
    `if __name__ == "__main__":`), and imports bpy, which a plain interpreter lacks: every worker
    would die. Jobs start their processes inside this context, with a `__main__` that names no file."""
    saved = sys.modules.get("__main__")
    if saved is None or getattr(saved, "__file__", None) is None:
        yield
        return
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = saved
