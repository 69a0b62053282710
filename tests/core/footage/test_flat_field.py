"""Flat-field gain correction (paper 001, Sec. IV.A) on the synthetic uplook take: the per-pixel
gain pattern is removed to the 0.2 % target with enough cards, the map's noise is what the
statistics predict (1/sqrt(N)), the dark offset is handled, the maps are stored and applied,
and bad cards are refused with the camera and file named."""
import tomllib

import cv2
import numpy as np
import pytest

from chutescope.core.footage import flat_field as ff
from chutescope.core.errors import InputError
from chutescope.core.synth import uplook
from chutescope.core.footage.take import load_take

CI = dict(width=160, height=100, n_frames=2, seed=0, drops_per_camera=0)
CARDS = 192           # 160 for the per-pixel (white - gray) estimate, 32 held out


@pytest.fixture(scope="module")
def many(tmp_path_factory):
    root = tmp_path_factory.mktemp("ff") / "many"
    uplook.make_uplook_take(root, **CI, flat_cards=CARDS)
    return root


@pytest.fixture()
def four(tmp_path):
    """The take with the default 4 cards of each kind."""
    root = tmp_path / "four"
    uplook.make_uplook_take(root, **CI)
    return root


def cards(root, name, kind):
    take = load_take(root)
    files = take.camera(name).flat_field[kind]
    return [cv2.imread(str(f), cv2.IMREAD_UNCHANGED) for f in files], files


def truth(root, name):
    return np.load(root / "truth" / "gain" / f"{name}.npy")


@pytest.fixture(scope="module")
def stacks(many):
    out = {}
    for name in ("cam1", "cam2", "cam3"):
        g, _ = cards(many, name, "gray")
        w, _ = cards(many, name, "white")
        out[name] = (np.array(g), np.array(w))
    return out


def test_more_cards_keep_the_first_four(many, four):
    assert len(load_take(many).camera("cam1").flat_field["gray"]) == CARDS
    for kind in ("gray", "white"):
        for j in range(4):
            rel = f"flat/cam2/{kind}_{j:03d}.png"
            assert (many / rel).read_bytes() == (four / rel).read_bytes()
    assert tomllib.loads((many / "truth" / "truth.toml").read_text())["parameters"]["flat_cards"] == CARDS


def test_pooled_estimate_reaches_the_target_with_twenty_cards(stacks, many):
    """offset="auto" picks the uniform-offset model (the synthetic sensor has black level 0):
    0.72 %/sqrt(N) -> about 15 cards of each kind for 0.2 %."""
    for name, (g, w) in stacks.items():
        gm = ff.estimate_gain(g[:20], w[:20], 4095, camera=name)
        assert gm.model == "uniform" and gm.map.dtype == np.float32 and gm.map.shape == (100, 160)
        assert gm.map.mean() == pytest.approx(1.0, abs=1e-6)
        c = ff.compare_with_truth(gm, truth(many, name))
        assert 0.015 < c["injected_fixed_pattern"] < 0.03                   # PRNU 2 % x columns 1 %
        assert c["residual_fixed_pattern"] < 0.002, (name, c)
        assert c["residual_fixed_pattern"] < 0.1 * c["injected_fixed_pattern"]
        # the prediction from the cards alone matches what the truth says
        assert gm.report["expected_residual_fixed_pattern"] == pytest.approx(c["residual_fixed_pattern"], rel=0.15)
        assert gm.report["injected_fixed_pattern"] == pytest.approx(c["injected_fixed_pattern"], rel=0.05)
        assert 10 <= gm.report["cards_for_target"] <= 20
        # vignetting (the smooth part) is corrected only as well as the cards are uniform
        assert c["injected_smooth"] > 0.03 and c["residual_smooth"] < 0.4 * c["injected_smooth"]
        sel = gm.report["model_selection"]["uniform"]
        assert abs(gm.report["offset_dn"]) < max(4 * sel["offset_sigma_dn"], 2) and sel["offset_sigma_dn"] < 10


def test_white_minus_gray_needs_many_more_cards(stacks, many):
    """offset="per_pixel" (white - gray, any dark offset cancels): 2.2 %/sqrt(N), so 16 cards
    leave ~0.6 % and ~140 are needed; with 160 the target is met."""
    res = {}
    for name, (g, w) in stacks.items():
        for n in (16, 64, 160):
            gm = ff.estimate_gain(g[:n], w[:n], 4095, offset="per_pixel", camera=name)
            assert gm.model == "per_pixel" and gm.report["offset_dn"] is None
            res[name, n] = ff.compare_with_truth(gm, truth(many, name))["residual_fixed_pattern"]
            assert gm.report["noise_rms"] == pytest.approx(res[name, n], rel=0.1)
        assert res[name, 16] > 0.004
        assert res[name, 16] / res[name, 64] == pytest.approx(2.0, rel=0.1)          # 1/sqrt(N)
        assert res[name, 160] < 0.002, (name, res[name, 160])
        assert 110 <= gm.report["cards_for_target"] <= 170


