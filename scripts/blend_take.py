"""Build a take's .blend: `blender -b -P scripts/blend_take.py -- TAKE -o scene.blend`
or, with the bpy module, `python scripts/blend_take.py TAKE -o scene.blend`."""
import argparse
import importlib.util
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _import_chutescope():
    """Import this checkout as `chutescope`; inside Blender, borrow the project's venv packages."""
    venv_site = ROOT / ".venv" / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    if venv_site.is_dir() and str(venv_site) not in sys.path and sysconfig.get_paths()["purelib"] != str(venv_site):
        sys.path.append(str(venv_site))  # after Blender's own paths: Blender's numpy stays first
    if "chutescope" not in sys.modules:
        spec = importlib.util.spec_from_file_location("chutescope", ROOT / "__init__.py",
                                                      submodule_search_locations=[str(ROOT)])
        sys.modules["chutescope"] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules["chutescope"])


def main(argv):
    parser = argparse.ArgumentParser(prog="blend_take.py", description=__doc__)
    parser.add_argument("take", help="take folder or take.toml")
    parser.add_argument("-o", "--output", required=True, help="the .blend to write")
    parser.add_argument("--no-footage", action="store_true")
    args = parser.parse_args(argv)
    _import_chutescope()
    from chutescope.cli.blend_file import build_blend
    from chutescope.core.errors import ChuteScopeError

    try:
        result = build_blend(args.take, args.output, footage=not args.no_footage)
    except ChuteScopeError as exc:
        print(f"blend_take: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {result['blend']}: {len(result['cameras'])} cameras, {result['n_sets']} frame sets")
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    code = main(argv)
    if code:
        sys.exit(code)
