"""Non-rigid CPD (core/products/cpd.py) on the synthetic problems of core/bench/cpd_bench.py: a smooth known
deformation (drift + Gaussian bumps, 4-10 % of the set's RMS radius) of a 2D disk or a 3D
canopy-like cap, with Gaussian noise on the target.

Measured before fixing the bounds (2,000 points, noise 0.5 % of the RMS radius, seeds 0-5), the
displacement error over the noise floor sigma sqrt(D) (the error of knowing each point's noisy
partner): 0.18-0.24 in 2D, 0.12-0.14 in 3D; sqrt(sigma2) / sigma within 0.98-1.04. The smooth
kernel averages the noise over ~50 effective degrees of freedom instead of following each point,
hence well below 1. The bound ACCURACY_BOUND = 0.4 leaves ~1.7x margin; a fit that tracked the
noise would score ~1, and pycpd stopped by its default tolerance scores 1.5-5 (bench cpd)."""
import json

import numpy as np
import pytest

from chutescope.core.products import cpd
from chutescope.core.bench.cpd_bench import synthetic_problem
from chutescope.core.products.cpd import CPDResult, register_nonrigid
from chutescope.core.errors import InputError

NOISE = 0.005            # of the RMS radius
ACCURACY_BOUND = 0.4     # displacement error / noise floor


def _normalised(x, y):
    """The sets as core/products/cpd.py normalises them: each centred, one common scale."""
    xc, yc = x - x.mean(axis=0), y - y.mean(axis=0)
    s = np.sqrt((np.sum(xc ** 2) + np.sum(yc ** 2)) / (len(x) + len(y)))
    return xc / s, yc / s, s


def _check_objective_decreases(r: CPDResult):
    """EM (an ECM: W then sigma2, each exactly) never increases E, up to rounding."""
    steps = np.diff(r.objective)
    assert np.all(steps <= 1e-9 * np.abs(r.objective[1:]) + 1e-9), steps.max()


@pytest.mark.parametrize("dims", [2, 3])
def test_recovers_a_smooth_deformation_to_the_noise_floor(dims):
    p = synthetic_problem(2000, dims, NOISE, seed=0)
    r = register_nonrigid(p.target, p.source)
    assert isinstance(r, CPDResult)
    assert r.converged and r.reason.startswith("objective change"), r.reason
    assert r.moved.shape == r.displacement.shape == p.source.shape
    np.testing.assert_allclose(r.moved - p.source, r.displacement)
    err = p.displacement_error(r.displacement)
    true_rms = np.sqrt(np.mean(np.sum(p.true_displacement ** 2, axis=1)))
    assert err <= ACCURACY_BOUND * p.noise_floor, (err / p.noise_floor, r.iterations)
    assert err < 0.05 * true_rms
    # sigma2 is in input units and has settled on the noise variance
    assert 0.95 < np.sqrt(r.sigma2) / p.noise < 1.08
    assert len(r.objective) == r.iterations + 1 and r.iterations < 150
    assert 0 < r.kernel_rank < 200 and r.seconds > 0
    _check_objective_decreases(r)


@pytest.mark.parametrize("dims", [2, 3])
def test_identity_stops_on_the_sigma2_floor_with_no_displacement(dims):
    y = synthetic_problem(500, dims, 0.0, seed=1).source
    r = register_nonrigid(y[::-1].copy(), y)
    # noise-free: sigma2 collapses geometrically, E falls by D/2 log(ratio) per point each
    # iteration, so the floor (exact fit), not the objective test, ends it
    assert r.converged and "floor" in r.reason, r.reason
    assert r.iterations <= 60
    assert np.abs(r.displacement).max() < 1e-9 * np.abs(y).max()


def test_translation_and_scale_of_both_sets_scale_the_displacement():
    p = synthetic_problem(500, 3, NOISE, seed=2)
    base = register_nonrigid(p.target, p.source)
    shift, k = np.array([1200.0, -3400.0, 560.0]), 3.7
    moved = register_nonrigid(k * p.target + shift, k * p.source + shift)
    assert moved.iterations == base.iterations
    np.testing.assert_allclose(moved.displacement, k * base.displacement, rtol=0, atol=1e-8 * k * p.rms_radius)
    assert moved.sigma2 == pytest.approx(k * k * base.sigma2, rel=1e-7)
    # a translation of the target alone adds to every displacement
    t = np.array([0.3, 20.0, -7.0])
    shifted = register_nonrigid(p.target + t, p.source)
    np.testing.assert_allclose(shifted.displacement, base.displacement + t, rtol=0, atol=1e-8 * p.rms_radius)
    # normalize=False on sets normalised beforehand is the same computation
    xn, yn, s = _normalised(p.target, p.source)
    raw = register_nonrigid(xn, yn, normalize=False)
    np.testing.assert_allclose(raw.displacement * s, base.displacement - (p.target.mean(0) - p.source.mean(0)),
                               rtol=0, atol=1e-8 * p.rms_radius)


