"""Flat-field gain correction (paper 001, Sec. IV.A): gray and white cards of uniform brightness,
out of focus in front of each lens, give a map of the per-pixel gain fluctuations.

    estimate_gain(gray_frames, white_frames, full_scale, *, offset="auto") -> GainMap
    apply_gain(frame, gain) -> float32 frame (divided by the map, native scale kept)
    save_gain(gain, path) / load_gain(path)              (.npz with the report)
    compute_flat_fields(take) -> {camera: GainMap}       writes analysis/flat_field/<camera>.npz
    corrected_frame(take, camera, index) -> float32      a frame with its stored map applied
    compare_with_truth(gain, truth_gain) -> dict         residual non-uniformity against a known gain
    residual_nonuniformity(frames, gain) -> dict         the same from held-out cards (no truth needed)

The model. A card of radiance L seen by pixel x gives DN(x) = g(x) L c(x) + o(x) + noise: g the
gain (lens vignetting x pixel response non-uniformity (PRNU) x column structure), c the card's
own illumination (ideally 1; out of focus it is at least smooth), o the dark offset (black
level and dark-signal non-uniformity, DSNU). The map is g normalized to mean 1; correcting a
frame divides by it.

Averaging. The N frames of a kind are averaged after each is scaled to the first frame's mean
(card flicker), so the temporal noise of the map falls as 1/sqrt(N). Its per-pixel noise is
estimated from the frame-to-frame scatter through a photon-transfer fit (variance = a DN + b:
the conversion a is well determined, the read noise sqrt(b) poorly, both levels being
shot-noise limited) and stored with the map.

What the two levels buy: the dark offset, without a dark frame. Two estimators:
- "per_pixel": g ~ W - G (mean white minus mean gray card). Every offset cancels, uniform or
  per pixel. The price is noise: sqrt(s_W^2/N_W + s_G^2/N_G) / (W - G), about 2.2 %/sqrt(N)
  on the synthetic sensor (white 3200 DN, gray 1640 DN, 0.25 DN^2 of shot noise per DN, 2 DN
  read noise): ~140 cards of each kind for a 0.2 % map.
- "uniform": one offset o for the whole sensor. At the pixel scale the card illumination is
  flat, so the gray card's fixed pattern must be the white card's scaled by (G - o)/(W - o);
  o is the value that makes them agree (errors-in-variables chi-square; a few DN with 20 cards), and
  then both levels, o removed, are pooled with inverse-variance weights: ~0.72 %/sqrt(N), ~15
  cards of each kind for 0.2 %. A DSNU of rms s_o biases it by ~s_o / card level; the same
  chi-square measures that: with DSNU it exceeds 1 per pixel by ~s_o^2 / d2 (see _uniform_offset).
- "auto" (default): both, and the one with the smaller predicted residual (uniform: its noise
  and the DSNU bias the chi-square allows, in quadrature; per_pixel: its noise). The report's
  model_selection gives both predictions and the cards each needs for 0.2 %.

Smooth scale and vignetting. Cards cannot tell the lens vignetting from their own smooth
illumination: the smooth part of the map is vignetting x the cards' illumination (per_pixel:
(W c_W - G c_G)/(W - G), the card non-uniformity enlarged ~2x; uniform: the weighted mean of
the two cards'). No number of cards reduces that. So the report separates
- the fixed pattern: the map divided by its smooth part (a least-squares 2-D Legendre
  polynomial of degree 6): PRNU and column structure, which cards measure to their noise;
- the smooth part: vignetting, known only as well as the cards are uniform.

Residual non-uniformity, the figure of merit: what a corrected frame of a uniform scene still
shows, q = truth / map (mean 1). `residual_fixed_pattern` = std of q's fixed-pattern part (the
0.2 % target), `residual_smooth` = std of its smooth part, `residual_total` = std of q
(compare_with_truth). Without truth, `residual_nonuniformity` measures the fixed-pattern
residual on held-out cards: their corrected average's fixed-pattern std with the average's own
temporal noise removed in quadrature (it needs many held-out cards to resolve residuals below
~0.1 %). The map's own noise is part of the residual: it is imprinted on every corrected frame.
"""
from __future__ import annotations

import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import InputError

