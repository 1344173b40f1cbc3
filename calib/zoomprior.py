"""What real zoom lenses do along their range: a prior learned from lensfun, the law's band, the next shot.

A zoom law is fitted to a few calibrated focal lengths and used at all the
others. How far off it may be between them is not in the samples alone: it
depends on how real lenses bend. lensfun's database holds several hundred
calibrated zoom lenses; their distortion along the range, in a normalised
form, gives a Gaussian prior over the curve, and conditioning that prior on a
calibration's samples gives a posterior spread at every focal length.

The normalised form (every lens alike, whatever its sensor, range or frame):

- the correction ``r_u - r_d`` at ``RADII`` (fractions of the half-diagonal
  ``R``), divided by ``R``;
- along ``u``, the position in the range in 1/f (0 at the wide end, 1 at the
  long end; for a law keyed by zoom position, the position itself);
- each lens's curve divided by its largest correction (the prior is of the
  shape; the scale comes from the samples).

The prior is a mean and a low-rank covariance on ``GRID`` points of ``u`` for
each radius (``zoomcorr/data/zoom_prior.json``, built by
``python -m zoomcorr.calib.zoomprior``). The band a calibration prints
(:class:`Uncertainty`) adds the posterior spread, the law's disagreement with
the posterior mean, its departure from a smooth form through the samples and
a floor, with four constants chosen by lens-level cross-validation when the
prior is built, so that the band holds the true error at COVERAGE of held-out
focal lengths; px of the calibration's frame.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..host.errors import InputError
from ..host.zoomkey import to_law
from ..host.zoomlaw import (
    CORRECTION_RADII,
    ZERO,
    CorrectionSpline,
    ErrorBand,
    Spline,
    coefficients_of,
    correction_radii,
    corrections_of,
    half_diagonal,
)
from .metrics import radius_difference
from .zoomfit import poly

#: Radii of the normalised correction, fractions of the half-diagonal.
RADII = CORRECTION_RADII
#: Points of u (position in the range) the prior is defined on.
GRID = 41
#: The frame lensfun's profiles are converted at (any frame gives the same normalised curves).
REFERENCE_FRAME = (720, 576)
#: Noise of a sample (px at its frame) where the estimate gives none.
SAMPLE_NOISE_PX = 0.05
#: Eigen-directions kept of the prior's covariance: this share of its variance.
KEPT_VARIANCE = 0.9999
#: The prior shipped in the package (zoomcorr/data in the repository).
PRIOR_NAME = "zoom_prior.json"


def corrections(k1, k2, frame_size):
    """The correction r_u - r_d at RADII, relative to the half-diagonal: shape (n, len(RADII))."""
    return corrections_of(np.atleast_1d(k1), np.atleast_1d(k2), correction_radii(frame_size)) \
        / half_diagonal(frame_size)


def coefficients(delta, frame_size):
    """(k1, k2) whose corrections at RADII are ``delta`` (relative to the half-diagonal)."""
    d = np.asarray(delta, np.float64) * half_diagonal(frame_size)
    return coefficients_of((d[..., 0], d[..., 1]), correction_radii(frame_size))


def position(x, lo, hi, inverse=True):
    """u in [0, 1] of the law variable ``x`` over the range [lo, hi]: in 1/f, or in x for a zoom position."""
    x = np.asarray(x, np.float64)
    if hi <= lo:
        return np.zeros_like(x)
    return (1 / lo - 1 / x) / (1 / lo - 1 / hi) if inverse else (x - lo) / (hi - lo)


def variable(u, lo, hi, inverse=True):
    """The law variable at position ``u`` (the inverse of :func:`position`)."""
    u = np.asarray(u, np.float64)
    return 1 / (1 / lo - u * (1 / lo - 1 / hi)) if inverse else lo + u * (hi - lo)


def interpolation(u):
    """Rows that interpolate a curve on the grid linearly at positions ``u``."""
    g = np.linspace(0, 1, GRID)
    u = np.clip(np.atleast_1d(np.asarray(u, np.float64)), 0, 1)
    j = np.clip(np.searchsorted(g, u, side="right") - 1, 0, GRID - 2)
    t = (u - g[j]) / (g[1] - g[0])
    A = np.zeros((len(u), GRID))
    A[np.arange(len(u)), j] = 1 - t
    A[np.arange(len(u)), j + 1] = t
    return A


def observation(u):
    """The matrix that reads both radii's corrections at positions ``u`` off a curve on the grid: rows
    radius by radius, each sample in turn."""
    A1 = interpolation(u)
    return np.kron(np.eye(len(RADII)), A1)


def lens_curve(f, k1, k2, frame_size):
    """A lens's normalised curve on the grid (len(RADII) * GRID values) from its samples (f, k1, k2):
    the corrections interpolated shape-preservingly in 1/f, divided by their largest magnitude."""
    order = np.argsort(f)
    f = np.asarray(f, np.float64)[order]
    d = corrections(np.asarray(k1)[order], np.asarray(k2)[order], frame_size)
    x = variable(np.linspace(0, 1, GRID), f[0], f[-1])
    c = np.concatenate([Spline(tuple(f), tuple(d[:, j]))(x) for j in range(len(RADII))])
    return c / max(float(np.max(np.abs(c))), 1e-12)


#: The band's constants per case: (alpha, beta, gamma, floor).
BAND_CONSTANTS = 4


def band_value(constants, sd, disagreement, departure):
    """The band (px) from its constants (alpha, beta, gamma, floor px): ``alpha`` standard deviations of
    the corner's correction plus ``beta`` times the law's distance from the posterior mean, plus
    ``gamma`` times its distance from the smooth form through its samples (:func:`smooth_form`), plus
    the floor."""
    alpha, beta, gamma, floor = constants
    return alpha * sd + beta * disagreement + gamma * departure + floor


def smooth_form(x, k1, k2, inverse=True):
    """k1 and k2 as quadratics (lines from two samples, constants from one) in 1/x, or in x for zoom
    positions, fitted to the samples by least squares: where the law (through every sample) departs
    from them, the samples bend, and interpolants part."""
    x = np.asarray(x, np.float64)
    degree, var = min(2, len(x) - 1), "1/f" if inverse else "f"
    c1, c2 = (poly(x, np.asarray(v, np.float64), degree, var) for v in (k1, k2))
    return lambda v: (c1(v), c2(v))


@dataclass
class Prior:
    """Mean and covariance (``factor @ factor.T``) of the normalised curves, and the band's calibration:
    ``bands``, per case of :data:`CASES` (how many samples a law has), the band's constants (alpha,
    beta, gamma, floor relative to the half-diagonal)."""

    mean: np.ndarray
    factor: np.ndarray
    bands: dict = field(default_factory=lambda: {c: (1.0, 0.0, 0.0, 0.0) for c in CASES})
    lenses: int = 0
    source: str = ""

    def constants(self, count):
        """(alpha, beta, gamma, floor) of the band of a law from ``count`` samples: those of its case
        (fewer than the sparse cases: the fewest's; more: "all but one", the cross-validation's dense
        case)."""
        case = str(min(max(int(count), SPARSE_COUNTS[0]), SPARSE_COUNTS[-1] + 1))
        return self.bands[case if case in self.bands else "all but one"]

    @classmethod
    def learn(cls, curves, **kw):
        X = np.asarray(curves, np.float64)
        mean = X.mean(0)
        vals, vecs = np.linalg.eigh(np.cov(X.T))
        vals, vecs = np.maximum(vals[::-1], 0), vecs[:, ::-1]
        keep = int(np.searchsorted(np.cumsum(vals) / vals.sum(), KEPT_VARIANCE)) + 1
        return cls(mean, vecs[:, :keep] * np.sqrt(vals[:keep]), lenses=len(X), **kw)

    @property
    def covariance(self):
        # a small ridge: the low-rank covariance alone cannot take a sample off its span
        return self.factor @ self.factor.T + 1e-8 * np.eye(len(self.mean))

    def to_dict(self):
        return {"schema": "zoomcorr-zoom-prior", "radii": list(RADII), "grid": GRID, "lenses": self.lenses,
                "source": self.source, "bands": {c: [float(v) for v in b] for c, b in self.bands.items()},
                "mean": [round(float(v), 6) for v in self.mean],
                "factor": [[round(float(v), 6) for v in row] for row in self.factor]}

    @classmethod
    def from_dict(cls, d, where="zoom prior"):
        try:
            if d.get("schema") != "zoomcorr-zoom-prior" or tuple(d["radii"]) != RADII or d["grid"] != GRID:
                raise ValueError("another schema, radii or grid")
            mean, factor = np.asarray(d["mean"], np.float64), np.asarray(d["factor"], np.float64)
            if mean.shape != (len(RADII) * GRID,) or factor.ndim != 2 or factor.shape[0] != len(mean) \
                    or not (np.all(np.isfinite(mean)) and np.all(np.isfinite(factor))):
                raise ValueError("mean or factor of the wrong shape or not finite")
            bands = {str(c): tuple(float(v) for v in b) for c, b in d["bands"].items()}
            if set(bands) != set(CASES) or not all(len(b) == BAND_CONSTANTS and all(map(math.isfinite, b))
                                                   and min(b) >= 0 for b in bands.values()):
                raise ValueError(f"band constants for the cases {list(CASES)} ({BAND_CONSTANTS} finite, >= 0, "
                                 f"each) expected")
            return cls(mean, factor, bands, int(d["lenses"]), str(d["source"]))
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{where} is not a zoomcorr zoom prior ({exc})") from None

    @classmethod
    def load(cls, path=None):
        """The prior in ``path``, by default the package's (memoised)."""
        if path is None:
            return _shipped()
        p = Path(path)
        try:
            return cls.from_dict(json.loads(p.read_text()), where=str(p))
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"cannot read the zoom prior {p}: {exc}") from None

    def posterior(self, u, delta, noise):
        """Mean and covariance on the grid given normalised corrections ``delta`` (n, len(RADII)) at
        positions ``u`` with standard deviations ``noise`` (n,), all in the prior's normalised units."""
        A = observation(u)
        K = self.covariance
        KA = K @ A.T
        S = A @ KA + np.diag(np.tile(np.asarray(noise, np.float64) ** 2, len(RADII)))
        y = np.asarray(delta, np.float64).T.ravel()
        mean = self.mean + KA @ np.linalg.solve(S, y - A @ self.mean)
        return mean, K - KA @ np.linalg.solve(S, KA.T)

    def corner_sd(self, cov):
        """The posterior standard deviation of the corner's correction at every grid point."""
        j = RADII.index(1.0)
        return np.sqrt(np.maximum(np.diag(cov)[j * GRID:(j + 1) * GRID], 0))


