"""`bin/chutescope dist`: installable extension zips, one per platform, with the runtime wheels bundled.

The runtime set is requirements.txt less bpy, pytest and numpy (Blender ships numpy), closed over
the wheels' own Requires-Dist for each platform, at the versions pinned in requirements.txt /
requirements.lock. Wheels are downloaded once into build/wheels/<platform>/. The add-on source is
selected by Blender's own `blender_ext.py build` (so the manifest's paths_exclude_pattern applies
exactly as Blender applies it) and staged per platform into build/stage/<platform>/ with its wheels
and a manifest that sets `wheels` and `platforms`; `blender_ext.py build --split-platforms` writes
each zip and `blender_ext.py validate` checks it. The repository's blender_manifest.toml is never
written.
"""
from __future__ import annotations

import importlib.metadata
import importlib.util
import re
import shutil
import subprocess
import sys
import time
import tomllib
import zipfile
from dataclasses import dataclass, field
from email.parser import Parser
from pathlib import Path

from ..core.errors import ChuteScopeError

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build"
NOT_BUNDLED = {"bpy", "pytest", "numpy"}  # numpy: Blender's own is used
PYTHON = "3.11"  # Blender 4.2 - 5.0

_ENV = {"python_version": PYTHON, "python_full_version": PYTHON + ".13", "implementation_name": "cpython",
        "implementation_version": PYTHON + ".13", "platform_python_implementation": "CPython"}


@dataclass(frozen=True)
class Platform:
    tags: tuple[str, ...]  # pip --platform values, most portable first (pip prefers earlier ones)
    markers: dict


PLATFORMS = {
    # Blender's Linux builds need glibc 2.28; open3d 0.20.0 has manylinux_2_35 wheels only (the
    # "needs" column of the table reports the glibc a zip really needs)
    "linux-x64": Platform(("manylinux1_x86_64", "manylinux2010_x86_64", "manylinux2014_x86_64",
                           "manylinux_2_17_x86_64", "manylinux_2_24_x86_64", "manylinux_2_27_x86_64",
                           "manylinux_2_28_x86_64", "manylinux_2_31_x86_64", "manylinux_2_34_x86_64",
                           "manylinux_2_35_x86_64"),
                          dict(_ENV, os_name="posix", sys_platform="linux", platform_system="Linux",
                               platform_machine="x86_64")),
    "windows-x64": Platform(("win_amd64",),
                            dict(_ENV, os_name="nt", sys_platform="win32", platform_system="Windows",
                                 platform_machine="AMD64")),
    # Blender 5.0 needs macOS 11.2; pip adds the older and universal2 tags of each
    "macos-arm64": Platform(tuple(f"macosx_{v}_0_arm64" for v in (11, 12, 13, 14, 15)),
                            dict(_ENV, os_name="posix", sys_platform="darwin", platform_system="Darwin",
                                 platform_machine="arm64")),
}

_NETWORK = re.compile(r"NewConnectionError|Failed to establish|Temporary failure in name resolution|Name or service "
                      r"not known|Max retries exceeded|ConnectTimeout|ReadTimeout|ProxyError|Network is unreachable|"
                      r"Could not fetch URL|SSLError", re.I)


class DistError(ChuteScopeError):
    """The extension could not be built; `network` is true when PyPI could not be reached."""

    def __init__(self, what: str, *, network: bool = False, **kw):
        self.network = network
        super().__init__(what, **kw)


@dataclass
class BuiltZip:
    platform: str
    path: Path
    size_bytes: int
    wheels: list[str]
    validated: bool
    validator_output: str
    needs: str = ""  # the newest glibc / macOS a bundled wheel asks for


@dataclass
class _Resolved:
    wheels: dict[str, Path] = field(default_factory=dict)  # canonical name -> wheel file
    notes: list[str] = field(default_factory=list)