FORMAT = "chutescope-gain/1"
MODELS = ("auto", "per_pixel", "uniform")
MIN_CARDS = 2               # per kind: the noise estimate needs the scatter of at least two frames
SMOOTH_DEGREE = 6
TARGET_RESIDUAL = 0.002     # 0.2 % fixed-pattern residual
SATURATED_FRACTION = 1e-5   # a card with more clipped pixels than this is refused
DEFECT_RANGE = (0.2, 5.0)   # fixed-pattern gain outside this range: a defective pixel (map left smooth)


@dataclass
class GainMap:
    """A camera's flat-field map: `map` float32 H x W (mean 1; corrected = frame / map),
    `noise` float32 H x W (1-sigma of the map from the cards' temporal noise), the numbers of
    gray and white frames averaged, `defective` (pixels the cards showed dead or hot: the map
    holds only its smooth part there) and `report` (what was measured; see the module doc)."""

    map: np.ndarray
    noise: np.ndarray
    n_gray: int
    n_white: int
    report: dict = field(default_factory=dict)
    camera: str | None = None
    model: str = "per_pixel"
    defective: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return self.n_gray + self.n_white

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.map.shape)


# ---- smooth / fixed-pattern split -----------------------------------------------------------------
def smooth_component(img: np.ndarray, degree: int = SMOOTH_DEGREE, mask: np.ndarray | None = None) -> np.ndarray:
    """Least-squares 2-D Legendre polynomial of total degree `degree` over the image (x, y
    scaled to -1..1), fitted on a regular subsample of at most ~200k pixels (where mask)."""
    from numpy.polynomial.legendre import legvander

    img = np.asarray(img, dtype=float)
    H, W = img.shape
    Lx = legvander(np.linspace(-1, 1, W), degree)
    Ly = legvander(np.linspace(-1, 1, H), degree)
    stride = max(1, int(math.ceil(math.sqrt(H * W / 2e5))))
    ys, xs = np.arange(0, H, stride), np.arange(0, W, stride)
    terms = [(i, j) for i in range(degree + 1) for j in range(degree + 1 - i)]
    A = np.stack([np.outer(Ly[ys, i], Lx[xs, j]).ravel() for i, j in terms], -1)
    b = img[np.ix_(ys, xs)].ravel()
    keep = np.isfinite(b)
    if mask is not None:
        keep &= np.asarray(mask)[np.ix_(ys, xs)].ravel()
    coef, *_ = np.linalg.lstsq(A[keep], b[keep], rcond=None)
    C = np.zeros((degree + 1, degree + 1))
    for (i, j), c in zip(terms, coef):
        C[i, j] = c
    return Ly @ C @ Lx.T