@pytest.mark.parametrize("dims, points, max_iter", [(2, 1000, 400), (3, 2000, 150)])
def test_uniform_outliers_in_the_target_with_w(dims, points, max_iter):
    p = synthetic_problem(points, dims, NOISE, seed=0, outliers=0.1)
    assert len(p.target) == round(1.1 * points)
    robust = register_nonrigid(p.target, p.source, w=0.1, max_iter=max_iter)
    assert robust.converged, robust.reason
    assert p.displacement_error(robust.displacement) <= ACCURACY_BOUND * p.noise_floor
    _check_objective_decreases(robust)
    # without the outlier term the same outliers spoil it (measured: 3-6x the floor)
    plain = register_nonrigid(p.target, p.source, w=0.0, max_iter=max_iter)
    assert p.displacement_error(plain.displacement) > 2 * p.noise_floor


def _objective(x, moved, sigma2, w, lam, coeffs, kernel):
    """E = -sum_n log((1-w)/M sum_m N(x_n; t_m, sigma2 I) + w/N) + lam/2 tr(W' G W), directly."""
    (n, d), m = x.shape, len(moved)
    d2 = np.sum((x[:, None, :] - moved[None, :, :]) ** 2, axis=2)
    gauss = np.exp(-d2 / (2 * sigma2)) / (2 * np.pi * sigma2) ** (d / 2)
    nll = -np.sum(np.log((1 - w) / m * gauss.sum(axis=1) + w / n))
    return nll + 0.5 * lam * np.trace(coeffs.T @ kernel @ coeffs)


@pytest.mark.parametrize("dims, w, outliers", [(2, 0.0, 0.0), (3, 0.1, 0.1)])
def test_iterates_match_pycpd_full_rank_transcription(dims, w, outliers):
    """pycpd implements the paper's M-step with the dense M x M kernel: after the same number of
    EM iterations from the same sigma2 our low-rank Woodbury iterates are the same, and so is
    the objective computed from its state (N != M with the outliers)."""
    pycpd = pytest.importorskip("pycpd")
    p = synthetic_problem(300, dims, 0.01, seed=3, outliers=outliers)
    xn, yn, s = _normalised(p.target, p.source)
    for iterations in (1, 12):
        ref = pycpd.DeformableRegistration(X=xn, Y=yn, alpha=2.0, beta=2.0, w=w, tolerance=0.0,
                                           max_iterations=iterations)
        ref_moved, (kernel, coeffs) = ref.register()
        r = register_nonrigid(p.target, p.source, w=w, max_iter=iterations, tol=0.0)
        assert r.iterations == iterations and not r.converged and "max_iter" in r.reason
        np.testing.assert_allclose((r.moved - p.target.mean(0)) / s, ref_moved, rtol=0, atol=1e-7)
        assert r.sigma2 / s ** 2 == pytest.approx(ref.sigma2, rel=1e-6)
        assert len(r.objective) == iterations + 1
        assert r.objective[-1] == pytest.approx(_objective(xn, ref_moved, ref.sigma2, w, 2.0, coeffs, kernel),
                                                rel=1e-7)


def test_chunked_posterior_and_far_target_points(monkeypatch):
    p = synthetic_problem(400, 3, NOISE, seed=4)
    # 20 target points 50 radii away, w = 0: their exponents underflow unless shifted
    far = p.target[:20] + 50 * p.rms_radius
    target = np.vstack([p.target, far])
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        whole = register_nonrigid(target, p.source, max_iter=30)
        monkeypatch.setattr(cpd, "CHUNK_ELEMENTS", 7 * len(p.source))   # blocks of 7 target rows
        chunked = register_nonrigid(target, p.source, max_iter=30)
    assert np.all(np.isfinite(whole.moved)) and np.all(np.isfinite(whole.objective))
    assert chunked.iterations == whole.iterations
    np.testing.assert_allclose(chunked.moved, whole.moved, rtol=0, atol=1e-9 * p.rms_radius)
    np.testing.assert_allclose(chunked.objective, whole.objective, rtol=1e-12)