@functools.cache
def _shipped():
    from importlib import resources
    return Prior.load(Path(str(resources.files("zoomcorr").joinpath("data", PRIOR_NAME))))


class Uncertainty:
    """The prior conditioned on a calibration's samples over its law's range, and the law's band.

    The band at a focal length is ``alpha`` posterior standard deviations of
    the corner's correction, plus ``beta`` times the law's distance there from
    the posterior mean (where the data and the prior disagree, the law is less
    sure), plus ``gamma`` times its distance from the smooth form through the samples (where the
    samples bend, interpolants part), plus ``floor``: four constants of the prior for the law's count
    of samples (:meth:`Prior.constants`).

    Parameters
    ----------
    x : array_like
        The samples' law variable (mm, sensor widths, or zoom positions).
    k1, k2 : array_like
        Their coefficients (px^-2, px^-4) at ``frame_size``.
    noise_px : array_like or None
        Each sample's own uncertainty (px at its frame, e.g. the estimate's
        border standard deviation); at least SAMPLE_NOISE_PX.
    frame_size : (int, int)
    span : (float, float)
        The law's range in its variable.
    law : ZoomLaw, optional
        The law the band is for (without it, the band has no disagreement term).
    inverse : bool
        Positions in 1/x (focal lengths, sensor widths) or in x (zoom positions).
    prior : Prior, optional
        The package's by default.
    """

    def __init__(self, x, k1, k2, noise_px, frame_size, span, law=None, inverse=True, prior=None):
        self.prior = prior or Prior.load()
        self.frame_size, self.span, self.inverse = tuple(frame_size), tuple(map(float, span)), inverse
        self.R = half_diagonal(frame_size)
        self.x = np.asarray(x, np.float64)
        delta = corrections(np.asarray(k1, np.float64), np.asarray(k2, np.float64), frame_size)
        self.scale = max(float(np.max(np.abs(delta))), 1e-4)
        noise = np.array([SAMPLE_NOISE_PX if v is None or not math.isfinite(v) else max(v, SAMPLE_NOISE_PX)
                          for v in (noise_px if noise_px is not None else [None] * len(self.x))])
        self.u = position(self.x, *self.span, inverse)
        self.noise = noise / self.R / self.scale
        self.mean, self.cov = self.prior.posterior(self.u, delta / self.scale, self.noise)
        self.grid_x = variable(np.linspace(0, 1, GRID), *self.span, inverse)
        self.sd_px = self.sd(self.cov)
        self.disagreement_px, self.departure_px = np.zeros(GRID), np.zeros(GRID)
        if law is not None:
            mean = self.mean.reshape(len(RADII), GRID).T * self.scale
            smooth = smooth_form(self.x, k1, k2, inverse)
            for i, xg in enumerate(self.grid_x):
                m = law.held(xg)
                k1m, k2m = coefficients(mean[i], frame_size)
                self.disagreement_px[i] = law_error(m.k1, m.k2, k1m, k2m, frame_size)
                self.departure_px[i] = law_error(m.k1, m.k2, *smooth(xg), frame_size)

    def sd(self, cov):
        """One posterior standard deviation of the corner's correction on the grid, px."""
        return self.prior.corner_sd(cov) * self.scale * self.R

    def band_px(self, cov=None):
        """The band on the grid (px); with ``cov``, after the samples that leave that covariance (the
        disagreement and the departure shrink as the standard deviation does). The constants are those
        of the calibration's own count of samples, also after more: so that a sample never widens the band
        (the next count's constants would weigh the terms otherwise, and a second suggested shot
        could then seem to undo the first)."""
        alpha, beta, gamma, floor = self.prior.constants(len(self.x))
        sd = self.sd_px if cov is None else self.sd(cov)
        shrink = sd / np.maximum(self.sd_px, 1e-12)
        return band_value((alpha, beta, gamma, floor * self.R), sd, self.disagreement_px * shrink,
                          self.departure_px * shrink)

    def _on_grid(self, px):
        return ErrorBand(self.grid_x, px, self.frame_size, "1/f" if self.inverse else "f")

    def band(self):
        return self._on_grid(self.band_px())

    def terms(self, x):
        """(standard deviation, disagreement, departure) px at the law variable ``x``: the band's three
        variable terms."""
        return tuple(self._on_grid(v).at(x) for v in (self.sd_px, self.disagreement_px, self.departure_px))

    def after(self, x, cov=None):
        """The covariance after one more sample at the law variable ``x`` (of the samples' median noise),
        from ``cov`` (the posterior's by default)."""
        cov = self.cov if cov is None else cov
        A = observation([position(x, *self.span, self.inverse)])
        CA = cov @ A.T
        noise = float(np.median(self.noise))
        return cov - CA @ np.linalg.solve(A @ CA + noise ** 2 * np.eye(len(A)), CA.T)

    def best_next(self, xs, cov=None):
        """Of the law-variable values ``xs``, the index of the one whose sample would shrink the band
        most, the worst band (px) it leaves and the covariance.

        "Most": the smallest 4-norm of the band over the grid, which is led by the worst value but
        does not trade a wide region for a hair off two equal peaks (as the worst value alone would).
        """
        best = None
        for i, x in enumerate(xs):
            new = self.after(x, cov)
            band = self.band_px(new)
            score = float(np.mean(band ** 4))
            if best is None or score < best[0]:
                best = (score, i, float(np.max(band)), new)
        return best[1:]

    def suggest(self, count=2):
        """The next ``count`` law-variable values to calibrate at, each with the worst band (px) it would
        leave: greedily, the grid point whose sample shrinks the band most (:meth:`best_next`; not one
        within half a grid step of a sample or an earlier suggestion)."""
        cov, taken, out = None, list(self.u), []
        grid = np.linspace(0, 1, GRID)
        for _ in range(int(count)):
            free = [u for u in grid if min(abs(u - t) for t in taken) >= 0.5 / (GRID - 1)]
            if not free:
                break
            xs = variable(np.array(free), *self.span, self.inverse)
            i, worst, cov = self.best_next(xs, cov)
            taken.append(free[i])
            out.append((float(xs[i]), worst))
        return out


