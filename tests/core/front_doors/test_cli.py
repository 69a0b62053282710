"""The command line: --help everywhere, take init on foreign files, clear errors, exit codes."""
import subprocess
import sys
from pathlib import Path

import pytest

from ..footage.test_take import ANIPOSE_TOML, _png_folder

ROOT = Path(__file__).resolve().parents[3]
SUBCOMMANDS = [[], ["calibrate"], ["flatfield"], ["take"], ["take", "init"], ["take", "info"], ["rig"], ["rig", "convert"], ["rig", "info"],
               ["synth"], ["synth", "uplook"], ["blend"], ["demo"]]


def run_cli(*args, cwd=None):
    code = ("import runpy, sys; sys.path.insert(0, %r); import conftest; sys.argv = ['chutescope'] + %r; "
            "runpy.run_module('chutescope.cli', run_name='__main__')" % (str(ROOT / "tests"), list(map(str, args))))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.mark.parametrize("words", SUBCOMMANDS, ids=lambda w: " ".join(w) or "top")
def test_every_subcommand_has_help(words):
    res = run_cli(*words, "--help")
    assert res.returncode == 0, res.stderr
    assert "usage: chutescope" in res.stdout


def test_take_init_and_info(tmp_path):
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "calibration.toml").write_text(ANIPOSE_TOML)
    _png_folder(rec / "left", 6)
    _png_folder(rec / "right", 6)
    res = run_cli("take", "init", tmp_path / "take", "--calibration", rec / "calibration.toml",
                  "--source", f"left={rec / 'left'}", "--source", f"right={rec / 'right'}", "--fps", "30")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "take" / "take.toml").is_file()
    assert "6 frame sets at 30 fps" in res.stdout
    res = run_cli("take", "info", tmp_path / "take", "--json")
    assert res.returncode == 0 and '"n_sets": 6' in res.stdout


def test_errors_are_one_clear_line_and_exit_2(tmp_path):
    res = run_cli("take", "init", tmp_path / "t", "--calibration", tmp_path / "missing.toml",
                  "--source", "a=/nowhere")
    assert res.returncode == 2
    assert "missing.toml" in res.stderr and "Traceback" not in res.stderr
    res = run_cli("take", "init", tmp_path / "t", "--calibration", "x.toml", "--source", "nonsense")
    assert res.returncode == 2 and "NAME=VALUE" in res.stderr
    assert not (tmp_path / "t").exists()