def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def blender_ext() -> Path:
    """Blender's extension tool, from the bpy wheel (found without importing bpy)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.origin:
        raise DistError("the bpy module is not installed", fix="run tools/setup.sh (pip install bpy==5.0.1)")
    found = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise DistError("blender_ext.py is not in the bpy wheel", path=Path(spec.origin).parent)
    return found[-1]


def _run_blender_ext(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(blender_ext()), *args], capture_output=True, text=True)


def _pins(platform: str | None = None, root: Path = ROOT) -> tuple[list, dict[str, str]]:
    """(top-level runtime requirements, {canonical name: pinned version}) for `platform`: lines of
    requirements.txt / requirements.lock whose environment marker is false there are left out
    (requirements.lock pins what only Windows or macOS need with markers, colorama; sys_platform ==
    "win32"). With no platform, every line counts."""
    from packaging.requirements import Requirement

    env = PLATFORMS[platform].markers if platform else None
    pins: dict[str, str] = {}
    top = []
    for name, is_top in (("requirements.lock", False), ("requirements.txt", True)):
        here: dict[str, str] = {}
        for line in (root / name).read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            req = Requirement(line)
            if env is not None and req.marker is not None and not req.marker.evaluate(dict(env, extra="")):
                continue
            spec = [s for s in req.specifier if s.operator == "=="]
            if spec:
                key = _canon(req.name)
                if here.get(key, spec[0].version) != spec[0].version:
                    raise DistError(f"{name} pins {req.name} at both {here[key]} and {spec[0].version}"
                                    f"{' for ' + platform if platform else ''}",
                                    fix="give the lines markers that exclude each other")
                here[key] = pins[key] = spec[0].version
            if is_top and _canon(req.name) not in NOT_BUNDLED:
                top.append(req)
    return top, pins


def _cached(cache: Path, name: str, version: str | None) -> Path | None:
    from packaging.utils import parse_wheel_filename
    from packaging.version import Version

    for whl in sorted(cache.glob("*.whl")):
        wname, wver, _, _ = parse_wheel_filename(whl.name)
        if _canon(wname) == name and (version is None or wver == Version(version)):
            return whl
    return None


def _pip_download(cache: Path, platform: str, reqs: list[str]) -> tuple[int, str]:
    cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "--only-binary=:all:",
           "--no-deps", "--python-version", PYTHON, "--implementation", "cp", "--dest", str(cache)]
    for tag in PLATFORMS[platform].tags:
        cmd += ["--platform", tag]
    res = subprocess.run(cmd + reqs, capture_output=True, text=True)
    return res.returncode, res.stdout + res.stderr


def _index_reachable() -> bool:
    """Whether pip's package index answers at all (pip with no retries fails silently)."""
    import os
    import urllib.error
    import urllib.request

    index = os.environ.get("PIP_INDEX_URL") or "https://pypi.org/simple"
    try:
        urllib.request.urlopen(index.rstrip("/") + "/pip/", timeout=20).close()
    except urllib.error.HTTPError:
        return True
    except (OSError, ValueError):
        return False
    return True


def _requires(whl: Path) -> list[str]:
    with zipfile.ZipFile(whl) as z:
        meta = next(n for n in z.namelist() if n.count("/") == 1 and n.endswith(".dist-info/METADATA"))
        return Parser().parsestr(z.read(meta).decode("utf-8")).get_all("Requires-Dist") or []