def uncertainty_of(calibration, prior=None):
    """The :class:`Uncertainty` of a calibration's law from its confident samples."""
    law = calibration.law
    good = [s for s in calibration.samples if s.get("confident")]
    key = law.key
    return Uncertainty([to_law(key, s[key]) for s in good], [s["k1"] for s in good],
                       [s.get("k2", 0.0) for s in good], [s.get("border_std_px") for s in good],
                       calibration.frame_size, law.focal_range_mm, law, key != "zoom", prior)


#: Two samples take the prior's shape between them (:func:`prior_law`) where the longer is at least this
#: many times the shorter. On lensfun's lenses with >= 6 focal lengths, given their two ends (each lens's
#: prior learned without it), the prior's shape came closer than a line in 1/f for ranges of 3x and
#: more (perf/lensfun_bench.py's two_given_split: 3-5x 0.80 / 2.81 px against 1.28 / 3.97, 8x and more
#: 1.96 / 5.44 against 3.68 / 8.84), not below (under 3x, against the converted profiles: 0.82 / 2.50
#: against 0.74 / 2.17); and two inner focal lengths less than 2x apart, likely a part of a range, did
#: better by the line too.
PRIOR_LAW_MIN_SPAN = 3.0


def prior_law(x, k1, k2, frame_size, prior=None):
    """k1 and k2 curves through the prior's posterior mean given samples at both ends of the range (two
    samples, in the law variable ``x``, which runs as 1/x: focal lengths or sensor widths): the shape real
    zoom lenses take between their ends, where a line in 1/x knows none. Each sample is kept exactly.
    Samples without k2 give a k1 curve (the corner's correction) and k2 = 0; with k2, the correction
    at both radii (:class:`CorrectionSpline`). Returns (k1 curve, k2 curve)."""
    x = np.asarray(x, np.float64)
    k1, k2 = np.asarray(k1, np.float64), np.asarray(k2, np.float64)
    span = (float(x.min()), float(x.max()))
    unc = Uncertainty(x, k1, k2, None, frame_size, span, prior=prior)
    radii = correction_radii(frame_size)
    mean = unc.mean.reshape(len(RADII), GRID) * (unc.scale * unc.R)      # px, radius by radius
    ends = corrections_of(k1, k2, radii)
    mean[:, 0], mean[:, -1] = ends[np.argmin(x)], ends[np.argmax(x)]
    grid = tuple(float(v) for v in unc.grid_x)
    if not np.any(k2):
        r, c = radii[RADII.index(1.0)], mean[RADII.index(1.0)]
        return Spline(grid, tuple(float(v) for v in (r / (r + c) - 1) / (r * r))), ZERO
    data = (grid, tuple(map(float, radii)), tuple(tuple(float(v) for v in row) for row in mean))
    return CorrectionSpline(*data, "k1"), CorrectionSpline(*data, "k2")