def test_four_cards_do_not_reach_the_target(four):
    """The default take (4 cards of each kind) removes most of the pattern but not to 0.2 %;
    the report says so and how many cards would."""
    maps = ff.compute_flat_fields(load_take(four))
    for name, gm in maps.items():
        t = gm.report["truth"]
        assert 0.003 < t["residual_fixed_pattern"] < 0.005 and not t["meets_target"]
        assert t["residual_fixed_pattern"] < 0.25 * t["injected_fixed_pattern"]
        assert gm.n_gray == gm.n_white == 4 and gm.n_frames == 8
        assert gm.report["cards_for_target"] > 4


def test_photon_transfer_and_flicker_are_measured(stacks):
    g, w = stacks["cam1"]
    gm = ff.estimate_gain(g[:64], w[:64], 4095)
    pt = gm.report["photon_transfer"]
    assert pt["dn_per_electron"] == pytest.approx(uplook.CONVERSION_DN_PER_E, rel=0.05)
    assert 0 < gm.report["card_flicker"]["white"] < 0.004              # +-0.3 % uniform flicker
    assert gm.report["gray_mean_dn"] == pytest.approx(uplook.GRAY_CARD * uplook.EXPOSURE_DN, rel=0.1)


def test_dark_offsets_uniform_and_per_pixel(stacks, many):
    g, w = (a.astype(float) for a in stacks["cam1"])
    t = truth(many, "cam1")
    # a black level of 100 DN: measured, and the map is as good as without it
    gm = ff.estimate_gain(g[:32] + 100, w[:32] + 100, 4095)
    assert gm.model == "uniform" and gm.report["offset_dn"] == pytest.approx(100, abs=4)
    base = ff.compare_with_truth(ff.estimate_gain(g[:32], w[:32], 4095), t)["residual_fixed_pattern"]
    assert ff.compare_with_truth(gm, t)["residual_fixed_pattern"] == pytest.approx(base, rel=0.05)
    # per-pixel offsets (DSNU, 10 DN rms): measured; with 64 cards white - gray is the better map
    dsnu = np.random.default_rng(1).normal(0, 10, t.shape)
    gm = ff.estimate_gain(g[:64] + dsnu, w[:64] + dsnu, 4095)
    sel = gm.report["model_selection"]
    assert sel["uniform"]["per_pixel_offset_rms_dn"] == pytest.approx(10, rel=0.15)
    assert gm.model == "per_pixel"
    res = {m: ff.compare_with_truth(ff.estimate_gain(g[:64] + dsnu, w[:64] + dsnu, 4095, offset=m),
                                    t)["residual_fixed_pattern"] for m in ("per_pixel", "uniform")}
    assert res["per_pixel"] < res["uniform"]
    for m in res:
        assert sel[m]["predicted_residual"] == pytest.approx(res[m], rel=0.15)


def test_held_out_cards_measure_the_residual_without_truth(stacks, many):
    g, w = stacks["cam2"]
    held = w[CARDS - 32:]
    for n, model in ((16, "per_pixel"), (160, "per_pixel")):
        gm = ff.estimate_gain(g[:n], w[:n], 4095, offset=model)
        truth_res = ff.compare_with_truth(gm, truth(many, "cam2"))["residual_fixed_pattern"]
        h = ff.residual_nonuniformity(held, gm)
        assert h["n_frames"] == 32 and h["raw_fixed_pattern"] > h["residual_fixed_pattern"]
        assert h["residual_fixed_pattern"] == pytest.approx(truth_res, abs=0.0006), (n, h, truth_res)
    # uncorrected, the held-out cards show the injected pattern
    h = ff.residual_nonuniformity(held, np.ones_like(gm.map))
    assert h["residual_fixed_pattern"] > 0.015


