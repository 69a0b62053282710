"""End to end on rendered footage: the synthetic take's board footage, detected and fitted,
gives back the true cameras (not the drifted calibration the take was written with)."""
import numpy as np
import pytest

from chutescope.cli.main import main
from chutescope.core.geometry.rig_io import load_rig
from chutescope.core.synth.uplook import make_uplook_take


def _angle(A, B):
    return float(np.degrees(np.arccos(np.clip((np.trace(A @ B.T) - 1) / 2, -1, 1))))


@pytest.mark.slow
def test_calibrate_take_footage_recovers_the_true_rig(tmp_path, capsys):
    take = make_uplook_take(tmp_path / "take", n_frames=6, calibration_placements=100).parent
    assert main(["calibrate", str(tmp_path / "cal"), "--take", str(take)]) == 0
    est = load_rig(tmp_path / "cal" / "calibration.toml")
    truth = load_rig(take / "truth" / "cameras_true.toml")
    written = load_rig(take / "calibration.toml")
    out = capsys.readouterr().out
    print(out)
    for e, t, w in zip(est, truth, written):
        f_err = max(abs(e.fx / t.fx - 1), abs(e.fy / t.fy - 1))
        pp_err = max(abs(e.cx - t.cx), abs(e.cy - t.cy))
        pos_err = np.linalg.norm(e.center - t.center)
        print(f"{e.name}: focal {100 * f_err:.4f} %, pp {pp_err:.3f} px, position {1000 * pos_err:.3f} mm, "
              f"angle {_angle(e.R, t.R):.4f} deg (written calibration: {_angle(w.R, t.R):.3f} deg)")
        assert f_err < 0.0005 and pp_err < 0.3 and pos_err < 0.001 and _angle(e.R, t.R) < 0.01