# --- building the prior from lensfun's database ---------------------------------------------------

def lensfun_zoom_lenses(db=None, progress=False):
    """(group, focal lengths, k1, k2, lensfun entry) of every rectilinear lensfun lens with >= 3 focal
    lengths, converted at REFERENCE_FRAME (the importer's "best": k2 where it fits better). ``group``:
    (maker, model) lower-cased, so that one lens in several mounts or crops is one group."""
    from .importers import lens_models, lensfun_lenses

    out = []
    lenses = lensfun_lenses(db)
    for n, lens in enumerate(lenses):
        dist = lens["distortion"]
        if len(dist) < 3 or lens["type"] != "rectilinear":
            continue
        try:
            models = [m for _, m, _, _ in lens_models(dist, *REFERENCE_FRAME, "best")]
        except InputError:
            continue
        out.append((lens_group(lens), np.array(list(dist), np.float64), np.array([m.k1 for m in models]),
                    np.array([m.k2 for m in models]), lens))
        if progress and n % 50 == 0:
            print(f"  {n}/{len(lenses)} lensfun entries read", file=sys.stderr, flush=True)
    return out


def lens_group(lens):
    """A lensfun lens's (maker, model), lower-cased and with single spaces: one lens in several mounts or
    crops is one group, never split between the prior and the lens it judges."""
    return lens["maker"].lower(), re.sub(r"\s+", " ", lens["model"].lower())