def _resolve(platform: str, cache: Path, skip_missing: bool, log) -> _Resolved:
    """Download (or find in the cache) every runtime wheel for one platform."""
    from packaging.requirements import Requirement
    from packaging.version import Version

    top, pins = _pins(platform)
    blender_numpy = Version(pins["numpy"])
    env = PLATFORMS[platform].markers
    cache.mkdir(parents=True, exist_ok=True)
    out = _Resolved()
    extras: dict[str, set[str]] = {}
    specs: dict[str, list] = {}
    done: dict[str, frozenset] = {}
    missing: set[str] = set()
    pip_error: dict[str, str] = {}
    unpinned: list[str] = []

    def want(req, parent: str) -> None:
        name = _canon(req.name)
        if name == "numpy":
            if not req.specifier.contains(blender_numpy, prereleases=True):
                raise DistError(f"{parent} needs numpy{req.specifier}, Blender ships numpy {blender_numpy}: the "
                                f"extension would need a second numpy", fix=f"pin a {parent} that works with numpy "
                                f"{blender_numpy}")
            return
        if name in NOT_BUNDLED:
            out.notes.append(f"{platform}: {parent} asks for {req.name}; not bundled")
            return
        extras.setdefault(name, set()).update(req.extras)
        specs.setdefault(name, []).append((req.specifier, parent))

    def version(name: str) -> str | None:
        if name in pins:
            return pins[name]
        try:
            v = importlib.metadata.version(name)
            out.notes.append(f"{name} is not pinned in requirements.lock; bundling the venv's {v}")
            return v
        except importlib.metadata.PackageNotFoundError:
            return None

    for req in top:
        want(req, "requirements.txt")
    while todo := [n for n in extras if done.get(n) != frozenset(extras[n]) and n not in missing]:
        fetch = []
        for name in todo:
            v = version(name)
            if _cached(cache, name, v) is None:
                fetch.append(f"{name}=={v}" if v else name + ",".join(str(s) for s, _ in specs[name] if str(s)))
        if fetch:
            log(f"  {platform}: downloading {len(fetch)} wheels: {' '.join(fetch)}")
            rc, text = _pip_download(cache, platform, fetch)
            if rc:  # find which ones have no wheel, and why
                for r in fetch:
                    name = _canon(Requirement(r).name)
                    if len(fetch) == 1 or _cached(cache, name, version(name)) is None:
                        text = _pip_download(cache, platform, [r])[1] if len(fetch) > 1 else text
                        if _NETWORK.search(text) or ("from versions: none" in text and not _index_reachable()):
                            why = _NETWORK.search(text)
                            raise DistError(f"PyPI could not be reached to download wheels for {platform}"
                                            f"{': ' + why.group(0) if why else ''}", network=True,
                                            fix="connect once; the wheels are then cached in build/wheels/")
                        errors = [ln.strip() for ln in text.splitlines() if ln.startswith("ERROR")]
                        pip_error[name] = errors[-1] if errors else text.strip()[-200:]
        for name in todo:
            v = version(name)
            whl = _cached(cache, name, v)
            if whl is None:
                parents = ", ".join(sorted({p for _, p in specs[name]}))
                what = (f"no {platform} wheel of {name} {v or ''} for Python {PYTHON} on PyPI (tags "
                        f"{', '.join(PLATFORMS[platform].tags)}; needed by {parents}; pip: "
                        f"{pip_error.get(name, '?')})")
                if not skip_missing:
                    raise DistError(what, fix=f"pin a version of {name} that has one, leave {platform} out "
                                              f"(--platform ...), or pass --skip-missing to build without it")
                log(f"  warning: {what}; left out (--skip-missing)")
                out.notes.append(f"{platform}: {name} {v or ''} left out (no wheel)")
                missing.add(name)
                continue
            for spec, parent in specs[name]:
                if v and not spec.contains(Version(v), prereleases=True):
                    out.notes.append(f"{platform}: {parent} asks for {name}{spec}, the pin is {v}")
            if v is None:
                unpinned.append(name)
            out.wheels[name] = whl
            done[name] = frozenset(extras[name])
            for line in _requires(whl):
                req = Requirement(line)
                if req.marker is None or any(req.marker.evaluate(dict(env, extra=e))
                                             for e in ("", *extras[name])):
                    want(req, name)
    for name in unpinned:
        out.notes.append(f"{platform}: {name} (for {', '.join(sorted({p for _, p in specs[name]}))}) is pinned "
                         f"nowhere and not in the venv; bundling the newest, {out.wheels[name].name}")
    for name, whl in out.wheels.items():
        with zipfile.ZipFile(whl) as z:
            if any(n.startswith("numpy/") for n in z.namelist()):
                raise DistError(f"the {name} wheel carries its own numpy", path=whl)
    return out


def _needs(wheels: list[Path]) -> str:
    """The glibc or macOS version the platform wheels ask for: the newest over the wheels of the
    oldest each accepts (a wheel tagged manylinux2014.manylinux_2_28 runs on glibc 2.17)."""
    legacy = {"manylinux1": (2, 5), "manylinux2010": (2, 12), "manylinux2014": (2, 17)}
    found = []
    for whl in wheels:
        per_wheel = []
        for tag in whl.stem.split("-")[-1].split("."):
            m = re.match(r"(manylinux|macosx)_(\d+)_(\d+)_", tag)
            if m:
                per_wheel.append(("glibc" if m.group(1) == "manylinux" else "macOS", int(m.group(2)), int(m.group(3))))
            elif tag.split("_")[0] in legacy:
                per_wheel.append(("glibc", *legacy[tag.split("_")[0]]))
        if per_wheel:
            found.append(min(per_wheel, key=lambda t: t[1:]))
    if not found:
        return ""
    kind, a, b = max(found, key=lambda t: t[1:])
    return f"{kind} {a}.{b}"


def _source(stage: Path) -> Path:
    """The add-on source as Blender's own build selects it (the manifest's paths_exclude_pattern)."""
    src = stage / "source"
    shutil.rmtree(stage, ignore_errors=True)
    src.mkdir(parents=True)
    source_zip = stage / "source.zip"
    res = _run_blender_ext("build", "--source-dir", str(ROOT), "--output-filepath", str(source_zip))
    if res.returncode:
        raise DistError(f"blender_ext.py build of the source failed: {(res.stdout + res.stderr).strip()}")
    with zipfile.ZipFile(source_zip) as z:
        # dot-files (.gitignore) are no part of an add-on; blender_ext's default excludes them too
        z.extractall(src, [n for n in z.namelist() if not any(p.startswith(".") for p in n.split("/"))])
    source_zip.unlink()
    return src


