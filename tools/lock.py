"""Write requirements.lock: every distribution of the venv pinned at its installed version, plus the
packages the other platforms need (Windows, macOS) pinned with an environment marker.

    .venv/bin/python tools/lock.py            # rewrite requirements.lock (needs PyPI for the markers)
    .venv/bin/python tools/lock.py --check    # exit 1 when requirements.lock is not what it would write
    .venv/bin/python tools/lock.py --upgrade  # also move the marker-only pins to the newest versions

The unconditioned lines are the venv (importlib.metadata), pip and setuptools included: tools/setup.sh
installs pip at its pin, and dash needs setuptools at run time. For the marker lines, requirements.txt is
walked over Requires-Dist once per platform of `bin/chutescope dist` (cli/dist.py PLATFORMS, Python 3.11),
with the markers evaluated for that platform: Linux reads the installed metadata; Windows and macOS read
the metadata of the pinned wheels for that platform (pip install --dry-run --no-deps --report, which
fetches only the metadata), because a platform's wheel may ask for other packages. A package reached
only off Linux gets a line with a marker naming the platforms that need it, at the version already in
requirements.lock when that still satisfies what asks for it (else, or with --upgrade, the newest the
index serves). pip itself cannot do this: `pip install --platform` picks wheels for the target but
evaluates markers for the running interpreter.
"""
from __future__ import annotations

import argparse
import importlib.metadata
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
SYS_PLATFORM = {"linux-x64": "linux", "windows-x64": "win32", "macos-arm64": "darwin"}

HEADER = """\
# Every package of the venv at its installed version (pip and setuptools included), and, with a marker,
# what Windows or macOS need besides (Requires-Dist of those platforms' wheels). Used as constraints:
# tools/setup.sh runs `pip install -r requirements.txt -c requirements.lock`; cli/dist.py takes the lines
# whose marker holds for the platform it builds. Written by tools/lock.py (.venv/bin/python tools/lock.py,
# after changing requirements.txt and installing); do not edit by hand. tests/core/front_doors/test_lock.py
# checks it against the venv.
"""


def canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: Path = LOCK) -> list[Requirement]:
    out = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            out.append(Requirement(line))
    return out


def pinned(req: Requirement) -> str | None:
    spec = [s for s in req.specifier if s.operator == "=="]
    return spec[0].version if spec else None


def installed() -> dict[str, importlib.metadata.Distribution]:
    return {canon(d.metadata["Name"]): d for d in importlib.metadata.distributions()}


def _dry_run(platform: str, reqs: list[str]) -> tuple[dict[str, tuple[str, str, list[str]]], str]:
    """{canonical name: (name, version, Requires-Dist)} of the wheels pip would pick for `platform`."""
    from chutescope.cli.dist import PLATFORMS, PYTHON

    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--no-deps", "--quiet",
               "--disable-pip-version-check", "--only-binary=:all:", "--python-version", PYTHON,
               "--implementation", "cp", "--report", str(report)]
        for tag in PLATFORMS[platform].tags:
            cmd += ["--platform", tag]
        res = subprocess.run(cmd + reqs, capture_output=True, text=True)
        if res.returncode:
            return {}, res.stdout + res.stderr
        found = {}
        for item in json.loads(report.read_text())["install"]:
            meta = item["metadata"]
            found[canon(meta["name"])] = (meta["name"], meta["version"], meta.get("requires_dist") or [])
        return found, ""


class Metadata:
    """Requires-Dist of name==version on a platform: the venv's for Linux, the platform wheel's otherwise."""

    def __init__(self, venv):
        self.venv = venv
        self.cache: dict[tuple[str, str, str], list[str]] = {}
        self.newest: dict[tuple[str, str, str], str] = {}
        self.names: dict[str, str] = {}  # canonical -> the project's own spelling
        self.no_wheel: dict[tuple[str, str], str] = {}  # (platform, requirement) -> pip's error

    def prefetch(self, platform: str, pins: dict[str, str]) -> None:
        reqs = [f"{n}=={v}" for n, v in sorted(pins.items()) if (platform, n, v) not in self.cache]
        if not reqs:
            return
        found, _ = _dry_run(platform, reqs)
        if not found:  # one of them has no wheel: find which, one at a time
            for r in reqs:
                self.prefetch_one(platform, r)
            return
        self._keep(platform, found)

    def _keep(self, platform: str, found: dict) -> None:
        for name, (display, v, requires) in found.items():
            self.cache[(platform, name, v)] = requires
            self.names[name] = display

    def prefetch_one(self, platform: str, req: str) -> bool:
        found, err = _dry_run(platform, [req])
        if not found:
            lines = [ln for ln in err.splitlines() if ln.startswith("ERROR")]
            self.no_wheel[(platform, req)] = lines[-1] if lines else err.strip()[-300:]
            print(f"lock: warning: no {platform} wheel for {req} ({self.no_wheel[(platform, req)]}); "
                  f"its Requires-Dist there is taken as none", file=sys.stderr)
            return False
        self._keep(platform, found)
        for name, (_, v, _) in found.items():
            self.newest[(platform, name, req)] = v
        return True

    def requires(self, platform: str, name: str, version: str) -> list[str]:
        if platform == "linux-x64" and name in self.venv and self.venv[name].version == version:
            return self.venv[name].requires or []
        if (platform, name, version) not in self.cache and not self.prefetch_one(platform, f"{name}=={version}"):
            return []
        return self.cache[(platform, name, version)]


