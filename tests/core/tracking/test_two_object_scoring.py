"""Two-object scoring of a ground camera (paper 000, Sec. III-IV) on synthetic 640x480
frames with known truth: a bright sky gradient, a dark elliptical canopy (90 x 28 px) and a
dark box payload (16 x 14 px) 130 px below it on thin risers, so that the system spans about
a third of the frame height. Edges are anti-aliased exactly (the box's pixel coverage
analytically, the ellipse and risers supersampled), so the truth centres are known to well
under 0.01 px.

Figures the tests hold (measured by the accuracy test, 16 random sub-pixel placements, the
window started 3 px off as the tracker's previous centre would be, one re-centred pass):
canopy error RMS 0.04 px (max 0.08), payload RMS 0.11 px (max 0.14: the risers joining the
payload's top pull its centre up ~0.1 px), both held under 0.3 px at worst; the paper's plain
inverted window is off by 1.6 px RMS on the canopy (sky gradient and risers).
"""
import math
import time

import cv2
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.tracking.two_object_scoring import SegmentedBody, ScoringConfig, classify_system, darkest_spot, filter_outliers, score_camera, segment_bodies

H, W = 480, 640
SKY_TOP, SKY_BOTTOM = 215.0, 175.0
CANOPY_AXES = (45.0, 14.0)          # semi-axes, px
PAYLOAD_SIZE = (16.0, 14.0)         # w, h, px
DISTANCE = 130.0                    # canopy centre to payload centre, px


# ------------------------------------------------------------------ synthetic frames

def _ellipse_cover(centre, axes, angle_deg=0.0, ss=8):
    (cx, cy), (a, b) = centre, axes
    r = max(a, b) + 1
    x0, x1 = max(int(np.floor(cx - r)), 0), min(int(np.ceil(cx + r)) + 1, W)
    y0, y1 = max(int(np.floor(cy - r)), 0), min(int(np.ceil(cy + r)) + 1, H)
    yy, xx = np.mgrid[y0 * ss:y1 * ss, x0 * ss:x1 * ss]
    x, y = (xx + 0.5) / ss - 0.5 - cx, (yy + 0.5) / ss - 0.5 - cy
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    inside = ((x * c + y * s) / a) ** 2 + ((-x * s + y * c) / b) ** 2 <= 1
    cover = np.zeros((H, W))
    # an exact box average (the factor is an integer)
    cover[y0:y1, x0:x1] = cv2.resize(inside.astype(np.float32), (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return cover


def _box_cover(centre, size):
    (cx, cy), (w, h) = centre, size
    u, v = np.arange(W), np.arange(H)
    cu = np.clip(np.minimum(u + 0.5, cx + w / 2) - np.maximum(u - 0.5, cx - w / 2), 0, 1)
    cv_ = np.clip(np.minimum(v + 0.5, cy + h / 2) - np.maximum(v - 0.5, cy - h / 2), 0, 1)
    return cv_[:, None] * cu[None, :]


def _lines_cover(segments, width_px, ss=4):
    pts = np.array([p for seg in segments for p in seg])
    x0, y0 = np.maximum(np.floor(pts.min(0)).astype(int) - 2, 0)
    x1, y1 = np.minimum(np.ceil(pts.max(0)).astype(int) + 3, [W, H])
    canvas = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), np.uint8)

    def at(x, y):      # fixed point, 4 fractional bits, in the supersampled canvas
        return int(round(((x - x0 + 0.5) * ss - 0.5) * 16)), int(round(((y - y0 + 0.5) * ss - 0.5) * 16))

    for a, b in segments:
        cv2.line(canvas, at(*a), at(*b), 255, max(int(round(width_px * ss)), 1), cv2.LINE_8, shift=4)
    cover = np.zeros((H, W))
    cover[y0:y1, x0:x1] = cv2.resize(canvas.astype(np.float32) / 255, (x1 - x0, y1 - y0),
                                     interpolation=cv2.INTER_AREA)
    return cover


