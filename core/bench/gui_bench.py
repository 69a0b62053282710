"""The UI's responsiveness in a real Blender window: runs tests/gui/driver.py in Debian's
Blender under Xvfb on the demo take and prints the longest gaps between timer ticks while
jobs run, ChuteScope's own time per tick, and what one redraw costs with no job.

    bin/chutescope bench gui [--frames 40] [--screen 1600x1000] [--keep DIR]

The GUI tests (tests/gui/test_gui.py) run the same driver through run_gui_driver()."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sysconfig
import tempfile
from pathlib import Path

from ..errors import ChuteScopeError

ROOT = Path(__file__).resolve().parents[2]
DRIVER = ROOT / "tests" / "gui" / "driver.py"


def gui_tools() -> tuple[str | None, str | None]:
    """(blender, xvfb-run) executables, or None where missing."""
    return os.environ.get("CHUTESCOPE_GUI_BLENDER") or shutil.which("blender"), shutil.which("xvfb-run")


def run_gui_driver(work: Path, *, screen=(1600, 1000), frames: int = 40, timeout_s: float = 420) -> tuple[dict, Path]:
    """Make the demo take in `work`, run the driver in a real window, return (result, out dir)."""
    from ..synth.uplook import make_uplook_take

    blender, xvfb_run = gui_tools()
    if not (blender and xvfb_run):
        raise ChuteScopeError("the GUI run needs Blender and xvfb-run", fix="run tools/setup.sh (it installs "
                              "Debian's blender, xvfb and xauth)")
    if not DRIVER.is_file():
        raise ChuteScopeError("the GUI driver is missing", path=DRIVER, fix="run this from a ChuteScope checkout")
    work = Path(work)
    make_uplook_take(work / "take", width=480, height=300, n_frames=frames, seed=0)
    addons = work / "scripts" / "addons"
    addons.mkdir(parents=True, exist_ok=True)
    link = addons / "chutescope"
    if not link.exists():
        link.symlink_to(ROOT, target_is_directory=True)
    out = work / "out"
    out.mkdir(exist_ok=True)
    env = dict(os.environ, CHUTESCOPE_GUI_TAKE=str(work / "take" / "take.toml"), CHUTESCOPE_GUI_OUT=str(out),
               CHUTESCOPE_GUI_SITE=sysconfig.get_paths()["purelib"], BLENDER_USER_SCRIPTS=str(work / "scripts"),
               BLENDER_USER_CONFIG=str(work / "config"), LIBGL_ALWAYS_SOFTWARE="1")
    cmd = [xvfb_run, "-a", "-s", f"-screen 0 {screen[0]}x{screen[1]}x24", blender, "--factory-startup",
           "--enable-event-simulate", "--python", str(DRIVER)]
    # its own session: on a timeout the whole group (xvfb-run, Xvfb, Blender) goes, not the shell alone
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
    (out / "blender.log").write_text(stdout + stderr)
    result_file = out / "result.json"
    if not result_file.is_file():
        raise ChuteScopeError(f"Blender wrote no result (exit code {proc.returncode}): {stderr[-2000:]}",
                              path=out / "blender.log")
    return json.loads(result_file.read_text()), out


def table(result: dict) -> str:
    rows = [("Reconstruct, cancelled with Esc", result["cancel"]),
            ("Reconstruct, resumed to the end", result["reconstruct"])]
    lines = [f"{'':36s} {'longest gap ms':>15s} {'ticks':>6s} {'own time/tick ms':>17s}"]
    for label, r in rows:
        lines.append(f"{label:36s} {r['probe_max_gap_ms']:15.0f} {r['probe_ticks']:6d} {r['operator_max_handler_ms']:17.0f}")
    for label, key in (("no job, idle", "idle"), ("no job, sidebar redrawn each tick", "sidebar"),
                       ("no job, viewport redrawn each tick", "viewport")):
        r = result["redraw_cost"][key]
        lines.append(f"{label:36s} {r['max_gap_ms']:15.0f} {r['ticks']:6d} {'—':>17s}")
    c = result["cancel"]
    seen = "?" if c.get("esc_seen_s") is None else f"{c['esc_seen_s']:.2f}"
    lines.append(f"Esc seen by the operator after {seen} s; the job ended {c['esc_to_end_s']:.2f} s after Esc with "
                 f"{c['frames_kept']} frames kept ({c.get('frames_at_esc_seen') or '?'} when Esc was seen)")
    return "\n".join(lines)


def main_bench(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="chutescope bench gui", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frame sets of the demo take (default 40)")
    ap.add_argument("--screen", default="1600x1000", help="Xvfb screen, WxH (default 1600x1000)")
    ap.add_argument("--keep", help="copy the screenshots, result.json and Blender's log here")
    args = ap.parse_args(argv)
    screen = tuple(int(v) for v in args.screen.lower().split("x"))
    with tempfile.TemporaryDirectory(prefix="chutescope-gui-") as tmp:
        result, out = run_gui_driver(Path(tmp), screen=screen, frames=args.frames)
        if args.keep:
            shutil.copytree(out, args.keep, dirs_exist_ok=True)
    if result.get("error"):
        raise ChuteScopeError(f"the GUI run failed: {result['error']}")
    print(f"Blender {result['blender']}, window {screen[0]}x{screen[1]}, demo take {args.frames} frame sets")
    print(table(result))
    return 0
