"""Real footage ChuteScope did not record: Caliscope's four free-running webcams (shared/data).

Caliscope paired the cameras' frames itself (sync_index); our time base, from the same frame
times, must make the same frame sets, find no dropped frame in a recording without drops, and
open the videos at the calibration's size."""
import csv
from pathlib import Path

import pytest

from chutescope.core.footage.take import create_take

DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "caliscope_4cam"
NAMES = [f"cam_{i}" for i in range(4)]


@pytest.fixture(scope="module")
def caliscope_take(tmp_path_factory):
    if not DATA.is_dir():
        pytest.skip(f"shared data folder {DATA} is absent")
    stamps = DATA / "calibration" / "extrinsic" / "timestamps.csv"
    return create_take(tmp_path_factory.mktemp("caliscope") / "take", calibration=DATA / "camera_array.toml",
                       sources={n: DATA / "calibration" / "extrinsic" / f"{n}.mp4" for n in NAMES},
                       timestamps={n: stamps for n in NAMES}, fps=6.0)


def test_frame_sets_match_caliscopes_own_pairing(caliscope_take):
    tb = caliscope_take.time_base
    rows = list(csv.DictReader((DATA / "calibration" / "extrinsic" / "timestamps.csv").open()))
    sync = {n: [int(r["sync_index"]) for r in rows if r["cam_id"] == n[-1]] for n in NAMES}
    summary = tb.summary()
    assert tb.n_sets == 48 and summary["complete_sets"] == 48
    assert all(c["dropped_frames"] == 0 for c in summary["cameras"])
    assert summary["max_spread_s"] < 0.5 / tb.fps
    for k in range(tb.n_sets):
        frames = tb.frame_set(k).frames
        assert len({sync[n][i] for n, i in frames.items()}) == 1, f"set {k} mixes Caliscope sync indices"


def test_videos_open_at_the_calibrated_size(caliscope_take):
    for name in NAMES:
        src = caliscope_take.sources[name]
        assert src.kind == "video" and src.size == caliscope_take.rig[name].size == (1280, 720)
        assert src.read(47).shape == (720, 1280, 3)