def render(canopy=(320.0, 170.0), payload=None, *, canopy_axes=CANOPY_AXES, payload_size=PAYLOAD_SIZE,
           risers=True, riser_level=120.0, riser_width=0.75, extra=(), noise=1.5, seed=0, show=True):
    """8-bit frame: sky gradient, risers, canopy (level 60), payload (level 45), `extra`
    bodies (("ellipse", (u, v, a, b), level) or ("box", (u, v, w, h), level)), noise.
    payload=None puts it DISTANCE below the canopy; show=False: sky only."""
    canopy = np.asarray(canopy, float)
    payload = canopy + [0.0, DISTANCE] if payload is None else np.asarray(payload, float)
    img = np.broadcast_to(SKY_TOP + (SKY_BOTTOM - SKY_TOP) * np.arange(H)[:, None] / (H - 1), (H, W)).copy()

    def over(cover, level):
        nonlocal img
        img = img * (1 - cover) + level * cover

    if show:
        if risers:
            a, (pw, ph) = canopy_axes[0], payload_size
            segments = [((canopy[0] + f * a, canopy[1]), (payload[0] + 0.3 * f * pw, payload[1] - ph / 2))
                        for f in (-0.8, -0.3, 0.3, 0.8)]
            over(_lines_cover(segments, riser_width), riser_level)
        over(_ellipse_cover(canopy, canopy_axes), 60.0)
        if payload_size is not None:
            over(_box_cover(payload, payload_size), 45.0)
        for kind, (u, v, a, b), level in extra:
            over(_ellipse_cover((u, v), (a, b)) if kind == "ellipse" else _box_cover((u, v), (a, b)), level)
    img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _body(u, v, area):
    return SegmentedBody(np.array([u, v], float), float(area), (int(u) - 5, int(v) - 5, 10, 10),
                np.zeros((0, 1, 2), np.int32))


# ------------------------------------------------------------------ configuration

def test_config_from_dict_checks_its_keys():
    cfg = ScoringConfig.from_dict({"size_ratio": [0.1, 0.3], "require_below": False})
    assert cfg.size_ratio == (0.1, 0.3) and cfg.require_below is False
    with pytest.raises(InputError, match="unknown two-object scoring options: sise_ratio"):
        ScoringConfig.from_dict({"sise_ratio": [0.1, 0.3]})
    with pytest.raises(InputError, match="size_ratio"):
        ScoringConfig.from_dict({"size_ratio": [0.3, 0.1]})
    assert ScoringConfig.from_dict(None) == ScoringConfig()


# ------------------------------------------------------------------ segmentation

@pytest.mark.parametrize("riser_level, riser_width", [(120.0, 0.75), (90.0, 1.0)])
def test_segmentation_finds_canopy_and_payload_and_not_the_risers(riser_level, riser_width):
    canopy = np.array([321.3, 168.6])
    payload = canopy + [4.2, DISTANCE]
    img = render(canopy, payload, riser_level=riser_level, riser_width=riser_width, seed=3)
    bodies, sensitivity = segment_bodies(img)
    assert len(bodies) == 2 and 0.0 < sensitivity < 1.0
    big, small = bodies
    assert np.linalg.norm(big.centroid - canopy) < 0.5
    assert np.linalg.norm(small.centroid - payload) < 0.5
    # the filled bodies: the true areas plus about half the edge ring, none of the risers
    assert 1.0 < big.area / (math.pi * CANOPY_AXES[0] * CANOPY_AXES[1]) < 1.12
    assert 1.0 < small.area / (PAYLOAD_SIZE[0] * PAYLOAD_SIZE[1]) < 1.2
    x, y, w, h = big.bbox
    assert y + h <= canopy[1] + CANOPY_AXES[1] + 2          # no riser hangs below the canopy
    x, y, w, h = small.bbox
    assert y >= payload[1] - PAYLOAD_SIZE[1] / 2 - 2        # ... nor above the payload


def test_sky_framed_by_risers_is_not_filled_into_a_body():
    """At a sensitivity where the risers are edges (a single Canny threshold of 60) the
    risers, canopy and payload enclose a triangle of sky; it stays open and the canopy
    body keeps its own size."""
    img = render(seed=4, riser_level=100.0)
    bodies, _ = segment_bodies(img, canny_high_max=60.0, canny_high_min=59.0, sensitivity_steps=2)
    canopy_area = math.pi * CANOPY_AXES[0] * CANOPY_AXES[1]
    assert len(bodies) == 2
    assert bodies[0].area < 1.15 * canopy_area


def test_segmentation_of_empty_sky_finds_nothing():
    bodies, sensitivity = segment_bodies(render(show=False, seed=5))
    assert bodies == [] and (math.isnan(sensitivity) or sensitivity > 0.5)


# ------------------------------------------------------------------ classification

