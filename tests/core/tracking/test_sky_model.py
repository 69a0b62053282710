"""The sky model of ground-camera frames (core.tracking.sky_model) and segmentation by the
difference from it: a canopy of white and red gores under a pale sky with a gradient is one
body, the payload another, whatever is brighter or darker than the sky."""
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.tracking import two_object_scoring as tos
from chutescope.core.tracking.sky_model import sky_contrast_gray, sky_difference


def _frame(seed=0):
    rng = np.random.default_rng(seed)
    H, W = 240, 320
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    sky = np.stack([235 - 0.1 * v, 205 - 0.05 * u, 175 + 0.05 * v], -1)      # BGR, a gradient
    img = sky.copy()
    inside = (u - 160) ** 2 + ((v - 90) / 0.7) ** 2 < 40 ** 2
    inside &= v < 100
    stripe = (np.floor((u - 120) / 10) % 2 == 0)
    img[inside & stripe] = [250, 250, 250]                                   # white gores (brighter than the sky)
    img[inside & ~stripe] = [50, 40, 200]                                    # red gores
    img[(np.abs(u - 160) < 8) & (np.abs(v - 170) < 8)] = [60, 60, 60]       # the payload
    return np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8), inside


def test_the_sky_is_levelled_and_every_gore_differs_from_it():
    img, canopy = _frame()
    d = sky_difference(img)
    assert np.median(d[~canopy]) < 3
    assert d[canopy].min() > 15                   # white and red alike
    g = sky_contrast_gray(img)
    assert np.median(g) >= 252 and g[canopy].max() < 240


def test_difference_segmentation_finds_a_striped_canopy_as_one_body():
    img, canopy = _frame(1)
    g = sky_contrast_gray(img)
    bodies, _ = tos.segment_bodies(g, segment_by="difference")
    c, p, status = tos.classify_system(bodies)
    assert status == tos.OK
    assert abs(c.area - canopy.sum()) < 0.1 * canopy.sum()
    assert np.hypot(*(p.centroid - [160, 170])) < 1.0
    # the paper's edges on the gray frame: white gores brighter than the sky are no body
    gray = img.mean(axis=2).astype(np.uint8)
    bodies, _ = tos.segment_bodies(gray)
    assert tos.classify_system(bodies)[2] != tos.OK or tos.classify_system(bodies)[0].area < 0.7 * canopy.sum()


def test_silhouette_centre_and_the_options_are_checked():
    img, canopy = _frame(2)
    g = sky_contrast_gray(img)
    v, u = np.nonzero(canopy)
    uv = tos.silhouette_centroid(g, (165, 85), 120, tos.ScoringConfig())
    assert np.hypot(uv[0] - u.mean(), uv[1] - v.mean()) < 1.0
    for bad in ({"canopy_centre": "middle"}, {"segment_by": "colour"}):
        with pytest.raises(InputError):
            tos.ScoringConfig.from_dict(bad)