def _split(img: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(smooth, fixed pattern) with img = smooth * fixed pattern; smooth normalized to mean 1."""
    s = smooth_component(img, mask=mask)
    return s / s.mean(), img / s


def _std(a: np.ndarray, mask: np.ndarray | None = None) -> float:
    return float(np.std(a[mask] if mask is not None else a))


# ---- the card stack -------------------------------------------------------------------------------
class _Stack:
    """Running mean and per-pixel scatter of the frames of one kind of card. Each frame is
    scaled to the first frame's mean before it is added (card flicker); nothing else."""

    def __init__(self, kind: str, camera: str | None, full_scale: float, shape: tuple[int, int] | None):
        self.kind, self.camera, self.full_scale, self.shape = kind, camera, float(full_scale), shape
        self.shape_of = "the camera's frames are" if shape is not None else f"the first {kind} card is"
        self.n = 0
        self.sum = self.sumsq = None
        self.means: list[float] = []
        self.ref = None

    def add(self, frame: np.ndarray, label: str | None) -> None:
        where = dict(path=label, camera=self.camera)
        a = np.asarray(frame)
        if a.ndim == 3 and a.shape[2] in (3, 4):
            import cv2

            a = cv2.cvtColor(np.ascontiguousarray(a[..., :3]), cv2.COLOR_BGR2GRAY) if a.dtype in (np.uint8, np.uint16) \
                else a[..., :3] @ np.array([0.114, 0.587, 0.299])
        if a.ndim != 2:
            raise InputError(f"{self.kind} card has shape {a.shape}; a grayscale image (H x W) is needed", **where,
                             fix="give the card images as recorded by the camera")
        shape = self.shape or (self.sum.shape if self.sum is not None else None)
        if shape is not None and a.shape != tuple(shape):
            raise InputError(f"{self.kind} card is {a.shape[1]}x{a.shape[0]} but {self.shape_of} "
                             f"{shape[1]}x{shape[0]}", **where,
                             fix="use cards recorded by this camera at its full resolution")
        x = a.astype(np.float64)
        if not np.all(np.isfinite(x)):
            raise InputError(f"{self.kind} card holds NaN or infinite values", **where, fix="re-export the card")
        n_sat = int(np.count_nonzero(x >= self.full_scale))
        if n_sat > SATURATED_FRACTION * x.size:
            raise InputError(f"{self.kind} card is saturated: {n_sat} pixels ({100 * n_sat / x.size:.3g} %) at full "
                             f"scale {self.full_scale:g}", **where,
                             fix="record the cards with a shorter exposure or less light (the white card well "
                                 "below full scale)")
        m = float(x.mean())
        if not m > 0:
            raise InputError(f"{self.kind} card is black (mean {m:g})", **where,
                             fix="light the card; a flat-field card must be evenly bright")
        if self.ref is None:
            self.ref = m
            self.sum = np.zeros_like(x)
            self.sumsq = np.zeros_like(x)
        y = x * (self.ref / m)
        self.sum += y
        self.sumsq += y * y
        self.means.append(m)
        self.n += 1

    def finish(self) -> tuple[np.ndarray, np.ndarray]:
        mean = self.sum / self.n
        var = np.maximum(self.sumsq - self.sum * mean, 0.0) / (self.n - 1)
        return mean, var


def _photon_transfer(means: list[np.ndarray], variances: list[np.ndarray]) -> tuple[float, float]:
    """Least-squares (a, b) of variance = a * mean + b over all pixels of all levels (b >= 0)."""
    step = max(1, int(means[0].size // 500_000))          # plenty of pixels for two numbers
    x = np.concatenate([m.ravel()[::step] for m in means])
    y = np.concatenate([v.ravel()[::step] for v in variances])
    A = np.stack([x, np.ones_like(x)], -1)
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    if b < 0:
        a, b = float((x @ y) / (x @ x)), 0.0
    return float(max(a, 0.0)), float(b)


def _uniform_offset(W: np.ndarray, G: np.ndarray, vW: np.ndarray, vG: np.ndarray,
                    good: np.ndarray) -> tuple[float, float, float]:
    """The one dark offset o for which the gray card's fixed pattern is the white card's:
    with D = X - smooth(X), D_W (S_G - o) = D_G (S_W - o) up to noise; o minimizes the
    errors-in-variables chi-square  sum (D_W A_G - D_G A_W)^2 / (A_G^2 v_W + A_W^2 v_G),
    A = S - o (smooth(X - o) = smooth(X) - o: constants are in the polynomial space).

    Returns (o, its 1-sigma uncertainty, chi-square per pixel at o, d2): with a per-pixel offset of rms s_o on top of
    the uniform one the chi-square per pixel grows by about s_o^2 / d2, so (chi2 - 1) * d2
    estimates s_o^2. Each pixel's term is capped at 25 (a 5-sigma outlier)."""
    from scipy.optimize import minimize_scalar

    SW, SG = smooth_component(W, mask=good), smooth_component(G, mask=good)
    DW, DG = (W - SW)[good], (G - SG)[good]
    SW, SG = SW[good], SG[good]
    vW, vG = np.maximum(vW[good], 1e-12), np.maximum(vG[good], 1e-12)

    def terms(o):
        AW, AG = SW - o, SG - o
        den = AG * AG * vW + AW * AW * vG
        return np.minimum((DW * AG - DG * AW) ** 2 / den, 25.0), den

    hi = 0.95 * float(min(SG.min(), SW.min()))
    lo = -float(SW.max())
    res = minimize_scalar(lambda o: float(terms(o)[0].sum()), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-3})
    o = float(res.x)
    t, den = terms(o)
    h = 1.0
    curv = (float(terms(o + h)[0].sum()) - 2 * float(t.sum()) + float(terms(o - h)[0].sum())) / (h * h)
    sigma = math.sqrt(2.0 / curv) if curv > 0 else math.inf     # chi-square rises by 1 at +-sigma
    return o, sigma, float(t.mean()), float(np.mean(den / (SW - SG) ** 2))


def estimate_gain(gray_frames: Iterable[np.ndarray], white_frames: Iterable[np.ndarray], full_scale: float, *,
                  offset: str = "auto", camera: str | None = None, shape: tuple[int, int] | None = None,
                  gray_files: list | None = None, white_files: list | None = None) -> GainMap:
    """The flat-field map from gray and white card frames (native DN arrays, any iterables;
    frames are read one at a time). full_scale: the samples' full scale (4095 for 12-bit data),
    for the saturation check. offset: "per_pixel" (gain ~ white - gray, exact for any dark
    offset), "uniform" (one dark offset, estimated; both levels pooled: ~9x fewer cards for
    the same noise) or "auto" (the one with the smaller predicted residual). camera, shape
    (H, W) and the file lists only make the errors precise.
    Raises InputError: too few cards (< 2 of a kind), a card of another size, a saturated or
    black card, white not brighter than gray."""
    if offset not in MODELS:
        raise InputError(f"offset model {offset!r} is not one of {', '.join(MODELS)}", camera=camera,
                         fix="use offset=\"auto\" (default), \"per_pixel\" or \"uniform\"")
    if not (isinstance(full_scale, (int, float, np.integer, np.floating)) and full_scale > 0):
        raise InputError(f"full_scale must be a positive number, got {full_scale!r}", camera=camera,
                         fix="give the samples' full scale, e.g. 4095 for 12-bit data")
    stacks = {}
    for kind, frames, files in (("gray", gray_frames, gray_files), ("white", white_frames, white_files)):
        st = _Stack(kind, camera, float(full_scale), shape)
        for i, frame in enumerate(frames):
            st.add(frame, str(files[i]) if files is not None and i < len(files) else None)
            if st.shape is None:
                st.shape = st.sum.shape
        if st.n < MIN_CARDS:
            raise InputError(f"{st.n} {kind} card(s); at least {MIN_CARDS} are needed (the map's noise is measured "
                             "from their scatter; its noise falls as 1/sqrt(n))", camera=camera,
                             fix=f"record more {kind} cards (flat_field.{kind} in take.toml)")
        stacks[kind] = st
    G, vG = stacks["gray"].finish()
    W, vW = stacks["white"].finish()
    if G.shape != W.shape:
        raise InputError(f"gray cards are {G.shape[1]}x{G.shape[0]} but white cards {W.shape[1]}x{W.shape[0]}",
                         camera=camera, fix="use gray and white cards of the same camera")
    nG, nW = stacks["gray"].n, stacks["white"].n
    mG, mW = float(G.mean()), float(W.mean())
    if not mW > 1.02 * mG:
        raise InputError(f"the white cards (mean {mW:.1f}) are not brighter than the gray cards (mean {mG:.1f})",
                         camera=camera, path=str(white_files[0]) if white_files else None,
                         fix="check that gray and white are not swapped; the white card must be clearly brighter "
                             "(e.g. twice the gray level)")
    a, b = _photon_transfer([G, W], [vG, vW])
    mvG = a * G + b                                  # per-pixel temporal variance (model)
    mvW = a * W + b
    with np.errstate(divide="ignore", invalid="ignore"):
        suspect = ~np.isfinite(W / smooth_component(W) * G / smooth_component(G))
        for X in (W, G):
            r = X / smooth_component(X)
            suspect |= ~((r > DEFECT_RANGE[0]) & (r < DEFECT_RANGE[1]))
    candidates, selection = {}, {}
    if offset in ("per_pixel", "auto"):
        D = W - G
        scale = float(D[~suspect].mean())
        noise = np.sqrt(mvW / nW + mvG / nG) / scale
        rms = float(np.sqrt(np.mean(noise[~suspect] ** 2)))
        candidates["per_pixel"] = (D / scale, noise, None)
        selection["per_pixel"] = {"noise_rms": rms, "predicted_residual": rms,
                                  "cards_for_target": int(math.ceil(max(nG, nW) * (rms / TARGET_RESIDUAL) ** 2))}
    if offset in ("uniform", "auto"):
        o, o_sigma, chi2, d2 = _uniform_offset(W, G, mvW / nW, mvG / nG, ~suspect)
        XW, XG = W - o, G - o
        cW, cG = float(XW[~suspect].mean()), float(XG[~suspect].mean())
        rW, rG = mvW / (nW * cW * cW), mvG / (nG * cG * cG)     # relative variance of each level's estimate
        wW, wG = 1 / float(rW[~suspect].mean()), 1 / float(rG[~suspect].mean())
        wW, wG = wW / (wW + wG), wG / (wW + wG)
        noise = np.sqrt(wW * wW * rW + wG * wG * rG)
        rms = float(np.sqrt(np.mean(noise[~suspect] ** 2)))
        dsnu = math.sqrt(max(chi2 - 1.0, 0.0) * d2)                # per-pixel offset the data allow
        bias = dsnu * (wW / cW + wG / cG)
        candidates["uniform"] = (wW * XW / cW + wG * XG / cG, noise, o)
        selection["uniform"] = {
            "noise_rms": rms, "offset_dn": o, "offset_sigma_dn": o_sigma, "chi2_per_pixel": chi2,
            "per_pixel_offset_rms_dn": dsnu,
            "bias_rms": bias, "predicted_residual": math.sqrt(rms * rms + bias * bias),
            "cards_for_target": (int(math.ceil(max(nG, nW) * rms * rms / (TARGET_RESIDUAL ** 2 - bias * bias)))
                                 if bias < TARGET_RESIDUAL else None)}
    chosen = offset if offset != "auto" else min(selection, key=lambda k: selection[k]["predicted_residual"])
    g, noise, o = candidates[chosen]
    smooth = smooth_component(g)
    fp = g / smooth
    defective = suspect | ~np.isfinite(fp) | (fp < DEFECT_RANGE[0]) | (fp > DEFECT_RANGE[1])
    if np.any(defective):
        g = np.where(defective, smooth, g)
        smooth = smooth_component(g, mask=~defective)
        fp = g / smooth
    good = ~defective
    mean = float(g[good].mean())
    g, noise = g / mean, noise / mean
    noise_rms = float(np.sqrt(np.mean(noise[good] ** 2)))
    fp_std = _std(fp, good)
    report = {
        "model": chosen, "model_requested": offset, "model_selection": selection, "camera": camera,
        "size": [int(g.shape[1]), int(g.shape[0])], "full_scale": float(full_scale),
        "n_gray": nG, "n_white": nW,
        "gray_mean_dn": mG, "white_mean_dn": mW,
        "card_flicker": {k: float(np.std(s.means) / np.mean(s.means)) for k, s in stacks.items()},
        "offset_dn": o,
        "photon_transfer": {"dn_per_electron": a, "read_noise_dn": math.sqrt(b),
                            "about": "temporal variance = dn_per_electron * DN + read_noise_dn^2, fitted to the "
                                     "cards' frame-to-frame scatter"},
        "defective_pixels": int(defective.sum()),
        # what the map measures (and so corrects), noise removed in quadrature
        "injected_total": float(math.sqrt(max(_std(g, good) ** 2 - noise_rms ** 2, 0.0))),
        "injected_fixed_pattern": float(math.sqrt(max(fp_std ** 2 - noise_rms ** 2, 0.0))),
        "injected_smooth": _std(smooth / smooth[good].mean(), good),
        # what it leaves: its own noise (imprinted on every corrected frame) ...
        "noise_rms": noise_rms,                                   # the map's temporal noise alone
        "expected_residual_fixed_pattern": selection[chosen]["predicted_residual"],
        "target_residual": TARGET_RESIDUAL,
        "cards_for_target": selection[chosen]["cards_for_target"],
        # ... and the smooth part of the cards' own illumination, which the cards cannot see
        "about": "fractions (0.01 = 1 %); injected_* = non-uniformity the map corrects (fixed pattern = map / its "
                 "smooth part, degree-6 Legendre fit); expected_residual_fixed_pattern = rms noise of the map; "
                 "cards_for_target = cards of each kind for a 0.2 % map at this noise; the smooth part includes "
                 "the cards' own illumination (not separable from vignetting)",
    }
    return GainMap(map=g.astype(np.float32), noise=noise.astype(np.float32), n_gray=nG, n_white=nW,
                   report=report, camera=camera, model=chosen, defective=defective)


# ---- applying, saving ---------------------------------------------------------------------------
def _as_map(gain) -> np.ndarray:
    return gain.map if isinstance(gain, GainMap) else np.asarray(gain, dtype=np.float32)


def apply_gain(frame: np.ndarray, gain) -> np.ndarray:
    """frame / map as float32, in the frame's own units (DN); colour frames per channel."""
    g = _as_map(gain)
    f = np.asarray(frame)
    if f.shape[:2] != g.shape:
        camera = gain.camera if isinstance(gain, GainMap) else None
        raise InputError(f"the frame is {f.shape[1]}x{f.shape[0]} but the flat-field map is {g.shape[1]}x{g.shape[0]}",
                         camera=camera, fix="use the map estimated for this camera at this resolution")
    out = f.astype(np.float32)
    return out / (g[..., None] if out.ndim == 3 else g)


def save_gain(gain: GainMap, path: str | Path) -> Path:
    """Write the map (.npz: map, noise, defective, counts, report as JSON) via a temporary file
    and a rename, so a reader never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    defective = gain.defective if gain.defective is not None else np.zeros(gain.map.shape, bool)
    with open(tmp, "wb") as fh:
        np.savez(fh, format=np.array(FORMAT), map=gain.map.astype(np.float32), noise=gain.noise.astype(np.float32),
                 defective=defective.astype(bool), n_gray=np.array(gain.n_gray), n_white=np.array(gain.n_white),
                 model=np.array(gain.model), camera=np.array(gain.camera or ""),
                 report=np.array(json.dumps(gain.report, sort_keys=True)))
    os.replace(tmp, path)
    return path


def load_gain(path: str | Path) -> GainMap:
    path = Path(path)
    if not path.is_file():
        raise InputError("flat-field map does not exist", path=path,
                         fix="run flat-field estimation first (chutescope.core.footage.flat_field.compute_flat_fields)")
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != FORMAT:
                raise InputError(f"not a flat-field map (format {str(z['format'])!r})", path=path,
                                 fix="re-run flat-field estimation")
            return GainMap(map=z["map"].astype(np.float32), noise=z["noise"].astype(np.float32),
                           n_gray=int(z["n_gray"]), n_white=int(z["n_white"]), report=json.loads(str(z["report"])),
                           camera=str(z["camera"]) or None, model=str(z["model"]),
                           defective=z["defective"].astype(bool))
    except InputError:
        raise
    except Exception as exc:     # truncated, not a zip, missing arrays
        raise InputError(f"flat-field map cannot be read: {exc}", path=path,
                         fix="re-run flat-field estimation") from exc


# ---- checking -----------------------------------------------------------------------------------
def compare_with_truth(gain, truth_gain: np.ndarray) -> dict:
    """Residual non-uniformity of a uniform scene corrected with the map, q = truth / map
    (normalized to mean 1): std of q (total), of its fixed-pattern part and of its smooth part;
    and the same for the truth itself (what was injected). Fractions."""
    g = _as_map(gain).astype(np.float64)
    t = np.asarray(truth_gain, dtype=np.float64)
    if t.shape != g.shape:
        raise InputError(f"the truth gain is {t.shape[1]}x{t.shape[0]} but the map {g.shape[1]}x{g.shape[0]}",
                         fix="compare maps of the same camera")
    mask = ~gain.defective if isinstance(gain, GainMap) and gain.defective is not None else None
    q = t / g
    q /= q[mask].mean() if mask is not None else q.mean()
    qs, qf = _split(q, mask)
    ts, tf = _split(t / t.mean())
    out = {"injected_total": _std(t / t.mean()), "injected_fixed_pattern": _std(tf), "injected_smooth": _std(ts),
           "residual_total": _std(q, mask), "residual_fixed_pattern": _std(qf, mask),
           "residual_smooth": _std(qs, mask), "target_residual": TARGET_RESIDUAL}
    out["meets_target"] = bool(out["residual_fixed_pattern"] < TARGET_RESIDUAL)
    return out


def residual_nonuniformity(frames: Iterable[np.ndarray], gain) -> dict:
    """Fixed-pattern non-uniformity left in held-out flat cards (not used for the map) after
    correction: the corrected average's fixed-pattern std, with the average's temporal noise
    (frame-to-frame scatter / n) removed in quadrature. Needs >= 2 frames."""
    g = _as_map(gain).astype(np.float64)
    st = _Stack("held-out", gain.camera if isinstance(gain, GainMap) else None, np.inf, g.shape)
    for f in frames:
        st.add(np.asarray(f, dtype=np.float64) / g, None)
    if st.n < 2:
        raise InputError(f"{st.n} held-out card(s); at least 2 are needed to measure their noise",
                         fix="hold out two or more cards")
    mean, var = st.finish()
    mask = ~gain.defective if isinstance(gain, GainMap) and gain.defective is not None else None
    s, fp = _split(mean, mask)
    smooth = smooth_component(mean, mask=mask)
    noise = float(np.sqrt(np.mean((var / st.n / smooth ** 2)[mask] if mask is not None else var / st.n / smooth ** 2)))
    raw = _std(fp, mask)
    return {"n_frames": st.n, "raw_fixed_pattern": raw, "noise_of_average": noise,
            "residual_fixed_pattern": float(math.sqrt(max(raw * raw - noise * noise, 0.0))),
            "smooth": _std(s, mask)}


# ---- the take -------------------------------------------------------------------------------------
def flat_field_path(take, name: str) -> Path:
    return take.paths.flat_field / f"{name}.npz"


def _read_card(path: Path, camera: str):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError("flat-field card cannot be read (missing, truncated or not an image)", path=path,
                         camera=camera, fix="fix the flat_field paths in take.toml or replace the file")
    return img


def _truth_gain(take, name: str) -> np.ndarray | None:
    """The true gain of a synthetic take's camera (truth.toml [files.gain]), else None."""
    if not take.ground_truth or not Path(take.ground_truth).is_file():
        return None
    try:
        doc = tomllib.loads(Path(take.ground_truth).read_text())
        pattern = doc["files"]["gain"]["path"]
        p = Path(take.ground_truth).parent / pattern.format(camera=name)
        return np.load(p) if p.is_file() else None
    except (KeyError, TypeError, ValueError, OSError, tomllib.TOMLDecodeError):
        return None


def compute_flat_fields(take, *, offset: str = "auto", cameras: list[str] | None = None) -> dict[str, GainMap]:
    """Estimate each camera's map from its flat_field cards in take.toml, store it in
    analysis/flat_field/<camera>.npz (atomically) and return {camera: GainMap}. A synthetic
    take's report also gets `truth` (compare_with_truth against truth/gain). Every camera
    asked for must have gray and white cards."""
    names = list(cameras) if cameras is not None else take.camera_names
    out = {}
    for name in names:
        entry = take.camera(name)
        gray, white = entry.flat_field.get("gray", []), entry.flat_field.get("white", [])
        if not gray or not white:
            raise InputError("no flat-field cards (gray and white) for this camera", path=take.file, camera=name,
                             fix="add flat_field = { gray = [...], white = [...] } to its [[camera]] entry, or leave "
                                 "the camera out")
        src = take.sources[name]
        gm = estimate_gain((_read_card(Path(f), name) for f in gray), (_read_card(Path(f), name) for f in white),
                           src.full_scale, offset=offset, camera=name, shape=(src.height, src.width),
                           gray_files=gray, white_files=white)
        truth = _truth_gain(take, name)
        if truth is not None and truth.shape == gm.shape:
            gm.report["truth"] = compare_with_truth(gm, truth)
        save_gain(gm, flat_field_path(take, name))
        out[name] = gm
    return out


_CACHE: dict = {}


def corrected_frame(take, name: str, index: int) -> np.ndarray:
    """Frame `index` of camera `name` divided by its stored flat-field map (float32, native DN).
    Raises InputError when the map was never computed."""
    take.camera(name)
    path = flat_field_path(take, name)
    if not path.is_file():
        raise InputError("no flat-field map for this camera", path=path, camera=name,
                         fix="run flat-field estimation first (chutescope.core.footage.flat_field.compute_flat_fields(take))")
    st = path.stat()
    key, stamp = str(path.resolve()), (st.st_mtime_ns, st.st_size)
    cached = _CACHE.get(key)
    if cached is None or cached[0] != stamp:          # reloaded when the file changes
        if len(_CACHE) >= 16:
            _CACHE.clear()
        cached = _CACHE[key] = (stamp, load_gain(path))
    gain = cached[1]
    frame = take.sources[name].read(index)
    return apply_gain(frame, gain)
