"""Non-rigid Coherent Point Drift (Myronenko & Song, "Point Set Registration: Coherent Point
Drift", IEEE TPAMI 32(12), 2010), in numpy/scipy. The canopy velocity deforms the cloud of frame
k (the source Y, M points) onto that of frame k+1 (the target X, N points); the displacement of
each source point is its motion between the frames.

    register_nonrigid(target, source, *, beta=2.0, lam=2.0, w=0.0, n_eig=None, max_iter=150,
                      tol=1e-6, sigma2=None, normalize=True) -> CPDResult

Model (paper Sec. 3 and 5, algorithm of Fig. 4). The target points are drawn from a mixture of M
isotropic Gaussians of variance sigma2 centred on the moved source points T = Y + G W, plus a
uniform component of weight w; G is the M x M Gaussian kernel G_ij = exp(-|y_i - y_j|^2 / (2 beta^2))
and W the M x D coefficients. EM minimises the objective

    E(W, sigma2) = -sum_n log( (1-w)/M sum_m N(x_n; t_m, sigma2 I) + w/N ) + lam/2 tr(W' G W),

the negative log-likelihood plus the motion-coherence regulariser. Each iteration:
  E-step: posterior P(m|x_n) = exp(-|x_n - t_m|^2 / (2 sigma2)) / (sum_k exp(...) + c),
          c = (2 pi sigma2)^(D/2) w/(1-w) M/N;  P1 = P 1, Pt1 = P' 1, N_P = 1' P1;
  M-step: (G + lam sigma2 d(P1)^-1) W = d(P1)^-1 P X - Y,  T = Y + G W,
          sigma2 = (tr(X' d(Pt1) X) - 2 tr((P X)' T) + tr(T' d(P1) T)) / (N_P D).

What differs from a direct transcription of the paper:
 * Normalisation (normalize=True): both sets are centred on their own centroid and divided by ONE
   common scale s, the RMS distance of all N + M points to their set's centroid, so each set has
   an RMS radius near 1 and a change of size (canopy breathing) stays a displacement, regularised
   like any other motion (the paper's reference code scales each set by its own radius, which
   takes uniform expansion out of the deformation and gives beta different lengths in the two
   sets). beta and lam are in these normalised units; the result is mapped back:
   moved = s T + mean(X), sigma2 times s^2.
 * Low-rank kernel (paper Sec. 6): G ~ F F' with F the greedy pivoted Cholesky factor of G (a
   Nystroem approximation whose landmarks are the points worst represented so far), grown until
   trace(G - F F') <= KERNEL_TRACE_TOL. G - F F' is positive semi-definite, so that trace bounds
   its spectral norm: F F' = Q L Q' (Q, L from the SVD of F) holds the largest eigenpairs of G to
   within 1e-8. An eigen-direction of eigenvalue mu enters the M-step with the gain
   mu P1 / (mu P1 + lam sigma2); dropping those below 1e-8 changed the displacement by < 1e-4 of
   the noise floor against the kernel's full numerical rank (2,000 points, beta 2: rank 46 in 2D,
   63 in 3D; a trace bound of 1e-6 changed it by 2e-3, 1e-4 by 0.1). The factor costs O(M r^2)
   time and O(M r) memory, no M x M matrix: 14-90 ms at 2,000 points where scipy's eigsh on the
   dense G (3.2 GB at 20k points) took 1-1.5 s for the same rank. On small or sparse sets it
   reaches the numerical rank, i.e. the full G to rounding: the paper's full-rank M-step. With
   the factor, the Woodbury identity makes the M-step an r x r solve:
   G W = F (lam sigma2 I + F' d(P1) F)^-1 F' (P X - d(P1) Y), and tr(W' G W) is the squared norm
   of that r x D solution; a step costs O(M r^2) besides the N x M posterior.
 * The posterior is built in blocks of target rows (CHUNK_ELEMENTS entries at a time, so memory
   stays bounded: 160 MiB peak at 20k x 20k points) with the exponent shifted by its row maximum,
   so a target point far from every moved source point (partial overlap, w = 0) neither
   underflows to 0/0 nor is lost.
 * Stopping: E per target point changes by less than tol relative to max(|E_k|, |E_k-1|, 1 nat)
   (the ftol test of L-BFGS-B). A test on the change of sigma2 alone (pycpd: 1e-3, absolute)
   says little once sigma2 is small: on the bench problems it stops while sigma2 still falls by
   6-77 % per iteration. A sigma2 below SIGMA2_FLOOR (normalised units) means an exact fit
   (noise-free data): E then falls by D/2 log(sigma2 ratio) per point for ever while T no longer
   moves, so that stops it too.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve

from ..errors import InputError

MIN_POINTS = 3
CHUNK_ELEMENTS = 1 << 22          # posterior entries per block: 4.2 M float64 = 32 MiB (2000 x 2000 in one)
KERNEL_TRACE_TOL = 1e-8           # trace(G - F F'), bound on the discarded kernel's spectral norm
KERNEL_PIVOT_FLOOR = 1e-13        # residual kernel diagonal at rounding level (G_ii = 1): numerical rank
SIGMA2_FLOOR = 1e-10              # normalised units: sigma = 1e-5 of the RMS radius
EXP_CLIP = -700.0                 # smallest exponent given to exp (exp(-708) is the last normal double)


@dataclass
class CPDResult:
    moved: np.ndarray          # (M, D) source points after the deformation, in the input units/frame
    displacement: np.ndarray   # (M, D) moved - source
    sigma2: float              # final GMM variance in input units squared
    iterations: int            # M-steps done
    converged: bool            # stopped by the objective test or the sigma2 floor, not max_iter
    reason: str                # why it stopped, with the figures
    objective: np.ndarray      # E at the start and after each M-step (iterations + 1 values, one fewer
                               # when the sigma2 floor stopped it), normalised units
    seconds: float
    kernel_rank: int = 0       # columns of the low-rank kernel factor (eigenpairs of G kept)


# ---- arguments -----------------------------------------------------------------------------
def _points(name: str, a) -> np.ndarray:
    try:
        p = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} points are not numbers ({exc})") from None
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise InputError(f"{name} points have shape {p.shape}; an (n, 2) or (n, 3) array is needed",
                         fix="give one row per point, with 2 or 3 coordinates")
    if len(p) < MIN_POINTS:
        raise InputError(f"{name} has {len(p)} point(s); at least {MIN_POINTS} are needed")
    bad = np.count_nonzero(~np.isfinite(p).all(axis=1))
    if bad:
        raise InputError(f"{name} has {bad} point(s) with NaN or infinite coordinates",
                         fix="drop those points before registering")
    return p


def _positive(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(v) or v <= 0:
        raise InputError(f"{name} must be a positive finite number, got {v!r}")
    return float(v)


def _check_arguments(beta, lam, w, n_eig, max_iter, tol, sigma2, m: int) -> None:
    _positive("beta", beta)
    _positive("lam", lam)
    if isinstance(w, bool) or not isinstance(w, (int, float, np.integer, np.floating)) or not 0 <= w < 1:
        raise InputError(f"the outlier weight w must be in [0, 1), got {w!r}")
    if n_eig is not None and (isinstance(n_eig, bool) or not isinstance(n_eig, (int, np.integer))
                              or not 1 <= n_eig <= m):
        raise InputError(f"n_eig must be a whole number from 1 to the {m} source points, or None, got {n_eig!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise InputError(f"max_iter must be a whole number >= 1, got {max_iter!r}")
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.integer, np.floating)) \
            or not math.isfinite(tol) or tol < 0:
        raise InputError(f"tol must be a finite number >= 0, got {tol!r}")
    if sigma2 is not None:
        _positive("sigma2", sigma2)


# ---- kernel --------------------------------------------------------------------------------
def kernel_factor(y: np.ndarray, beta: float, min_rank: int = 0) -> np.ndarray:
    """F (M x r) with G ~ F F', G_ij = exp(-|y_i - y_j|^2 / (2 beta^2)): greedy pivoted Cholesky
    (each new column is the kernel column of the point worst represented so far), grown until
    trace(G - F F') <= KERNEL_TRACE_TOL and r >= min_rank, or to the kernel's numerical rank."""
    m = len(y)
    factor = np.empty((m, min(m, 64)), order="F")   # columns contiguous; grown by doubling
    residual = np.ones(m)                  # diag(G - F F'); G_ii = 1
    rank = 0
    while rank < m:
        pivot = int(np.argmax(residual))
        if residual[pivot] <= KERNEL_PIVOT_FLOOR or (rank >= min_rank and residual.sum() <= KERNEL_TRACE_TOL):
            break
        column = np.exp(-np.sum((y - y[pivot]) ** 2, axis=1) / (2.0 * beta * beta))
        column -= factor[:, :rank] @ factor[pivot, :rank]
        column /= math.sqrt(residual[pivot])
        if rank == factor.shape[1]:
            factor = np.asfortranarray(np.hstack([factor, np.empty((m, min(m - rank, rank)))]))
        factor[:, rank] = column
        np.subtract(residual, column * column, out=residual)
        np.maximum(residual, 0.0, out=residual)   # rounding can push it below 0
        rank += 1
    return factor[:, :rank]


def _top_eigen_factor(factor: np.ndarray, n_eig: int) -> np.ndarray:
    """Q_k L_k^(1/2) for the n_eig largest eigenpairs of F F' (thin SVD of F)."""
    u, s, _ = np.linalg.svd(factor, full_matrices=False)
    return u[:, :n_eig] * s[:n_eig]


# ---- EM ------------------------------------------------------------------------------------
def _posterior_sums(x: np.ndarray, t: np.ndarray, sigma2: float, log_c: float):
    """E-step: P1 (M), Pt1 (N), P X (M x D) and sum_n log(sum_m exp(-|x_n - t_m|^2 / 2 sigma2) + c),
    block by block over the target rows."""
    n, d = x.shape
    m = len(t)
    rows = max(1, CHUNK_ELEMENTS // m)
    # exponent - |x_n|^2 / (2 sigma2) = x_n . t_m / sigma2 - |t_m|^2 / (2 sigma2): one product
    t_aug = np.hstack([t / sigma2, (-0.5 / sigma2) * np.einsum("ij,ij->i", t, t)[:, None]])
    half_xx = (0.5 / sigma2) * np.einsum("ij,ij->i", x, x)
    x_aug = np.hstack([x, np.ones((n, 1))])   # P' [X 1] gives P X and P1 in one product
    px_p1 = np.zeros((m, d + 1))
    pt1 = np.empty(n)
    sum_log_den = 0.0
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        block = x_aug[start:stop] @ t_aug.T
        row_max = block.max(axis=1)
        block -= row_max[:, None]
        # exp is ~15x slower where it underflows to subnormals (numpy's SIMD path falls back);
        # exp(-700) = 1e-304 is still 0 next to the row's 1
        np.maximum(block, EXP_CLIP, out=block)
        np.exp(block, out=block)                                     # in (0, 1], 1 at the nearest t_m
        scaled_den = block.sum(axis=1)                               # >= 1
        nearest = np.maximum(half_xx[start:stop] - row_max, 0.0)     # min_m |x_n - t_m|^2 / (2 sigma2)
        log_den = np.logaddexp(np.log(scaled_den) - nearest, log_c)
        scale = np.exp(-nearest - log_den)                           # e^-nearest / (den + c) <= 1
        # P(m | x_n) = block[n, m] scale[n]: scaling the N x (D+1) rows costs less than the block
        pt1[start:stop] = scaled_den * scale
        px_p1 += block.T @ (x_aug[start:stop] * scale[:, None])
        sum_log_den += float(log_den.sum())
    return px_p1[:, d], pt1, px_p1[:, :d], sum_log_den


def _spread(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The centroids and the mean squared distance of all points to their own set's centroid."""
    x_mean, y_mean = x.mean(axis=0), y.mean(axis=0)
    spread = float(np.sum((x - x_mean) ** 2) + np.sum((y - y_mean) ** 2)) / (len(x) + len(y))
    if not spread > 0:
        raise InputError("all target and source points coincide; there is nothing to register")
    return x_mean, y_mean, spread


def register_nonrigid(target, source, *, beta=2.0, lam=2.0, w=0.0, n_eig=None, max_iter=150,
                      tol=1e-6, sigma2=None, normalize=True) -> CPDResult:
    """Deform source Y (M x D) onto target X (N x D), D = 2 or 3, by non-rigid CPD.

    beta: kernel width, lam: regularisation weight, both in normalised units (module docstring)
    when normalize is true, else in input units. w: weight of the uniform outlier component,
    0 <= w < 1. n_eig: eigenpairs of G kept (None: as many as the trace bound needs).
    tol: relative change of the objective that stops EM. sigma2: initial variance in input units
    squared (None: sum_mn |x_n - y_m|^2 / (D M N), the paper's). Raises InputError on bad input."""
    t0 = time.perf_counter()
    x = _points("target", target)
    y = _points("source", source)
    if x.shape[1] != y.shape[1]:
        raise InputError(f"target points have {x.shape[1]} coordinates but source points {y.shape[1]}",
                         fix="give both sets in the same 2D or 3D frame")
    _check_arguments(beta, lam, w, n_eig, max_iter, tol, sigma2, len(y))
    x_mean, y_mean, spread = _spread(x, y)
    if normalize:
        scale = math.sqrt(spread)
    else:
        x_mean, y_mean, scale = np.zeros(x.shape[1]), np.zeros(x.shape[1]), 1.0
    sigma2_floor = SIGMA2_FLOOR * spread / (scale * scale)   # SIGMA2_FLOOR in normalised units
    x_n = (x - x_mean) / scale
    y_n = (y - y_mean) / scale
    n, d = x_n.shape
    m = len(y_n)

    factor = kernel_factor(y_n, float(beta), n_eig or 0)
    if n_eig is not None and n_eig < factor.shape[1]:
        factor = _top_eigen_factor(factor, n_eig)
    rank = factor.shape[1]

    if sigma2 is None:  # sum_mn |x_n - y_m|^2 / (D M N), without the N x M distances
        s2 = (m * np.sum(x_n * x_n) + n * np.sum(y_n * y_n)
              - 2.0 * float(x_n.sum(axis=0) @ y_n.sum(axis=0))) / (d * m * n)
    else:
        s2 = float(sigma2) / (scale * scale)
    w = float(w)
    lam = float(lam)
    log_mix = -math.log((1.0 - w) / m)          # -log of the Gaussians' mixing weight (1-w)/M
    moved = y_n.copy()
    regulariser = 0.0                           # tr(W' G W)
    objective: list[float] = []
    iterations = 0
    change = math.inf
    converged = False
    while True:
        log_c = (0.5 * d * math.log(2 * math.pi * s2) + math.log(w / (1 - w)) + math.log(m / n)
                 if w > 0 else -math.inf)
        p1, pt1, px, sum_log_den = _posterior_sums(x_n, moved, s2, log_c)
        objective.append(-sum_log_den + n * (0.5 * d * math.log(2 * math.pi * s2) + log_mix)
                         + 0.5 * lam * regulariser)
        if iterations > 0:
            e_new, e_old = objective[-1] / n, objective[-2] / n
            change = abs(e_old - e_new) / max(abs(e_old), abs(e_new), 1.0)
            if change < tol:
                converged = True
                reason = f"objective change {change:.2g} < tol {tol:g} after {iterations} iterations"
                break
        if iterations == max_iter:
            reason = f"max_iter {max_iter} reached (objective change {change:.2g}, tol {tol:g})"
            break
        n_p = float(p1.sum())
        # M-step through the Woodbury identity: G W = F (lam s2 I + F' d(P1) F)^-1 F' (P X - d(P1) Y)
        rhs = px - p1[:, None] * y_n
        inner = factor.T @ (p1[:, None] * factor)
        inner[np.diag_indices_from(inner)] += lam * s2
        coeffs = solve(inner, factor.T @ rhs, assume_a="pos")     # r x D, F' W
        moved = y_n + factor @ coeffs
        regulariser = float(np.sum(coeffs * coeffs))
        s2 = (float(pt1 @ np.einsum("ij,ij->i", x_n, x_n)) - 2.0 * float(np.sum(px * moved))
              + float(p1 @ np.einsum("ij,ij->i", moved, moved))) / (n_p * d)
        iterations += 1
        if s2 <= sigma2_floor:
            converged = True
            reason = (f"sigma2 {max(s2, 0.0):.2g} <= floor {sigma2_floor:.2g} after {iterations} iterations "
                      "(exact fit)")
            s2 = sigma2_floor
            break

    moved_out = moved * scale + x_mean
    return CPDResult(moved=moved_out, displacement=moved_out - y, sigma2=s2 * scale * scale,
                     iterations=iterations, converged=converged, reason=reason,
                     objective=np.asarray(objective), seconds=time.perf_counter() - t0, kernel_rank=rank)
