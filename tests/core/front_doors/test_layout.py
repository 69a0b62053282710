"""The house rules of docs/architecture.md, measured from the source by tools/house_metrics.py:
no import circles, nothing importing upward, no imports of another module's private names,
core/ free of bpy, the analysis layout spelled only in core/footage/take_paths.py."""
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def house():
    spec = importlib.util.spec_from_file_location("house_metrics", ROOT / "tools" / "house_metrics.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def imports(house):
    return house.import_graph(ROOT)


def test_no_import_circles(house, imports):
    assert house.import_circles(imports[0]) == []


def test_nothing_imports_upward_or_reaches_into_private_names(imports):
    graph, upward, private, bpy_in_core = imports
    assert upward == [] and private == [] and bpy_in_core == []
    assert len(graph) > 100      # the graph was read: every stage module imports something


def test_the_analysis_layout_is_spelled_only_in_take_paths(house):
    # what remains are messages that name a folder for the user, never a path the code builds
    lines = house.analysis_path_lines(ROOT)
    assert len(lines) <= 3, lines
    for line in lines:
        assert "Path(" not in line and " / " not in line and "joinpath" not in line, line


def test_the_rules_catch_what_they_forbid(house, tmp_path):
    """A circle, an upward import and a private import in a throwaway repo are all found."""
    import subprocess

    (tmp_path / "core").mkdir()
    (tmp_path / "addon").mkdir()
    for d in ("", "core", "addon"):
        (tmp_path / d / "__init__.py").write_text("")
    (tmp_path / "core" / "a.py").write_text("from .b import _helper\n")
    (tmp_path / "core" / "b.py").write_text("from . import a\n\ndef _helper():\n    pass\n")
    (tmp_path / "core" / "c.py").write_text("from ..addon import ui\n")
    (tmp_path / "addon" / "ui.py").write_text("import bpy\n")
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    subprocess.run(["git", "add", "-A"], cwd=tmp_path, check=True)
    graph, upward, private, _ = house.import_graph(tmp_path)
    assert house.import_circles(graph) == [["chutescope.core.a", "chutescope.core.b"]]
    assert [u.split(" -> ")[1] for u in upward] == ["chutescope.addon"]
    assert private == ["core/a.py:1 chutescope.core.b._helper"]