#: Lenses with at least this many focal lengths shape the prior (a curve needs its interior).
MIN_PRIOR_SAMPLES = 5


def learn_prior(lenses, exclude=frozenset(), **kw):
    """:meth:`Prior.learn` from :func:`lensfun_zoom_lenses`'s lenses, leaving out the groups ``exclude``."""
    return Prior.learn([lens_curve(f, k1, k2, REFERENCE_FRAME) for g, f, k1, k2, _ in lenses
                        if len(f) >= MIN_PRIOR_SAMPLES and g not in exclude], **kw)


def folds(lenses, n=10):
    """Lens groups split into ``n`` folds (sorted, round robin): a lens is never in the prior that judges it."""
    groups = sorted({g for g, *_ in lenses})
    return [set(groups[i::n]) for i in range(n)]


def sparse_pick(f, n):
    """Indices of ``n`` of the sorted focal lengths ``f``: both ends and those nearest a geometric
    spacing between them (for three: the widest, the longest and the nearest their geometric mean)."""
    idx = []
    for t in np.geomspace(f[0], f[-1], n):
        idx.append(next(i for i in np.argsort(np.abs(np.log(f / t)), kind="stable") if i not in idx))
    return sorted(idx)


#: The sample counts the held-out protocol gives a law ("N given"), besides "all but one".
SPARSE_COUNTS = (2, 3, 4, 5)
CASES = tuple(str(c) for c in SPARSE_COUNTS) + ("all but one",)