def test_classification_payload_below_and_size_ratio():
    canopy, payload, status = classify_system(segment_bodies(render(seed=6))[0])
    assert status == "ok"
    assert np.linalg.norm(canopy.centroid - [320, 170]) < 0.5 and np.linalg.norm(payload.centroid - [320, 300]) < 0.5
    # a payload as large as half the canopy, and one a thirtieth of it
    c = _body(320, 170, 2000)
    assert classify_system([c, _body(320, 300, 1000)])[2] == "size ratio"
    assert classify_system([c, _body(320, 300, 66)])[2] == "size ratio"
    assert classify_system([c, _body(320, 300, 101)])[2] == "ok"      # 1/20 and 1/4 are inside
    assert classify_system([c, _body(320, 300, 500)])[2] == "ok"
    assert classify_system([c])[2] == "one body"
    assert classify_system([])[2] == "no bodies"


@pytest.mark.parametrize("payload", [(320.0, 60.0), (470.0, 165.0)], ids=["above", "beside"])
def test_vertical_test_and_its_relaxation(payload):
    canopy = (320.0, 200.0)
    bodies, _ = segment_bodies(render(canopy, payload, risers=False, seed=7))
    assert len(bodies) == 2
    assert classify_system(bodies)[2] == "payload not below"
    c, p, status = classify_system(bodies, require_below=False)
    assert status == "ok"
    assert np.linalg.norm(c.centroid - canopy) < 0.5 and np.linalg.norm(p.centroid - payload) < 0.5


def test_three_or_more_bodies_pair_chosen_or_ambiguous_never_guessed():
    canopy, payload = np.array([250.0, 150.0]), np.array([250.0, 280.0])
    # a third, small body far to the side: the close pair is the system
    stray = ("box", (560.0, 420.0, 14.0, 12.0), 45.0)
    bodies, _ = segment_bodies(render(canopy, payload, extra=[stray], seed=8))
    assert len(bodies) == 3
    c, p, status = classify_system(bodies)
    assert status == "ok"
    assert np.linalg.norm(c.centroid - canopy) < 0.5 and np.linalg.norm(p.centroid - payload) < 0.5

    # a second, equal system beside it: two pairs fit equally well
    second = [("ellipse", (470.0, 150.0, 45.0, 14.0), 60.0), ("box", (470.0, 280.0, 16.0, 14.0), 45.0)]
    bodies, _ = segment_bodies(render(canopy, payload, extra=second, seed=9))
    assert len(bodies) == 4
    c, p, status = classify_system(bodies)
    assert (c, p) == (None, None) and status.startswith("ambiguous: 4 bodies")
    # ... unless the previous positions tell them apart
    c, p, status = classify_system(bodies, prior=(canopy + [3, -2], payload + [5, 1]))
    assert status == "ok" and np.linalg.norm(c.centroid - canopy) < 0.5 and np.linalg.norm(p.centroid - payload) < 0.5

    # three bodies of which no two fit
    status = classify_system([_body(100, 100, 2000), _body(300, 300, 1900), _body(500, 350, 1800)])[2]
    assert status == "ambiguous: 3 bodies, no pair fits"


# ------------------------------------------------------------------ darkest spot