def walk(platform: str, top: list[Requirement], choose, meta: Metadata) -> dict[str, str]:
    """{canonical name: version} that requirements.txt needs on `platform`."""
    from chutescope.cli.dist import PLATFORMS

    env = PLATFORMS[platform].markers
    extras: dict[str, set[str]] = {}
    specs: dict[str, SpecifierSet] = {}
    done: dict[str, frozenset] = {}
    versions: dict[str, str] = {}

    def want(req: Requirement) -> None:
        name = canon(req.name)
        extras.setdefault(name, set()).update(req.extras)
        specs[name] = specs.get(name, SpecifierSet()) & req.specifier

    for req in top:
        if req.marker is None or req.marker.evaluate(env):
            want(req)
    while todo := [n for n in extras if done.get(n) != frozenset(extras[n])]:
        meta.prefetch(platform, {n: v for n in todo if (v := choose(platform, n, specs[n], peek=True))})
        for name in todo:
            v = versions.setdefault(name, choose(platform, name, specs[name]))
            if not specs[name].contains(Version(v), prereleases=True):
                raise SystemExit(f"lock: {platform}: {name} is pinned at {v}, but something asks for "
                                 f"{name}{specs[name]}")
            done[name] = frozenset(extras[name])
            for line in meta.requires(platform, name, v):
                req = Requirement(line)
                if req.marker is None or any(req.marker.evaluate(dict(env, extra=e)) for e in ("", *extras[name])):
                    want(req)
    return versions


def marker_for(platforms: list[str]) -> str:
    return " or ".join(f'sys_platform == "{SYS_PLATFORM[p]}"' for p in platforms)


def build(upgrade: bool = False) -> str:
    from chutescope.cli.dist import PLATFORMS

    venv = installed()
    if sys.platform != "linux":
        raise SystemExit("lock: run this with the Linux venv (.venv/bin/python tools/lock.py)")
    old = {canon(r.name): pinned(r) for r in read_lock() if r.marker is not None} if LOCK.exists() else {}
    top = [Requirement(ln.split("#", 1)[0].strip()) for ln in (ROOT / "requirements.txt").read_text().splitlines()
           if ln.split("#", 1)[0].strip()]
    meta = Metadata(venv)

    def choose(platform: str, name: str, spec: SpecifierSet, peek: bool = False) -> str | None:
        if name in venv:
            return venv[name].version
        if not upgrade and old.get(name) and spec.contains(Version(old[name]), prereleases=True):
            return old[name]
        if peek:
            return None
        key = (platform, name, f"{name}{spec}")
        if key not in meta.newest and not meta.prefetch_one(platform, f"{name}{spec}"):
            raise SystemExit(f"lock: {platform} needs {name}{spec}, and the index has no wheel of it")
        return meta.newest[key]

    needed = {p: walk(p, top, choose, meta) for p in PLATFORMS}
    missing = sorted(set(needed["linux-x64"]) - set(venv))
    if missing:
        raise SystemExit(f"lock: the venv lacks {', '.join(missing)}, which requirements.txt needs; run "
                         f"tools/setup.sh first")
    extra: dict[str, dict[str, str]] = {}  # name -> {platform: version}, for what the venv does not have
    for p, versions in needed.items():
        for name, v in versions.items():
            if name not in venv:
                extra.setdefault(name, {})[p] = v
    lines = [f"{d.metadata['Name']}=={d.version}" for d in sorted(venv.values(), key=lambda d: canon(d.metadata["Name"]))]
    for name in sorted(extra):
        by_version: dict[str, list[str]] = {}
        for p in PLATFORMS:
            if p in extra[name]:
                by_version.setdefault(extra[name][p], []).append(p)
        for v, platforms in by_version.items():
            lines.append(f"{meta.names.get(name, name)}=={v}; {marker_for(platforms)}")
    return HEADER + "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="compare with requirements.lock instead of writing it")
    ap.add_argument("--upgrade", action="store_true", help="pin the marker-only packages at the newest versions")
    args = ap.parse_args(argv)
    text = build(args.upgrade)
    if args.check:
        if LOCK.read_text() != text:
            import difflib
            sys.stdout.writelines(difflib.unified_diff(LOCK.read_text().splitlines(True), text.splitlines(True),
                                                       "requirements.lock", "tools/lock.py"))
            return 1
        print("requirements.lock is up to date")
        return 0
    LOCK.write_text(text)
    print(f"wrote {LOCK.relative_to(ROOT)}: {text.count(chr(10)) - HEADER.count(chr(10))} pins")
    return 0


if __name__ == "__main__":
    sys.exit(main())