def test_n_eig_keeps_that_many_eigenpairs():
    p = synthetic_problem(300, 2, NOISE, seed=5)
    auto = register_nonrigid(p.target, p.source)
    few = register_nonrigid(p.target, p.source, n_eig=5)
    assert few.kernel_rank == 5 and auto.kernel_rank > 5
    _check_objective_decreases(few)
    # all the source points: the kernel's numerical rank, the full-rank M-step
    full = register_nonrigid(p.target, p.source, n_eig=300)
    assert auto.kernel_rank < full.kernel_rank <= 300
    np.testing.assert_allclose(full.displacement, auto.displacement, rtol=0, atol=1e-4 * p.noise)


GOOD = np.random.default_rng(0).normal(size=(20, 2))


@pytest.mark.parametrize("target, source, kwargs, words", [
    (np.zeros((0, 2)), GOOD, {}, "target has 0 point(s)"),
    (GOOD, GOOD[:2], {}, "source has 2 point(s); at least 3"),
    (np.where(np.arange(40).reshape(20, 2) == 5, np.nan, GOOD), GOOD, {}, "target has 1 point(s) with NaN or inf"),
    (GOOD, np.where(np.arange(40).reshape(20, 2) < 4, np.inf, GOOD), {}, "source has 2 point(s) with NaN or inf"),
    (GOOD, np.c_[GOOD, GOOD[:, 0]], {}, "target points have 2 coordinates but source points 3"),
    (np.c_[GOOD, GOOD], np.c_[GOOD, GOOD], {}, "an (n, 2) or (n, 3) array"),
    (GOOD[:, 0], GOOD, {}, "target points have shape (20,)"),
    ([["a", "b"]] * 5, GOOD, {}, "target points are not numbers"),
    (np.ones((5, 3)), np.ones((5, 3)), {}, "all target and source points coincide"),
    (GOOD, GOOD, {"beta": 0.0}, "beta must be a positive finite number"),
    (GOOD, GOOD, {"beta": float("nan")}, "beta must be a positive"),
    (GOOD, GOOD, {"lam": -1}, "lam must be a positive"),
    (GOOD, GOOD, {"w": 1.0}, "outlier weight w must be in [0, 1)"),
    (GOOD, GOOD, {"w": -0.1}, "outlier weight w"),
    (GOOD, GOOD, {"n_eig": 0}, "n_eig must be a whole number from 1 to the 20 source points"),
    (GOOD, GOOD, {"n_eig": 21}, "n_eig"),
    (GOOD, GOOD, {"max_iter": 0}, "max_iter must be a whole number >= 1"),
    (GOOD, GOOD, {"tol": -1e-6}, "tol must be"),
    (GOOD, GOOD, {"sigma2": 0.0}, "sigma2 must be a positive"),
])
def test_bad_input_raises_input_error(target, source, kwargs, words):
    with pytest.raises(InputError) as info:
        register_nonrigid(target, source, **kwargs)
    assert words in str(info.value)


def test_bench_prints_both_pipelines_and_writes_json(tmp_path, capsys):
    pytest.importorskip("pycpd")
    from chutescope.core.bench.cpd_bench import main_bench

    path = tmp_path / "cpd.json"
    assert main_bench(["--points", "200", "--dims", "2,3", "--noise", "0.01", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "err/floor" in out and "time ours / pycpd" in out
    report = json.loads(path.read_text())
    assert [(r["pipeline"], r["dims"]) for r in report["runs"]] == [("ours", 2), ("pycpd", 2),
                                                                     ("ours", 3), ("pycpd", 3)]
    for r in report["runs"]:
        assert r["seconds"] > 0 and r["iterations"] >= 1 and r["noise_floor_m"] > 0
        assert r["displacement_error_m"] == pytest.approx(r["error_over_noise_floor"] * r["noise_floor_m"])
    assert len(report["ratios"]) == 2 and all(q["seconds"] > 0 for q in report["ratios"])
    with pytest.raises(SystemExit):
        main_bench(["--dims", "4"])