def cases_of(f):
    """(case, kept mask, left-out indices) for a lens's sorted focal lengths ``f``: every interior one
    left out in turn ("all but one", lenses with >= 5), and for lenses with >= 6, SPARSE_COUNTS of them
    given (:func:`sparse_pick`) and the interior rest predicted."""
    n = len(f)
    if n >= 5:
        for i in range(1, n - 1):
            yield "all but one", np.arange(n) != i, [i]
    if n >= 6:
        for count in SPARSE_COUNTS:
            keep = np.zeros(n, bool)
            keep[sparse_pick(f, count)] = True
            yield str(count), keep, [i for i in range(1, n - 1) if not keep[i]]


def law_error(k1, k2, k1_true, k2_true, frame_size):
    """Largest difference (px) between the radii two models correct the frame's radii to, up to a
    uniform scale (which straightens or bends no line)."""
    from .importers import frame_radii

    rd = frame_radii(*frame_size)
    a, b = rd / (1 + k1 * rd ** 2 + k2 * rd ** 4), rd / (1 + k1_true * rd ** 2 + k2_true * rd ** 4)
    if not (np.all(np.isfinite(a)) and np.all(a >= 0)):
        return math.inf
    return radius_difference(a, b)


def cross_validate(lenses, prior_of, cases=CASES):
    """Held-out errors of the default law (``fit_zoom_law``) and the band's terms, lens by lens.

    ``lenses``: :func:`lensfun_zoom_lenses`'s tuples; ``prior_of(group)``: the prior that may judge a lens
    of that group (learned without it), also the one its two-sample laws take their shape from. Returns rows (case, error, standard deviation, disagreement,
    departure), px at REFERENCE_FRAME: the band there is :func:`band_value` of the last three.
    """
    from .zoomfit import fit_zoom_law

    rows = []
    for g, f, k1, k2, _ in lenses:
        order = np.argsort(f)
        f, k1, k2 = f[order], k1[order], k2[order]
        prior = None
        for case, keep, left_out in cases_of(f):
            if case not in cases or not left_out:
                continue
            prior = prior or prior_of(g)
            c = np.zeros(int(keep.sum()))
            law = fit_zoom_law(f[keep], k1[keep], c, c, k2=k2[keep], frame_size=REFERENCE_FRAME, prior=prior)
            unc = Uncertainty(f[keep], k1[keep], k2[keep], None, REFERENCE_FRAME, law.focal_range_mm, law,
                              prior=prior)
            for i in left_out:
                m = law.at(f[i])
                rows.append((case, law_error(m.k1, m.k2, k1[i], k2[i], REFERENCE_FRAME), *unc.terms(f[i])))
    return rows