def _stage_platform(src: Path, stage: Path, platform: str, wheels: list[Path]) -> Path:
    """src plus wheels/ (hard links into the cache where possible) and the manifest with
    `platforms` and `wheels` set: the tree `blender_ext.py build --split-platforms` zips."""
    import tomli_w

    shutil.copytree(src, stage)
    (stage / "wheels").mkdir()
    for whl in wheels:
        try:
            (stage / "wheels" / whl.name).hardlink_to(whl)
        except OSError:
            shutil.copy2(whl, stage / "wheels" / whl.name)
    manifest = tomllib.loads((stage / "blender_manifest.toml").read_text())
    manifest["platforms"] = [platform]
    manifest["wheels"] = [f"./wheels/{w.name}" for w in sorted(wheels)]
    (stage / "blender_manifest.toml").write_text("# Staged by `bin/chutescope dist`; do not edit.\n" +
                                                 tomli_w.dumps(manifest))
    return stage


def build_dist(out_dir: str | Path = "dist", platforms: list[str] | None = None, *, cache_dir: str | Path | None = None,
               stage_dir: str | Path | None = None, skip_missing: bool = False, log=print) -> list[BuiltZip]:
    """Build and validate one extension zip per platform in `out_dir`; returns what was built."""
    platforms = list(dict.fromkeys(platforms or PLATFORMS))
    for p in platforms:
        if p not in PLATFORMS:
            raise DistError(f"unknown platform {p!r}", fix=f"use one of {', '.join(PLATFORMS)}")
    cache = Path(cache_dir) if cache_dir else BUILD / "wheels"
    stage = Path(stage_dir) if stage_dir else BUILD / "stage"
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    resolved = {p: _resolve(p, cache / p, skip_missing, log) for p in platforms}
    for note in dict.fromkeys(n for r in resolved.values() for n in r.notes):
        log(f"  note: {note}")
    src = _source(stage)
    built = []
    for p in platforms:
        wheels = sorted(resolved[p].wheels.values())
        tree = _stage_platform(src, stage / p, p, wheels)
        res = _run_blender_ext("build", "--source-dir", str(tree), "--output-dir", str(out), "--split-platforms")
        if res.returncode:
            raise DistError(f"blender_ext.py build for {p} failed: {(res.stdout + res.stderr).strip()}")
        manifest = tomllib.loads((tree / "blender_manifest.toml").read_text())
        zpath = out / f"{manifest['id']}-{manifest['version']}-{p.replace('-', '_')}.zip"
        with zipfile.ZipFile(zpath) as z:
            in_zip = sorted(n.split("/", 1)[1] for n in z.namelist() if n.startswith("wheels/") and n.endswith(".whl"))
        if in_zip != [w.name for w in wheels]:
            raise DistError(f"{zpath.name} holds other wheels than resolved for {p}", path=zpath)
        check = _run_blender_ext("validate", str(zpath))
        text = (check.stdout + check.stderr).strip()
        built.append(BuiltZip(p, zpath, zpath.stat().st_size, in_zip, check.returncode == 0 and "Success" in text,
                              text, _needs(wheels)))
    return built


def format_table(built: list[BuiltZip]) -> str:
    rows = [("platform", "zip", "size MB", "wheels", "needs", "validator")]
    for b in built:
        rows.append((b.platform, str(b.path), f"{b.size_bytes / 1e6:.1f}", str(len(b.wheels)), b.needs or "-",
                     "ok" if b.validated else "FAILED: " + b.validator_output.splitlines()[-1][:80]))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i != 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
                     for r in rows)


def cmd_dist(args) -> int:
    t0 = time.perf_counter()
    built = build_dist(args.out, args.platform, skip_missing=args.skip_missing)
    print(format_table(built))
    print(f"built {len(built)} extension zips in {time.perf_counter() - t0:.0f} s")
    return 0 if all(b.validated for b in built) else 1


def add_parser(sub) -> None:
    d = sub.add_parser("dist", help="build the installable extension: one zip per platform with its wheels",
                       description="Per-platform extension zips (Blender: Edit > Preferences > Get Extensions > "
                                   "Install from Disk) with the runtime wheels bundled (numpy is Blender's own), "
                                   "each checked by the validator in the bpy wheel. Wheels are cached in "
                                   "build/wheels/<platform>/.")
    d.add_argument("--out", default="dist", help="output folder (default ./dist)")
    d.add_argument("--platform", action="append", choices=list(PLATFORMS),
                   help="a platform to build; repeatable (default: all of them)")
    d.add_argument("--skip-missing", action="store_true",
                   help="leave out, with a warning, a package that has no wheel for a platform (default: fail)")
    d.set_defaults(func=cmd_dist)