def test_darkest_spot_maps_the_resampled_window_back_exactly():
    """A smooth dark blob on a flat sky, no noise, with the paper's plain inversion (so that
    only the window placement, resampling and peak fit are tested): windows smaller than
    the 40-pixel grid (bilinear up), equal and larger (area down), at sub-pixel centres."""
    rng = np.random.default_rng(10)
    errors = []
    for side in (24, 40, 57, 150):
        for _ in range(6):
            centre = np.array([320.0, 240.0]) + rng.uniform(-1, 1, 2)
            v, u = np.mgrid[0:H, 0:W]
            sigma = side / 10
            blob = 200.0 - 150.0 * np.exp(-((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / (2 * sigma ** 2))
            img = np.round(blob).astype(np.uint8)
            uv = centre + rng.uniform(-2, 2, 2)
            for _ in range(3):
                uv, q = darkest_spot(img, uv, side, level_fraction=0.0)
            errors.append(np.linalg.norm(uv - centre))
    assert max(errors) < 0.02


def _placements(n, seed):
    rng = np.random.default_rng(seed)
    for k in range(n):
        canopy = np.array([320.0, 170.0]) + rng.uniform(-20, 20, 2)
        payload = canopy + [rng.uniform(-30, 30), DISTANCE]
        start = canopy + rng.uniform(-3, 3, 2), payload + rng.uniform(-3, 3, 2)
        yield render(canopy, payload, seed=100 + k), canopy, payload, start


def _spot_errors(placements, **options):
    ec, ep = [], []
    for img, canopy, payload, (c0, p0) in placements:
        d = np.linalg.norm(canopy - payload)
        for truth, guess, frac, out in ((canopy, c0, 1.5, ec), (payload, p0, 0.5, ep)):
            uv, _ = darkest_spot(img, guess, frac * d, **options)
            uv, _ = darkest_spot(img, uv, frac * d, **options)       # the tracker's re-centred pass
            out.append(np.linalg.norm(uv - truth))
    return np.array(ec), np.array(ep)


def test_darkest_spot_subpixel_centre_error():
    placements = list(_placements(16, seed=11))
    ec, ep = _spot_errors(placements)
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))
    print(f"\ndarkest spot, 640x480, system 1/3 of the height: canopy RMS {rms(ec):.3f} max {ec.max():.3f} px, "
          f"payload RMS {rms(ep):.3f} max {ep.max():.3f} px")
    assert rms(ec) < 0.1 and ec.max() < 0.3
    assert rms(ep) < 0.2 and ep.max() < 0.3
    # the paper's plain inverted window: the sky gradient and risers pull the canopy's peak
    ec_plain, _ = _spot_errors(placements[:4], level_fraction=0.0)
    print(f"plain inversion: canopy RMS {rms(ec_plain):.3f} px")
    assert ec_plain.min() > 0.5 > 3 * ec.max()


def test_darkest_spot_window_partly_or_wholly_off_the_frame():
    payload = np.array([10.3, 240.6])          # fully visible, its window half outside
    img = render((300.0, 110.0), payload, risers=False, seed=12)
    uv, q = darkest_spot(img, payload + [1.5, -1.0], 65)
    uv, q = darkest_spot(img, uv, 65)
    assert 0.3 < q.padded < 0.6
    assert np.linalg.norm(uv - payload) < 0.3
    uv, q = darkest_spot(img, (-200.0, 240.0), 65)
    assert np.all(np.isnan(uv)) and q.padded == 1.0


# ------------------------------------------------------------------ whole camera

N_FRAMES = 41
GONE = (6, 7)             # sky only: the system lost (backward from the middle)
MISSING = (27, 28)        # no frame at all
JUMP_AT = 29              # the gimbal jerks: the system moves 70 px between two frames
NO_PAYLOAD = (12, 13)     # the payload out of view
SECOND_SYSTEM = range(0, 6)


def _truth(k):
    t = k / 10.0
    canopy = np.array([300 + 50 * math.sin(2 * math.pi * t / 8), 170 + 20 * math.sin(2 * math.pi * t / 5)])
    if k >= JUMP_AT:
        canopy += [70.0, 0.0]
    swing = math.radians(20 * math.sin(2 * math.pi * t / 3))
    return canopy, canopy + DISTANCE * np.array([math.sin(swing), math.cos(swing)])


@pytest.fixture(scope="module")
def sequence():
    frames = {}
    for k in range(N_FRAMES):
        if k in MISSING:
            frames[k] = None
            continue
        canopy, payload = _truth(k)
        extra = ()
        if k in SECOND_SYSTEM:       # a second parachute system, as during deployment
            extra = [("ellipse", (canopy[0] + 230, canopy[1] + 10, 40.0, 13.0), 60.0),
                     ("box", (canopy[0] + 230, canopy[1] + 135, 15.0, 13.0), 45.0)]
        hidden = k in NO_PAYLOAD
        frames[k] = render(canopy, payload, extra=extra, seed=200 + k, show=k not in GONE, risers=not hidden,
                           payload_size=None if hidden else PAYLOAD_SIZE)
    return frames


