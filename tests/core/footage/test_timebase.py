"""Time base: resequencing finds every dropped frame; frame sets never pair distant frames."""
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.footage.timebase import DROPPED, OK, OUT_OF_SYNC, build_time_base, read_timestamps


def _stamps(n_slots, fps, dropped, jitter_s, offset_s, rng):
    slots = np.setdiff1d(np.arange(n_slots), dropped)
    return slots, offset_s + slots / fps + rng.normal(0, jitter_s, slots.size)


def test_resequencing_recovers_every_dropped_frame():
    rng = np.random.default_rng(1)
    fps, n = 1000.0, 6000
    truth = {}
    stamps = {}
    for name in ("cam1", "cam2", "cam3"):
        dropped = np.sort(rng.choice(np.arange(1, n - 1), size=2, replace=False))  # < 1 per 3000
        truth[name] = dropped
        _, stamps[name] = _stamps(n, fps, dropped, 5e-6, 0.0, rng)
    tb = build_time_base(list(stamps), [len(s) for s in stamps.values()], fps=fps, timestamps=stamps)
    for timing in tb.timings:
        np.testing.assert_array_equal(timing.dropped_slots, truth[timing.name])
    for c, name in enumerate(tb.camera_names):
        assert set(np.nonzero(tb.status[c] == DROPPED)[0]) == set(truth[name])
        assert np.all(tb.frame_index[c][truth[name]] == -1)  # marked missing, not a neighbour
    assert tb.n_sets == n


def test_frame_sets_never_pair_frames_more_than_half_a_period_apart():
    rng = np.random.default_rng(2)
    fps = 30.0
    period = 1 / fps
    stamps = {}
    for name in ("a", "b", "c", "d"):  # free-running cameras with arbitrary phases
        _, stamps[name] = _stamps(300, fps * (1 + rng.normal(0, 1e-4)), [], 1e-3, rng.uniform(0, 2 * period), rng)
    tb = build_time_base(list(stamps), [len(s) for s in stamps.values()], fps=fps, timestamps=stamps)
    spread = []
    for k in range(tb.n_sets):
        fs = tb.frame_set(k)
        times = [stamps[n][i] for n, i in fs.frames.items() if i is not None]
        if len(times) > 1:
            spread.append(max(times) - min(times))
        for name, i in fs.frames.items():
            if i is not None:
                assert abs(stamps[name][i] - fs.time_s) <= period / 2 + 1e-12
                assert fs.status[name] == OK
            else:
                assert fs.status[name] != OK
    assert max(spread) <= period / 2 + 1e-12
    assert (tb.status == OUT_OF_SYNC).any(), "with random phases some camera must fall out of a set"


def test_frame_locked_cameras_with_offsets_align():
    fps = 100.0
    n = 50
    # camera b started 3 frames late and its clock reads 0.25 s ahead; the offset corrects it
    stamps = {"a": np.arange(n) / fps, "b": (np.arange(n) + 3) / fps + 0.25}
    tb = build_time_base(["a", "b"], [n, n], fps=fps, timestamps=stamps, offsets_s={"b": -0.25})
    assert tb.n_sets == n + 3
    fs = tb.frame_set(10)
    assert fs.frames == {"a": 10, "b": 7}
    assert abs(fs.residual_s["b"]) < 1e-9
    assert tb.frame_set(n + 2).frames["a"] is None


def test_fps_estimated_from_timestamps_and_from_index():
    stamps = {"a": np.arange(20) / 250.0}
    tb = build_time_base(["a"], [20], timestamps=stamps)
    assert tb.fps == pytest.approx(250.0)
    tb2 = build_time_base(["a"], [20], source_fps={"a": 29.97})
    assert tb2.fps == pytest.approx(29.97) and tb2.n_sets == 20
    with pytest.raises(InputError, match="frame rate is unknown"):
        build_time_base(["a"], [20])


def test_too_low_fps_is_an_error_not_a_silent_merge():
    stamps = {"a": np.arange(20) / 1000.0}
    with pytest.raises(InputError, match="fall in one frame slot"):
        build_time_base(["a"], [20], fps=300.0, timestamps=stamps)


def test_timestamp_count_must_match_source():
    with pytest.raises(InputError, match="lists 20 frames but the source has 21"):
        build_time_base(["a"], [21], fps=10.0, timestamps={"a": np.arange(20) / 10.0})


@pytest.mark.parametrize("body,message", [
    ("frame,time_s\n0,0.0\n1,0.002\n2,0.001\n", "not increasing"),
    ("frame,time_s\n0,0.0\n2,0.001\n", "frame 2 where 1 was expected"),
    ("frame,time_s\n0,0.0\n1,abc\n", "line 3"),
    ("idx,t\n0,0.0\n", "header 'frame,time_s'"),
    ("frame,time_s\n0,0.0\n1,nan\n", "not a finite number"),
])
def test_bad_timestamp_files_name_the_file(tmp_path, body, message):
    path = tmp_path / "cam9_stamps.csv"
    path.write_text(body)
    with pytest.raises(InputError, match=message) as info:
        read_timestamps(path, "cam9")
    assert "cam9_stamps.csv" in str(info.value) and "cam9" in str(info.value)


def test_caliscope_combined_timestamp_file(tmp_path):
    path = tmp_path / "timestamps.csv"
    path.write_text("sync_index,cam_id,frame_time\n0,1,10.01\n0,0,10.0\n1,0,10.17\n1,1,10.18\n2,0,10.33\n")
    assert read_timestamps(path, "cam_0").tolist() == [10.0, 10.17, 10.33]
    assert read_timestamps(path, "cam_1").tolist() == [10.01, 10.18]
    with pytest.raises(InputError, match="must end in its id"):
        read_timestamps(path, "left")
    with pytest.raises(InputError, match="no rows with cam_id 7"):
        read_timestamps(path, "cam_7")
