"""Make the repository importable as the package `chutescope`, as Blender imports it."""
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

if "chutescope" not in sys.modules:
    spec = importlib.util.spec_from_file_location("chutescope", ROOT / "__init__.py",
                                                  submodule_search_locations=[str(ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["chutescope"] = module
    spec.loader.exec_module(module)