def test_score_camera_tracks_both_ways_and_recovers(sequence):
    reads = []

    def read(k):
        reads.append(k)
        return sequence[k]

    t0 = time.perf_counter()
    track = score_camera(read, range(N_FRAMES))
    elapsed = time.perf_counter() - t0
    print(f"\nscore_camera: {1000 * elapsed / N_FRAMES:.1f} ms per 640x480 frame "
          f"({int((track.n_bodies >= 0).sum())} segmentations)")
    assert track.start_frame == N_FRAMES // 2
    assert sorted(set(reads)) == list(range(N_FRAMES))
    cs, ps = track.canopy_status, track.payload_status
    for k in MISSING:
        assert cs[k] == ps[k] == "no frame"
    assert cs[JUMP_AT] == ps[JUMP_AT] == "redetected"
    for k in GONE:
        assert cs[k] == ps[k] == "no bodies"
    assert cs[GONE[0] - 1] == ps[GONE[0] - 1] == "redetected"      # recovered going backward,
    assert track.n_bodies[GONE[0] - 1] == 4                        # the second system beside it
    # the payload out of view: the canopy tracked on, the payload searched for and found again
    hi, lo = max(NO_PAYLOAD), min(NO_PAYLOAD)
    assert [cs[k] for k in NO_PAYLOAD] == ["ok", "ok"]
    assert [ps[k] for k in NO_PAYLOAD] == ["one body", "one body"]
    assert ps[lo - 1] == "redetected" and ps[hi + 1] == "ok"

    measured = 0
    for k in range(N_FRAMES):
        canopy, payload = _truth(k)
        for uv, status, truth in ((track.canopy_uv[k], cs[k], canopy), (track.payload_uv[k], ps[k], payload)):
            if status in ("ok", "redetected"):
                assert np.linalg.norm(uv - truth) < 0.3, (k, status, uv, truth)
                measured += 1
            else:
                assert np.all(np.isnan(uv)), (k, status)          # nothing invented
    assert measured == 2 * N_FRAMES - 2 * len(MISSING) - 2 * len(GONE) - len(NO_PAYLOAD)


def test_score_camera_starts_where_the_system_classifies(sequence):
    """Asked to start among the frames with two systems (ambiguous), the scoring starts at
    the nearest frame where one system classifies and still covers the whole video."""
    track = score_camera(lambda k: sequence[k], range(N_FRAMES), middle=2)
    assert track.start_frame == 8
    assert track.canopy_status[2] == "ok" and np.linalg.norm(track.canopy_uv[2] - _truth(2)[0]) < 0.3
    assert track.payload_status[N_FRAMES - 1] == "ok"
    with pytest.raises(InputError, match="start frame 99"):
        score_camera(lambda k: sequence[k], range(N_FRAMES), middle=99)


def test_score_camera_never_finding_the_system_invents_nothing():
    track = score_camera(lambda k: render(show=False, seed=k) if k % 2 else None, range(4))
    assert track.start_frame is None
    assert track.canopy_status == ["no frame", "no bodies", "no frame", "no bodies"]
    assert np.all(np.isnan(track.canopy_uv)) and np.all(np.isnan(track.payload_uv))


# ------------------------------------------------------------------ outlier filter

def _swinging_histories(seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0, 20, 1 / 30)
    # the camera's pointing wanders the whole system across the frame; the payload swings
    canopy = np.column_stack([320 + 40 * np.sin(2 * np.pi * 0.1 * t) + 10 * np.sin(2 * np.pi * 0.3 * t),
                              200 + 25 * np.sin(2 * np.pi * 0.13 * t + 1)])
    swing = np.radians(20) * np.sin(2 * np.pi * t / 4)
    payload = canopy + DISTANCE * np.column_stack([np.sin(swing), np.cos(swing)])
    return t, canopy + rng.normal(0, 0.1, canopy.shape), payload + rng.normal(0, 0.1, payload.shape)


def test_filter_outliers_catches_spikes_not_the_swing():
    t, canopy, payload = _swinging_histories()
    assert not filter_outliers(t, canopy, partner_uv=payload).any()
    assert not filter_outliers(t, payload, partner_uv=canopy).any()

    rng = np.random.default_rng(1)
    spikes_p = rng.choice(np.arange(5, len(t) - 5), 8, replace=False)
    spikes_c = rng.choice(np.setdiff1d(np.arange(5, len(t) - 5), spikes_p), 5, replace=False)
    for series, where in ((payload, spikes_p), (canopy, spikes_c)):
        direction = rng.normal(size=(len(where), 2))
        series[where] += rng.uniform(4, 15, (len(where), 1)) * direction / np.linalg.norm(direction, axis=1)[:, None]
    payload[[50, 51]] = np.nan                 # missing samples take no part
    out_p = filter_outliers(t, payload, partner_uv=canopy)
    out_c = filter_outliers(t, canopy, partner_uv=payload)
    assert set(np.flatnonzero(out_p)) == set(spikes_p)
    assert set(np.flatnonzero(out_c)) == set(spikes_c)