#: The share of held-out focal lengths whose true error the band must hold.
COVERAGE = 0.9


#: The grids calibrate_band searches: alpha's (the smallest that covers is taken), beta's and gamma's,
#: the floor's (px).
ALPHAS = np.geomspace(0.05, 20, 121)
WEIGHTS = np.concatenate([[0.0], np.geomspace(0.1, 10, 25)])
FLOORS = np.arange(0.0, 0.51, 0.025)


def calibrate_band(rows):
    """Per case, (alpha, beta, gamma, floor px) of the band from :func:`cross_validate`'s rows: at least
    COVERAGE of the case's held-out focal lengths covered, and the band as tight as that allows (its
    smallest median ratio to the true error). A law knows how many samples it has, so each count has
    its own constants: one set for all of them left the band 4x the error where 3x does. A row whose
    band terms are not finite (a degenerate held-out law) is left out."""
    out = {}
    for case in sorted({r[0] for r in rows}):
        e, sd, dis, dep = np.array([r[1:] for r in rows if r[0] == case and np.isfinite(r[2:]).all()]).T
        k = math.ceil(COVERAGE * len(e))     # the rows the band must hold
        best = None
        for floor, beta, gamma in itertools.product(FLOORS, WEIGHTS, WEIGHTS):
            rest = band_value((0.0, beta, gamma, floor), sd, dis, dep)
            # the smallest alpha on the grid that covers k rows: larger ones only widen the band
            need = np.sort((e - rest) / np.maximum(sd, 1e-12))[k - 1]
            j = int(np.searchsorted(ALPHAS, need))
            while j < len(ALPHAS) and np.sum(e <= ALPHAS[j] * sd + rest) < k:   # rounding at the edge
                j += 1
            if j == len(ALPHAS):
                continue
            ratio = float(np.median((ALPHAS[j] * sd + rest) / np.maximum(e, 1e-3)))
            if best is None or ratio < best[0]:
                best = (ratio, float(ALPHAS[j]), float(beta), float(gamma), float(floor))
        if best is None:
            raise InputError(f"no band calibration reaches the coverage for case {case}")
        out[case] = best[1:]
    return out


