"""A take's report.html in Debian's headless Chromium: its first screen as an image, and what the
browser says of the page (console messages, script errors, each image as the browser decoded it).

    .venv/bin/python tools/report_screenshot.py TAKE [OUT]

TAKE is a take folder (its analysis/report.html is written first when it is missing) or a report.html;
OUT defaults to docs/screenshots/report_first_screen.jpg (1280x800, JPEG; a .png OUT is written as PNG).
tests/core/report/test_report.py uses chromium_command(), screenshot() and probe().
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRST_SCREEN = (1280, 800)
DEFAULT_OUT = ROOT / "docs" / "screenshots" / "report_first_screen.jpg"
MAX_BYTES = 300_000
# a line Chromium logs for the page's console (console.*, uncaught exceptions, CSP and load
# failures): "[pid:tid:date:INFO:CONSOLE:12] "message", source: file:///... (12)"
CONSOLE = re.compile(r":CONSOLE[:(]\d*\)?\]\s*(.*)")
_PROBE_ID = "chutescope-probe"
_PROBE = """<script>
window.__errors = [];
addEventListener("error", e => window.__errors.push(String(e.message || (e.target && e.target.src) || e)), true);
addEventListener("load", () => {
  const out = document.createElement("pre");
  out.id = "%s";
  out.textContent = JSON.stringify({errors: window.__errors, images: [...document.images].map(i => ({
    src: i.getAttribute("src"), url: i.currentSrc || i.src, complete: i.complete,
    width: i.naturalWidth, height: i.naturalHeight}))});
  document.body.append(out);
});
</script>""" % _PROBE_ID


def chromium() -> str | None:
    return shutil.which("chromium")


def chromium_command(profile: Path, *args: str) -> list[str]:
    """Headless Chromium as root in a container: no sandbox, no GPU, a throwaway profile, and the
    page's console written to stderr."""
    exe = chromium()
    if exe is None:
        raise RuntimeError("chromium is not installed (tools/setup.sh installs Debian's)")
    return [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--hide-scrollbars",
            "--force-device-scale-factor=1", f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0",
            *args]


def console_lines(stderr: str) -> list[str]:
    """What the page wrote to its console (Chromium's own dbus/GPU chatter is left out)."""
    return [m.group(1) for m in map(CONSOLE.search, stderr.splitlines()) if m]


def screenshot(page: Path, out: Path, size: tuple[int, int] = FIRST_SCREEN, timeout: float = 120) \
        -> subprocess.CompletedProcess:
    """Chromium's PNG screenshot of the top `size` (width, height) of `page`."""
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        return subprocess.run(chromium_command(Path(profile), f"--screenshot={out}",
                                               f"--window-size={size[0]},{size[1]}", page.resolve().as_uri()),
                              capture_output=True, text=True, timeout=timeout)


@dataclass
class Probe:
    dom: str                      # the page's DOM after its load event, as --dump-dom gives it
    images: list[dict]            # per <img>: src, url (resolved), complete, width, height (natural)
    errors: list[str]             # script errors and failed loads the page's error event saw
    console: list[str] = field(default_factory=list)
    stderr: str = ""


def probe(page: Path, timeout: float = 120) -> Probe:
    """Open a copy of `page` that resolves its links against the page's own folder (a <base>) and,
    after the load event, lists every image as the browser decoded it; the copy lives in a temporary
    folder, so nothing is written beside the page."""
    page = page.resolve()
    html = page.read_text(encoding="utf-8")
    head = f'<base href="{page.parent.as_uri()}/">' + _PROBE  # first in <head>: it sees every error
    html, n = re.subn(r"<head[^>]*>", lambda m: m.group(0) + head, html, count=1, flags=re.I)
    if not n:
        raise RuntimeError(f"{page} has no <head>")
    with tempfile.TemporaryDirectory(prefix="chromium-") as tmp:
        copy = Path(tmp) / "probe.html"
        copy.write_text(html, encoding="utf-8")
        res = subprocess.run(chromium_command(Path(tmp) / "profile", "--dump-dom", copy.as_uri()),
                             capture_output=True, text=True, timeout=timeout)
    m = re.search(rf'<pre id="{_PROBE_ID}">(.*?)</pre>', res.stdout, re.S)
    if not m:
        raise RuntimeError(f"chromium gave no probe result (rc {res.returncode}): {res.stderr[-2000:]}")
    import html as _html

    found = json.loads(_html.unescape(m.group(1)))
    return Probe(res.stdout, found["images"], found["errors"], console_lines(res.stderr), res.stderr)


def first_screen(page: Path, out: Path, size: tuple[int, int] = FIRST_SCREEN) -> Path:
    """Write the first screen of `page` to `out` (JPEG unless out ends in .png)."""
    from PIL import Image

    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(tmp) / "shot.png"
        res = screenshot(page, png, size)
        if not png.is_file():
            raise RuntimeError(f"chromium wrote no screenshot (rc {res.returncode}): {res.stderr[-2000:]}")
        if console_lines(res.stderr):
            raise RuntimeError(f"the page logged to its console: {console_lines(res.stderr)}")
        with Image.open(png) as im:
            im = im.convert("RGB")
            if out.suffix.lower() == ".png":
                im.save(out, optimize=True)
            else:
                im.save(out, quality=85, optimize=True, progressive=True)
    return out


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    target = Path(argv[0])
    out = Path(argv[1]) if len(argv) > 1 else DEFAULT_OUT
    if target.is_dir():
        from chutescope.core.footage.take_paths import TakePaths

        page = TakePaths.of(target).report
        if not page.is_file():
            from chutescope.core.report.take_report import write_report

            page = write_report(target)
    else:
        page = target
    first_screen(page, out)
    size = out.stat().st_size
    print(f"wrote {out} ({size / 1000:.0f} KB) from {page}")
    if size > MAX_BYTES:
        print(f"warning: {out} is over {MAX_BYTES // 1000} KB", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
