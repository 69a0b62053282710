"""requirements.lock against the venv: every installed distribution is pinned at its installed version,
every unconditioned pin is installed at that version, and the marker lines (what only Windows or macOS
need, written by tools/lock.py) parse, are false here and true on a platform `bin/chutescope dist`
builds; cli/dist.py takes for each platform just the lines whose marker holds there."""
import importlib.metadata
import re
import sysconfig
from pathlib import Path

import pytest

try:
    from packaging.markers import default_environment
    from packaging.requirements import Requirement
except ImportError:  # pip's vendored copy
    from pip._vendor.packaging.markers import default_environment
    from pip._vendor.packaging.requirements import Requirement

from chutescope.cli.dist import PLATFORMS, DistError, _pins

ROOT = Path(__file__).resolve().parents[3]
LOCK = ROOT / "requirements.lock"
# Distributions of the venv that the lock leaves out, with the reason. The checkout itself is no
# distribution (tools/setup.sh puts it on sys.path with a .pth file), and pip and setuptools are pinned:
# setup.sh installs pip at its pin, and dash needs setuptools at run time.
EXCLUDED: dict[str, str] = {}


def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _lock_lines(path: Path = LOCK) -> list[tuple[int, str, Requirement]]:
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if text:
            out.append((n, text, Requirement(text)))
    return out


def _pin(req: Requirement) -> str | None:
    spec = list(req.specifier)
    return spec[0].version if len(spec) == 1 and spec[0].operator == "==" else None


def _venv() -> dict[str, tuple[str, str]]:
    """{canonical name: (name, version)} of the distributions in the venv's site-packages."""
    paths = list(dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]))
    found = {}
    for d in importlib.metadata.distributions(path=paths):
        found.setdefault(_canon(d.metadata["Name"]), (d.metadata["Name"], d.version))
    assert found, paths
    return found


def test_every_lock_line_is_an_exact_pin_once():
    seen = {}
    for n, text, req in _lock_lines():
        assert _pin(req), f"requirements.lock:{n}: {text!r} is not name==version"
        key = (_canon(req.name), str(req.marker))
        assert key not in seen, f"requirements.lock:{n}: {req.name} again (line {seen[key]})"
        seen[key] = n


def test_every_installed_distribution_is_pinned_at_its_installed_version():
    pins = {_canon(r.name): _pin(r) for _, _, r in _lock_lines() if r.marker is None}
    wrong = [f"{name}=={version} (lock: {pins.get(key, 'absent')})" for key, (name, version) in sorted(_venv().items())
             if key not in EXCLUDED and pins.get(key) != version]
    assert not wrong, "installed but not pinned at that version in requirements.lock (run tools/lock.py):\n" + \
        "\n".join(wrong)


def test_every_unconditioned_pin_is_installed_at_its_version():
    venv = _venv()
    wrong = [f"line {n}: {text} (installed: {venv.get(_canon(r.name), (None, 'absent'))[1]})"
             for n, text, r in _lock_lines() if r.marker is None and venv.get(_canon(r.name), (0, 0))[1] != _pin(r)]
    assert not wrong, "pinned in requirements.lock but not installed at that version (run tools/setup.sh):\n" + \
        "\n".join(wrong)


def test_marker_lines_are_false_here_and_true_on_a_platform_that_is_built():
    here = default_environment()
    marked = [(n, text, r) for n, text, r in _lock_lines() if r.marker is not None]
    assert any(_canon(r.name) == "colorama" for _, _, r in marked)  # tqdm, pytest and ipython on Windows
    for n, text, r in marked:
        assert not r.marker.evaluate(dict(here, extra="")), f"requirements.lock:{n}: {text!r} holds here, so " \
            f"it belongs in the venv as an unconditioned pin"
        assert [p for p, plat in PLATFORMS.items() if r.marker.evaluate(dict(plat.markers, extra=""))], \
            f"requirements.lock:{n}: {text!r} holds on none of {', '.join(PLATFORMS)}"
        assert _canon(r.name) not in _venv(), f"requirements.lock:{n}: {r.name} is installed; pin it unconditioned"


def test_dist_takes_the_marker_lines_of_the_platform_it_builds():
    pins = {p: _pins(p)[1] for p in PLATFORMS}
    assert "colorama" in pins["windows-x64"]
    assert "colorama" not in pins["linux-x64"] and "colorama" not in pins["macos-arm64"]
    assert pins["linux-x64"]["numpy"] == pins["windows-x64"]["numpy"] == "1.26.4"


def test_dist_pins_follow_markers(tmp_path):
    (tmp_path / "requirements.lock").write_text(
        "# header\nbar==3.0\nfoo==1.0; sys_platform == \"win32\"  # a comment\n"
        "foo==2.0; sys_platform == \"darwin\"\nwinonly==0.4.6; sys_platform == \"win32\" or sys_platform == \"darwin\"\n")
    (tmp_path / "requirements.txt").write_text("qux==2.0\nbaz==1.0; platform_system == \"Linux\"\nbpy==5.0.1\n")
    got = {p: _pins(p, tmp_path) for p in PLATFORMS}
    assert got["linux-x64"][1] == {"bar": "3.0", "qux": "2.0", "baz": "1.0", "bpy": "5.0.1"}
    assert got["windows-x64"][1] == {"bar": "3.0", "foo": "1.0", "winonly": "0.4.6", "qux": "2.0", "bpy": "5.0.1"}
    assert got["macos-arm64"][1] == {"bar": "3.0", "foo": "2.0", "winonly": "0.4.6", "qux": "2.0", "bpy": "5.0.1"}
    assert [r.name for r in got["linux-x64"][0]] == ["qux", "baz"]  # bpy is never bundled
    assert [r.name for r in got["windows-x64"][0]] == ["qux"]


def test_dist_refuses_two_pins_that_hold_on_one_platform(tmp_path):
    (tmp_path / "requirements.lock").write_text("foo==1.0; os_name == \"nt\"\nfoo==2.0; sys_platform == \"win32\"\n")
    (tmp_path / "requirements.txt").write_text("")
    assert _pins("linux-x64", tmp_path)[1] == {}
    with pytest.raises(DistError, match="foo at both 1.0 and 2.0 for windows-x64"):
        _pins("windows-x64", tmp_path)


def test_setup_installs_under_the_lock_and_reinstalls_when_it_changes():
    setup = (ROOT / "tools" / "setup.sh").read_text()
    stamp = next(ln for ln in setup.splitlines() if ln.startswith("WANT="))
    assert '"$ROOT/requirements.txt"' in stamp and '"$ROOT/requirements.lock"' in stamp and "sha256sum" in stamp
    installs = [ln for ln in setup.splitlines() if "-m pip install" in ln]
    assert len(installs) == 2 and all('-c "$ROOT/requirements.lock"' in ln for ln in installs), installs