def band_summary(rows):
    """Per case: the band's coverage and its median ratio to the true error."""
    out = {}
    for case in CASES:
        pairs = [(e, b) for c, e, b in rows if c == case and np.isfinite(b)]
        if pairs:
            e, b = np.array(pairs).T
            out[case] = {"coverage": float(np.mean(e <= b)), "median_band_over_error":
                         float(np.median(b / np.maximum(e, 1e-3))), "median_error_px": float(np.median(e)),
                         "p90_error_px": float(np.percentile(e, 90)), "cases": len(e)}
    return out


def main(argv=None):
    """Build zoomcorr/data/zoom_prior.json from lensfun's database."""
    from ..host.imageio import output_file

    ap = argparse.ArgumentParser(description="Build the zoom-law prior from lensfun's database "
                                 "(run in the repository's root).")
    ap.add_argument("--db", help="lensfun XML file or folder (default: the system's)")
    ap.add_argument("-o", "--output", default=f"zoomcorr/data/{PRIOR_NAME}",
                    help="the prior file (default: %(default)s)")
    ap.add_argument("--cache", metavar="PICKLE", help="keep the converted lenses in this file, and read them "
                    "from it when it exists (the conversion takes minutes)")
    args = ap.parse_args(argv)
    if args.cache and Path(args.cache).exists():
        import pickle
        lenses = pickle.loads(Path(args.cache).read_bytes())
    else:
        lenses = lensfun_zoom_lenses(args.db, progress=True)
        if args.cache:
            import pickle
            Path(args.cache).write_bytes(pickle.dumps([lens[:4] + (None,) for lens in lenses]))
    parts = folds(lenses)
    fold_of = {g: i for i, part in enumerate(parts) for g in part}
    priors = {}

    def prior_of(g):
        i = fold_of[g]
        if i not in priors:
            priors[i] = learn_prior(lenses, parts[i])
        return priors[i]

    rows = cross_validate(lenses, prior_of)
    constants = calibrate_band(rows)
    R = half_diagonal(REFERENCE_FRAME)
    scaled = [(c, e, band_value(constants[c], *terms)) for c, e, *terms in rows]
    import importlib.metadata
    prior = learn_prior(lenses, bands={c: (a, b, g, fl / R) for c, (a, b, g, fl) in constants.items()})
    prior.source = (f"lensfun database (CC BY-SA 3.0): {prior.lenses} rectilinear zoom lenses with >= "
                    f"{MIN_PRIOR_SAMPLES} focal lengths shape it, of {len(lenses)} with >= 3 read; built by "
                    f"python -m zoomcorr.calib.zoomprior, zoomcorr {importlib.metadata.version('zoomcorr')}")
    d = prior.to_dict()
    d["validation"] = {"protocol": "10 folds by (maker, model); the default law (fit_zoom_law, kind auto); "
                                   "error and band px at 720x576",
                       "constants": {c: {"alpha": a, "beta": b, "gamma": g, "floor_px": fl}
                                     for c, (a, b, g, fl) in constants.items()},
                       "cases": band_summary(scaled)}
    with output_file(args.output, suffixes=(".json",)) as tmp:
        Path(tmp).write_text(json.dumps(d, separators=(",", ":")) + "\n")
    print(json.dumps(d["validation"], indent=1))
    print(f"{args.output}: prior of {prior.lenses} lenses, {prior.factor.shape[1]} directions")
    return 0


if __name__ == "__main__":
    sys.exit(main())