def test_compute_store_load_and_correct(many):
    take = load_take(many)
    with pytest.raises(InputError, match="run flat-field estimation"):
        ff.corrected_frame(take, "cam1", 0)
    maps = ff.compute_flat_fields(take, cameras=["cam1", "cam3"])
    assert sorted(maps) == ["cam1", "cam3"]
    folder = take.analysis_dir / "flat_field"
    assert sorted(p.name for p in folder.iterdir()) == ["cam1.npz", "cam3.npz"]   # no temp file left
    with pytest.raises(InputError, match="run flat-field estimation"):
        ff.corrected_frame(take, "cam2", 0)
    gm = maps["cam1"]
    assert gm.report["truth"]["meets_target"] and gm.report["truth"]["residual_fixed_pattern"] < 0.001
    back = ff.load_gain(folder / "cam1.npz")
    assert np.array_equal(back.map, gm.map) and np.array_equal(back.noise, gm.noise)
    assert back.report == gm.report and (back.n_gray, back.n_white, back.model) == (CARDS, CARDS, gm.model)
    frame = take.sources["cam1"].read(1)
    out = ff.corrected_frame(take, "cam1", 1)
    assert out.dtype == np.float32 and np.array_equal(out, frame.astype(np.float32) / gm.map)
    # the corrected frame is the scene x the (nearly) flat residual: the sky's fixed pattern is gone
    t = truth(many, "cam1")
    hp = lambda a: a - cv2.GaussianBlur(a, (0, 0), 2)  # noqa: E731
    sky = slice(0, 25), slice(0, 40)
    raw_r = np.corrcoef(hp(frame.astype(float))[sky].ravel(), hp(t.astype(float))[sky].ravel())[0, 1]
    cor_r = np.corrcoef(hp(out.astype(float))[sky].ravel(), hp(t.astype(float))[sky].ravel())[0, 1]
    assert raw_r > 0.5 and abs(cor_r) < 0.2, (raw_r, cor_r)


def test_apply_gain(stacks):
    g = np.full((100, 160), 2.0, np.float32)
    out = ff.apply_gain(np.full((100, 160), 1000, np.uint16), g)
    assert out.dtype == np.float32 and np.all(out == 500)
    colour = ff.apply_gain(np.full((100, 160, 3), 900, np.uint16), g)
    assert colour.shape == (100, 160, 3) and np.all(colour == 450)
    with pytest.raises(InputError, match="160x100"):
        ff.apply_gain(np.zeros((50, 80), np.uint16), g)


def test_refuses_bad_cards(stacks):
    g, w = stacks["cam1"]
    with pytest.raises(InputError, match="at least 2"):
        ff.estimate_gain(g[:1], w[:4], 4095, camera="cam1")
    with pytest.raises(InputError, match="'cam1'.*80x50 but the camera's frames are 160x100"):
        ff.estimate_gain([g[0], g[1][::2, ::2]], w[:2], 4095, camera="cam1", shape=(100, 160),
                         gray_files=["a.png", "b.png"])
    sat = w[1].copy()
    sat[:10] = 4095
    with pytest.raises(InputError, match="file w1.png, camera 'cam1': white card is saturated"):
        ff.estimate_gain(g[:2], [w[0], sat], 4095, camera="cam1", white_files=["w0.png", "w1.png"])
    with pytest.raises(InputError, match="not brighter than the gray"):
        ff.estimate_gain(w[:2], g[:2], 4095, camera="cam1")
    with pytest.raises(InputError, match="offset model"):
        ff.estimate_gain(g[:2], w[:2], 4095, offset="dark")
    # a map written by something else, or broken
    with pytest.raises(InputError, match="does not exist"):
        ff.load_gain("/nonexistent/cam1.npz")


def test_compute_flat_fields_names_the_camera_and_file(four):
    take = load_take(four)
    bad = take.camera("cam2").flat_field["white"][2]
    img = cv2.imread(str(bad), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(bad), cv2.resize(img, (80, 50)))
    with pytest.raises(InputError) as err:
        ff.compute_flat_fields(take)
    msg = str(err.value)
    assert "camera 'cam2'" in msg and str(bad) in msg and "80x50" in msg
    assert not (take.analysis_dir / "flat_field" / "cam2.npz").exists()
    # a broken stored map is refused, not half-read
    ff.compute_flat_fields(take, cameras=["cam1"])
    path = take.analysis_dir / "flat_field" / "cam1.npz"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(InputError, match="cannot be read"):
        ff.corrected_frame(take, "cam1", 0)
    # a camera without cards
    t2 = load_take(four)
    t2.camera("cam3").flat_field = {}
    with pytest.raises(InputError, match="camera 'cam3': no flat-field cards"):
        ff.compute_flat_fields(t2, cameras=["cam3"])
