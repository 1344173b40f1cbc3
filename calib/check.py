"""Does a calibration still hold? Scene lines of a flight, pooled over many frames per zoom band.

A flight holds hundreds of frames at each zoom, and a scene with buildings,
roads and field edges holds straight lines in most of them. For each sampled
frame the edge points are grouped into lines under the calibration's model
at the frame's zoom (no search: the calibration is the starting point) and
mapped to undistorted coordinates by it. Pooled over the frames of a band of
zoom, those points give one plumb-line fit
(:func:`~zoomcorr.calib.linefit.fit_lines`) of the *residual* distortion left
after the calibration's correction: k1 with the centre at the frame's centre,
the centre freed where the data determine it, k2 where it pays. The residual
is the largest difference it makes to the correction over the frame (px, up
to a uniform scale and shift: :func:`~zoomcorr.calib.metrics.model_difference`).

The frames' views measure the same residual without asking for straight
lines (:mod:`zoomcorr.calib.views`: frames of a band tracked in pairs, no
homography maps one view onto another under a wrong correction); where they
decide, the band's residual is theirs, the lines' otherwise.

Per band the verdict is ``ok`` (confident and at most DRIFT_PX), ``drift``
(confident and over it) or ``not enough lines``. The residual's uncertainty is
the larger of the fit's own and a jackknife over the band's frames; a band is
confident with enough frames and lines of several orientations, and a
residual known to MAX_RESIDUAL_STD_PX or clear of DRIFT_PX by two standard
deviations. :func:`refined` folds the
confident bands into a new law.
"""

from __future__ import annotations

import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ..host.errors import DomainError, InputError
from ..host.model import DivisionModel
from ..host.zoomkey import describe_range, from_law, spread, to_law
from .confidence import _orientation_spread_deg
from .edges import detect_edges, to_frame_px
from .linefit import fit_lines
from .metrics import after_difference, model_difference
from .observe import _reduced
from .refine import group_points
from .search import DEFAULT_CONFIG
from .views import (CENTRE_MIN_PX, CENTRE_T2, JACKKNIFE_GROUPS, CentreFit, corrected_at, features, flight_views,
                    jackknife_std, track_pairs)

#: A confident band whose residual exceeds this (px at the frames' size) has drifted.
DRIFT_PX = 0.4
# The residual's uncertainty also comes from a jackknife over JACKKNIFE_GROUPS groups of the band's frames
# (the views' number: one for both measures).
#: A band is confident with at least MIN_LINES pooled lines of MIN_SPREAD_DEG orientation spread,
#: from MIN_FRAMES frames (enough for the jackknife), and a residual known to MAX_RESIDUAL_STD_PX
#: (one standard deviation).
MIN_LINES, MIN_SPREAD_DEG, MIN_FRAMES, MAX_RESIDUAL_STD_PX = 12, 30.0, 2 * JACKKNIFE_GROUPS, 0.15
#: The residual is fitted as k1 alone (its centre freed where the data determine it): a second
#: coefficient fitted to a small residual mostly fits the edge detector's noise.
RESIDUAL_K2 = False
#: Frames whose thumbnail differs from the last kept one by less than this (grey levels) are skipped.
DUPLICATE_GREY = 1.0
#: A frame needs this many lines to count.
MIN_FRAME_LINES = 2


@dataclass
class FrameLines:
    """One frame's edge points on lines, undistorted by the calibration, and where it was taken."""

    index: int
    x: float                 # the law's variable (mm for a millimetre law)
    points: np.ndarray       # (N, 2) undistorted px of the frame
    groups: np.ndarray       # (N,) line of each point
    lines: int
    shown: np.ndarray = None  # (N, 2) the same points as the frame shows them
    features: object = None   # the frame's :class:`~zoomcorr.calib.views.Features`, where views are measured
    matches: list = field(default_factory=list, repr=False)  # (other FrameLines, points here, there)


def frame_edges(image):
    """A frame's edge points (found on the frame reduced as the estimate reduces it) and the factors
    (sx, sy) from their px to the frame's."""
    image = np.asarray(image)
    small, _ = _reduced(image)
    edges = detect_edges(small)
    h, w = edges.shape
    return edges, (image.shape[1] / w, image.shape[0] / h)


def edge_lines(edges, scale, model, index=0, x=0.0, config=DEFAULT_CONFIG, raw=False):
    """:class:`FrameLines` of a frame's ``edges`` (:func:`frame_edges`) grouped into lines under ``model``:
    undistorted by it, or (``raw``) as the frame shows them."""
    sx, sy = scale
    if len(edges) < 50:
        return FrameLines(index, x, np.zeros((0, 2)), np.zeros(0, int), 0)
    groups = group_points(edges, model.scaled(1 / sx, 1 / sy), config)
    sel = groups >= 0
    pts = to_frame_px(edges.points[sel], sx, sy)
    grp = np.unique(groups[sel], return_inverse=True)[1].ravel() if sel.any() else np.zeros(0, int)
    out = model.undistort_points(pts) if len(pts) and not raw else pts
    return FrameLines(index, x, out, grp, int(grp.max()) + 1 if len(grp) else 0, pts)


def frame_lines(image, model, index=0, x=0.0, config=DEFAULT_CONFIG):
    """The edge points of ``image`` on lines under ``model`` (its calibration at the frame's zoom), and its
    features."""
    found = edge_lines(*frame_edges(image), model, index, x, config)
    found.features = features(image)
    return found


def pooled(frames):
    """All frames' points as one set, each frame's lines their own groups."""
    pts, grp, off = [], [], 0
    for fl in frames:
        if fl.lines:
            pts.append(fl.points)
            grp.append(fl.groups + off)
            off += fl.lines
    if not pts:
        return np.zeros((0, 2)), np.zeros(0, int)
    return np.concatenate(pts), np.concatenate(grp)


@dataclass
class Band:
    """One band of zoom: what was measured there and the verdict."""

    x_range: tuple           # the law's variable, low to high
    key: str
    frames: int = 0
    lines: int = 0
    residual_px: float = math.nan
    residual_std_px: float = math.nan
    confident: bool = False
    verdict: str = "not enough lines"
    residual: DivisionModel = None
    x_median: float = math.nan
    reasons: list = field(default_factory=list)
    used: list = field(default_factory=list, repr=False)    # the FrameLines measured
    measured_by: str = None   # "views" or "lines": which measure the verdict is from
    lines_px: tuple = (math.nan, math.nan)     # the lines' residual and its standard deviation
    views: object = None      # the views' :class:`~zoomcorr.calib.views.ViewFit`

    def to_dict(self):
        lo, hi = sorted(from_law(self.key, v) for v in self.x_range)
        v = self.views
        return {self.key: [round(lo, 4), round(hi, 4)], "frames": self.frames, "lines": self.lines,
                "residual_px": _rounded(self.residual_px), "residual_std_px": _rounded(self.residual_std_px),
                "confident": self.confident, "verdict": self.verdict, "measured_by": self.measured_by,
                "lines_residual_px": _rounded(self.lines_px[0]), "lines_residual_std_px": _rounded(self.lines_px[1]),
                "view_pairs": v.pairs if v else 0, "views_residual_px": _rounded(v.residual_px if v else math.nan),
                "views_residual_std_px": _rounded(v.residual_std_px if v else math.nan), "reasons": list(self.reasons)}


def _rounded(v, digits=4):
    return round(float(v), digits) if v is not None and math.isfinite(v) else None


def line_reasons(band, pts, grp):
    """Why the pooled lines ``pts``, ``grp`` of ``band`` (its frames and lines counted) are too few to
    measure by: frames, lines, their orientations; none where they are enough."""
    reasons = []
    if band.frames < MIN_FRAMES:
        reasons.append(f"{band.frames} frames with lines (need {MIN_FRAMES})")
    if band.lines < MIN_LINES:
        reasons.append(f"{band.lines} lines (need {MIN_LINES})")
    if not reasons:
        spread = _orientation_spread_deg(pts, grp)
        if spread < MIN_SPREAD_DEG:
            reasons.append(f"lines of one orientation only ({spread:.0f} deg spread, need {MIN_SPREAD_DEG:g})")
    return reasons


def measure_band(band, frames, shape, model_at, centre="auto", drift_px=DRIFT_PX, views=None):
    """Fill ``band`` from its frames: the views' residual (``views``, the band's
    :class:`~zoomcorr.calib.views.ViewFit`, or None) where it is decided, else the lines' pooled residual
    fit; its confidence and verdict.

    ``model_at(x)``: the calibration's model of the frames at the law variable ``x``; the residual is
    measured after the model at the band's median. The views see the lens's bend against the other
    frames and the lines against straightness, which a scene's curved edges mislead: where both
    decide, the views'. A band is measured only where its lines are enough to count (frames, lines,
    orientations): a scene without lines (an open field, water) is not one to judge a lens by.
    """
    h, w = shape
    used = [f for f in frames if f.lines >= MIN_FRAME_LINES]
    band.used = used
    band.frames = len(used)
    pts, grp = pooled(used)
    band.lines = int(grp.max()) + 1 if len(grp) else 0
    band.x_median = float(np.median([f.x for f in (used or frames)])) if frames else math.nan
    reasons = line_reasons(band, pts, grp)
    if not reasons:
        c0 = DivisionModel(0.0, (w - 1) / 2, (h - 1) / 2)
        ref = residual_fit(pts, grp, (h, w), c0, centre).refinement
        base = model_at(band.x_median)
        band.residual = ref.model
        res = after_difference(ref.model, base, w, h)
        band.views = views
        why_not = [] if views is None else [views.reason] if views.reason else \
            _undecided(views.residual_px, views.residual_std_px, drift_px)
        if views is not None and not why_not:
            # decided by the views: the lines' own uncertainty (the fit's; their jackknife is not needed)
            band.lines_px = (res, float(ref.corner_std))
            band.measured_by, band.residual_px, band.residual_std_px = \
                "views", views.residual_px, views.residual_std_px
            reasons = []
        else:
            band.lines_px = (res, max(float(ref.corner_std), _jackknife_std(used, (h, w), c0, base, res)))
            band.measured_by, (band.residual_px, band.residual_std_px) = "lines", band.lines_px
            reasons = _undecided(*band.lines_px, drift_px)
            if reasons:
                reasons += [f"views: {r}" for r in why_not]
    band.reasons = reasons
    band.confident = not reasons
    band.verdict = ("drift" if band.residual_px > drift_px else "ok") if band.confident else "not enough lines"
    return band


def _undecided(res, sd, drift_px):
    """Why a residual ``res`` +- ``sd`` decides nothing: neither known to MAX_RESIDUAL_STD_PX nor clear of
    ``drift_px`` by two standard deviations; none where it decides."""
    if sd <= MAX_RESIDUAL_STD_PX or abs(res - drift_px) > 2 * sd:
        return []
    return [f"residual uncertain ({res:.2f} +- {sd:.2f} px: neither known to {MAX_RESIDUAL_STD_PX} px nor "
            f"clear of {drift_px:g} px by two standard deviations)"]


#: Lines whose RMS straightness residual under the first fit exceeds this many times the median line's
#: (and 0.25 px) are left out of the second: a curve grouped as a line (a kerb, a shadow, two edges
#: merged where lines cross) would pull the fit.
LINE_OUTLIER_FACTOR = 3.0


def bent_lines(r, grp):
    """Per line, whether the straightness residuals ``r`` of its points leave it bent (RMS over
    LINE_OUTLIER_FACTOR times the median line's and 0.25 px); None where leaving them out would leave
    under MIN_LINES lines, or none is bent."""
    n = int(grp.max()) + 1 if len(grp) else 0
    rms = np.sqrt(np.bincount(grp, r * r, minlength=n) / np.maximum(np.bincount(grp, minlength=n), 1))
    bad = rms > max(LINE_OUTLIER_FACTOR * float(np.median(rms)), 0.25)
    return bad if bad.any() and (~bad).sum() >= MIN_LINES else None


def residual_fit(pts, grp, shape, c0, centre="auto"):
    """The pooled residual fit, refitted without the lines the first fit leaves bent."""
    from .refine import straightness_residuals

    fit = fit_lines(pts, grp, shape, c0, centre=centre, k2=RESIDUAL_K2)
    n = int(grp.max()) + 1 if len(grp) else 0
    bad = bent_lines(straightness_residuals(pts, grp, fit.refinement.model, n), grp)
    if bad is None:
        return fit
    keep = ~bad[grp]
    g = np.unique(grp[keep], return_inverse=True)[1].ravel()
    return fit_lines(pts[keep], g, shape, fit.refinement.model, centre=centre, k2=RESIDUAL_K2)


#: The flight's correction of the calibration is a factor on its k1 and one on its k2 at each band's
#: median zoom (linear between them, held beyond), each near 1 (a prior's standard deviation
#: FACTOR_STD) and close to its neighbour's (FACTOR_STEP_STD): a band where k1 is near zero, and so
#: says little of its factor, follows its neighbours.
FACTOR_STD, FACTOR_STEP_STD = 1.0, 0.01
#: Terms added to k1 and k2 instead (``additive``): each within ADD_STD_PX of none and ADD_STEP_STD_PX of
#: its neighbour's, in px of the correction at the frame's half-diagonal.
ADD_STD_PX, ADD_STEP_STD_PX = 20.0, 2.0
#: The joint fit of the factors uses about this many of the bands' points (each line thinned alike).
FACTOR_FIT_POINTS = 30000


def flight_factors(bands, model_at, shape, iterations=20, huber=3.0, nodes=None, additive=False):
    """The factors by which the calibration's k1 and k2 are off at each band's median zoom, fitted to
    the lines of all the bands' frames at once: (medians, k1 factors, k2 factors). ``nodes``: where
    the factors are fitted instead of the bands' medians. ``additive``: what is to be added to k1 and
    k2 there instead of factors (a calibration whose k1 crosses zero, which no factor moves: a law
    first drawn through the flight's own bands).

    Each frame's points are taken as the frame showed them (those its lines were found as, or its
    points distorted again by ``model_at`` its zoom); the fitted law is the calibration's, its k1 and
    k2 multiplied by factors (or added to) interpolated linearly in the zoom between the nodes, held
    beyond them, its centre kept. A lens copy, a refocus or a
    changed optic keeps the calibration's shape along the zoom where a few band samples could not:
    between the medians the factors, not the coefficients, are interpolated. The lines that fit leaves
    bent (LINE_OUTLIER_FACTOR, as the check's own fit) are left out of a second. (Freed, the centre
    also takes up whatever bends in the scene itself: on the benchmark's photos that cost more than it
    gained where the centre had moved.)"""
    from .refine import Straightness, _steps, _thinned_per_group

    nodes = np.array([b.x_median for b in bands]) if nodes is None else np.asarray(nodes, float)
    frames = [f for b in bands for f in b.used]
    pts, grp, k1, k2, xc, yc, wts, off = [], [], [], [], [], [], [], 0
    eye = np.eye(len(nodes))
    for f in frames:
        m = model_at(f.x)
        p = f.shown if f.shown is not None else m.distort_points(f.points, invalid="nan")
        ok = np.all(np.isfinite(p), axis=1)
        pts.append(p[ok])
        grp.append(f.groups[ok] + off)
        off += f.lines
        n = int(ok.sum())
        for arr, v in ((k1, m.k1), (k2, m.k2), (xc, m.xc), (yc, m.yc)):
            arr.append(np.full(n, v))
        wts.append(np.tile([np.interp(f.x, nodes, e) for e in eye], (n, 1)))
    pts, k1, k2, xc, yc, wts = (np.concatenate(a) for a in (pts, k1, k2, xc, yc, wts))
    grp = np.unique(np.concatenate(grp), return_inverse=True)[1].ravel()
    n_groups = int(grp.max()) + 1
    thin = max(1, -(-len(grp) // FACTOR_FIT_POINTS))
    keep = _thinned_per_group(np.arange(len(grp)), grp, n_groups, thin)
    grp = np.unique(grp[keep], return_inverse=True)[1].ravel()
    pts, k1, k2, xc, yc, wts = (a[keep] for a in (pts, k1, k2, xc, yc, wts))
    nb, with_k2 = len(nodes), bool(np.any(k2 != 0))
    npar = 2 * nb if with_k2 else nb

    # the prior, linear in the parameters: neighbours' differences and each one's distance from none;
    # added terms are fitted in px at the frame's half-diagonal (k1 r^3, k2 r^5)
    step_std, std = (ADD_STEP_STD_PX, ADD_STD_PX) if additive else (FACTOR_STEP_STD, FACTOR_STD)
    step = np.diff(np.eye(nb), axis=0) / step_std
    P = np.vstack([np.kron(np.eye(npar // nb), step), np.eye(npar) / std])
    r2 = (shape[0] / 2) ** 2 + (shape[1] / 2) ** 2
    unit1, unit2 = r2 ** -1.5, r2 ** -2.5

    def solve(sel, theta):
        """The factors fitted to the points ``sel`` from ``theta``; and their residuals (px)."""
        g = np.unique(grp[sel], return_inverse=True)[1].ravel()
        plan = Straightness(pts[sel], g, int(g.max()) + 1)
        p1, p2, cx, cy, wt = k1[sel], k2[sel], xc[sel], yc[sel], wts[sel]

        def data(t):
            a, b = wt @ t[:nb], wt @ t[nb:] if with_k2 else 0.0
            if additive:
                return plan.at(p1 + unit1 * a, p2 + unit2 * b, cx, cy)
            return plan.at(p1 * (1 + a), p2 * (1 + b), cx, cy)

        r = data(theta)
        sigma = max(1.4826 * float(np.median(np.abs(r))), 1e-3)
        lam = 1e-3
        for _ in range(iterations):
            wgt = np.where(np.abs(r) <= huber * sigma, 1.0, huber * sigma / np.maximum(np.abs(r), 1e-12)) / sigma ** 2
            pr = P @ theta
            cost = float(np.sum(wgt * r * r) + pr @ pr)
            steps = _steps(theta)
            J = np.column_stack([(data(theta + s * e) - r) / s for s, e in zip(steps, np.eye(npar))])
            A, gr = J.T @ (wgt[:, None] * J) + P.T @ P, J.T @ (wgt * r) + P.T @ pr
            while lam < 1e12:
                t_new = theta - np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), gr)
                try:
                    r_new = data(t_new)
                except DomainError:            # beyond a model's pole: a shorter step
                    lam *= 10
                    continue
                pn = P @ t_new
                c_new = float(np.sum(wgt * r_new * r_new) + pn @ pn)
                if c_new < cost:
                    break
                lam *= 10
            else:
                break
            done = cost - c_new < 1e-10 * cost
            theta, r, lam = t_new, r_new, max(lam / 10, 1e-9)
            if done:
                break
        return theta, r

    theta, r = solve(np.ones(len(grp), bool), np.zeros(npar))
    bad = bent_lines(r, grp)                   # then again without them, as the check's own fit
    if bad is not None:
        theta, _ = solve(~bad[grp], theta)
    t1, t2 = theta[:nb], theta[nb:] if with_k2 else np.zeros(nb)
    return (nodes, unit1 * t1, unit2 * t2) if additive else (nodes, 1 + t1, 1 + t2)


def _jackknife_std(frames, shape, c0, base, full, groups=JACKKNIFE_GROUPS):
    """Standard deviation of the residual (px) by the jackknife over groups of frames (every k-th frame
    left out in turn): the frame-to-frame scatter, which the fit's own covariance (its points taken as
    independent) understates."""
    h, w = shape
    if len(frames) < 2 * groups:
        return 0.0
    vals = []
    for g in range(groups):
        pts, grp = pooled([f for i, f in enumerate(frames) if i % groups != g])
        if len(grp) == 0:
            continue
        m = residual_fit(pts, grp, shape, c0, centre="fixed").refinement.model
        # signed: the residual's k1 decides the side
        vals.append(np.sign(m.k1) * after_difference(m, base, w, h))
    return jackknife_std(vals) if len(vals) >= 2 else 0.0


def band_edges(xs, count):
    """``count`` bands over the sampled frames' zoom (geometric where the variable is positive)."""
    lo, hi = float(np.min(xs)), float(np.max(xs))
    if hi <= lo * (1 + 1e-9) or count < 2:
        return np.array([lo, hi])
    return spread(lo, hi, count + 1)


@dataclass
class FlightCheck:
    """The check of one flight (or several pooled)."""

    name: str
    key: str
    bands: list
    sampled: int = 0
    with_lines: int = 0
    duplicates: int = 0
    seconds: float = 0.0
    warnings: list = field(default_factory=list)
    lines_found: list = field(default_factory=list, repr=False)
    size: tuple = None
    centre: object = None     # the views' :class:`~zoomcorr.calib.views.CentreFit` of the flight

    @property
    def verdict(self):
        verdicts = {b.verdict for b in self.bands}
        return "drift" if "drift" in verdicts else "ok" if "ok" in verdicts else "unknown"

    def to_dict(self):
        return {"name": self.name, "bands": [b.to_dict() for b in self.bands], "verdict": self.verdict,
                "frames_sampled": self.sampled, "frames_with_lines": self.with_lines,
                "near_duplicates_skipped": self.duplicates, "seconds": round(self.seconds, 3),
                "frames_per_s": round(self.sampled / max(self.seconds, 1e-9), 2), "warnings": self.warnings,
                "centre": self.centre.to_dict() if self.centre is not None and self.centre.measured else None}


def _thumb(image):
    import cv2
    g = image if image.ndim == 2 else cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2GRAY)
    return cv2.resize(g, (64, 48), interpolation=cv2.INTER_AREA).astype(np.float32)


def sample_frames(src, calibration, focal, every=None, max_frames=240, counts=None):
    """Yield (image, law variable, index) of every ``every``-th frame of the open VideoSource ``src``
    (default: a step giving about ``max_frames`` over the video), near-duplicates of the last kept frame
    left out and counted in ``counts["duplicates"]``. Without a ``calibration``, the law variable of
    the focal source's own key."""
    from ..host.stream.runner import Frame

    if every is not None and int(every) < 1:
        raise InputError(f"--every must be at least 1, got {every}")
    counts = {} if counts is None else counts
    counts["duplicates"] = 0
    step = int(every) if every else max(1, (src.frames_hint or max_frames) // max_frames)
    kept, last = 0, None
    for item in src:
        if not isinstance(item, Frame) or item.index % step:
            continue
        reading = focal.at(item.index, item.time_s)
        x = to_law(focal.zoom_key, reading) if calibration is None else \
            calibration.law.snap(calibration.variable(reading, focal.zoom_key))
        thumb = _thumb(item.image)
        if last is not None and float(np.mean(np.abs(thumb - last))) < DUPLICATE_GREY:
            counts["duplicates"] += 1
            continue
        last = thumb
        kept += 1
        yield item.image, x, item.index
        if every is None and kept >= max_frames:
            return


def map_frames(fn, frames, workers=None, progress=None):
    """``fn(image, law variable, index)`` of every frame of ``frames`` (any iterable), in order, on a thread
    pool; at most twice as many frames in flight as threads, so that they are not all held at once.
    ``progress(count done)`` after each."""
    n = workers or os.cpu_count() or 1
    out, pending = [], []

    def collect(fut):
        out.append(fut.result())
        if progress is not None:
            progress(len(out))

    with ThreadPoolExecutor(max_workers=n) as pool:
        for image, x, index in frames:
            pending.append(pool.submit(fn, image, x, index))
            while len(pending) > 2 * n:
                collect(pending.pop(0))
        for fut in pending:
            collect(fut)
    return out


def lines_of_frames(frames, calibration, size, workers=None, progress=None, bands=6):
    """:class:`FrameLines` of ``frames`` ((image, law variable, index), any iterable), found in parallel,
    and the pairs of frames within each of ``bands`` bands of zoom tracked (:func:`~zoomcorr.calib.views.
    track_pairs`)."""
    view, law = calibration.frames(size), calibration.law
    found = map_frames(lambda image, x, index: frame_lines(image, view(law.held(x)), index, x), frames, workers,
                       progress)
    if found:
        track_pairs([[found[i] for i in members] for _, members in split_bands([f.x for f in found], bands)],
                    workers)
    return found


def split_bands(xs, count):
    """``count`` bands over the law variables ``xs`` (:func:`band_edges`): ((lo, hi), indices of the xs in
    it) for each."""
    edges = band_edges(xs, count)
    idx = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, len(edges) - 2)
    return [((float(lo), float(hi)), np.flatnonzero(idx == b)) for b, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))]


def check_lines(found, calibration, size, name="flight", bands=6, centre="auto", drift_px=DRIFT_PX):
    """A :class:`FlightCheck` from frames' lines (one flight, or several pooled); the lines are kept
    (``lines_found``) so that several flights can be pooled without decoding them again."""
    law = calibration.law
    view = calibration.frames(size)

    def model_at(x):
        return view(law.held(x))

    xs = [f.x for f in found]
    shape = (size[1], size[0])
    split = [(rng, [found[i] for i in members]) for rng, members in (split_bands(xs, bands) if xs else [])]
    viewed = [k for k, (_, frames) in enumerate(split) if any(f.features is not None for f in frames)]
    fits, moved = flight_views([split[k][1] for k in viewed], model_at, shape, centre != "fixed") \
        if viewed else ([], CentreFit())
    views = dict(zip(viewed, fits))
    out = [measure_band(Band(rng, calibration.zoom_key), frames, shape, model_at, centre, drift_px, views.get(k))
           for k, (rng, frames) in enumerate(split)]
    check = FlightCheck(name, calibration.zoom_key, out, sampled=len(found),
                        with_lines=sum(f.lines >= MIN_FRAME_LINES for f in found), lines_found=found,
                        size=tuple(size), centre=moved)
    lo, hi = law.focal_range_mm
    outside = [x for x in xs if not lo <= x <= hi]
    if outside:
        key = calibration.zoom_key
        check.warnings.append(f"{len(outside)} frames at {describe_range(key, min(outside), max(outside))} lie "
                              f"beyond the calibrated range {describe_range(key, lo, hi)}: the calibration's "
                              "nearest end was checked there (--refine extends the law to the confident bands)")
    return check


def check_frames(frames, calibration, size, bands=6, centre="auto", drift_px=DRIFT_PX, workers=None,
                 name="flight", progress=None):
    """Check ``frames`` ((image, law variable, index)) against ``calibration``: a :class:`FlightCheck`."""
    t0 = time.perf_counter()
    found = lines_of_frames(frames, calibration, size, workers, progress, bands)
    check = check_lines(found, calibration, size, name, bands, centre, drift_px)
    check.seconds = time.perf_counter() - t0
    return check


def check_video(video, calibration, focal, bands=6, every=None, max_frames=240, centre="auto",
                drift_px=DRIFT_PX, workers=None, progress=True, log=sys.stderr):
    """:class:`FlightCheck` of one video: frames sampled, lines found and pooled per band of zoom.

    ``progress``: a bar on ``log`` (True), none (False), or a callable given the count of frames
    done so far."""
    t0 = time.perf_counter()
    with sampled_video(video, calibration, focal, every, max_frames, progress, log, "checking") as v:
        found = lines_of_frames(v.frames, calibration, v.size, workers, v.bar, bands)
    if not found:
        raise InputError(f"{video}: no frames decoded")
    check = check_lines(found, calibration, v.size, v.name, bands, centre, drift_px)
    check.duplicates = v.counts["duplicates"]
    check.seconds = time.perf_counter() - t0
    check.warnings += v.warnings
    return check


@contextmanager
def sampled_video(video, calibration, focal, every, max_frames, progress, log, doing):
    """The frames :func:`sample_frames` takes of ``video`` (read while the context lasts), as a namespace:
    ``name``, ``size`` (w, h), ``frames``, ``bar`` (a progress bar on ``log`` described as ``doing`` the
    video, where ``progress`` is True; none for False; ``progress`` itself where it is a callable),
    ``counts`` (the near-duplicates skipped, once read), ``warnings`` (the focal source's, after)."""
    from pathlib import Path
    from types import SimpleNamespace

    from ..host.stream.av import VideoSource
    from ..host.stream.runner import Progress

    name = Path(str(video)).name
    src = VideoSource(video)
    bar = progress if callable(progress) else \
        Progress(max_frames if every is None else 0, enabled=progress, desc=f"{doing} {name}", file=log)
    counts = {}
    v = SimpleNamespace(name=name, size=(src.width, src.height), bar=bar, counts=counts, warnings=[],
                        frames=sample_frames(src, calibration, focal, every, max_frames, counts))
    try:
        yield v
    finally:
        if bar is not progress:
            bar.close()
        src.close()
    line = focal.uncovered()
    if line:
        v.warnings.append(line)


def band_rows(bands, measured="residual px"):
    """Lines of text, one per :class:`Band` (its ``residual_px`` headed ``measured``), under a header; the
    pairs of frames tracked and which measure decided, where views were measured."""
    views = any(b.views is not None for b in bands)
    rows = [f"  {'zoom':>24} {'frames':>7} {'lines':>6}" + (f" {'pairs':>6}" if views else "")
            + f" {measured:>14} {'+-':>6}" + (f" {'by':>5}" if views else "") + "  verdict"]
    for b in bands:
        res = "-" if not math.isfinite(b.residual_px) else f"{b.residual_px:.3f}"
        sd = "-" if not math.isfinite(b.residual_std_px) else f"{b.residual_std_px:.3f}"
        why = f" ({'; '.join(b.reasons)})" if b.reasons else ""
        pairs = f" {b.views.pairs if b.views is not None else '-':>6}" if views else ""
        by = f" {b.measured_by or '-':>5}" if views else ""
        rows.append(f"  {describe_range(b.key, *b.x_range):>24} {b.frames:>7} {b.lines:>6}{pairs} {res:>14} "
                    f"{sd:>6}{by}  {b.verdict}{why}")
    return rows


def table(check):
    """The check as a small table (lines of text)."""
    return [f"{check.name}: {check.sampled} frames sampled ({check.duplicates} near-duplicates skipped), "
            f"{check.with_lines} with lines; verdict {check.verdict.upper()}"] + band_rows(check.bands) \
        + ([centre_row(check.centre)] if check.centre is not None and check.centre.measured else [])


def centre_row(c):
    """A line saying what the views found of the centre (:class:`~zoomcorr.calib.views.CentreFit`)."""
    move = f"({c.px[0]:+.2f}, {c.px[1]:+.2f}) +- ({c.std_px[0]:.2f}, {c.std_px[1]:.2f}) px"
    if c.moved:
        return f"  centre moved by {move}: every band measured with it"
    why = f"not determined (T^2 {c.t2:.1f} < {CENTRE_T2:g})" if c.t2 < CENTRE_T2 else \
        f"too small to matter (it changes the correction by {c.effect_px:.3f} px < {CENTRE_MIN_PX:g})"
    return f"  centre held: its move {move} is {why}"


def plot(checks, calibration, path, drift_px=DRIFT_PX):
    """Residual against zoom, per band and flight; PNG at ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..host.imageio import output_file

    key = calibration.zoom_key
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, c in enumerate(checks):
        for b in c.bands:
            lo, hi = sorted(from_law(key, v) for v in b.x_range)
            if math.isfinite(b.residual_px):
                colour = {"ok": "C2", "drift": "C3"}.get(b.verdict, "0.6")
                ax.errorbar((lo + hi) / 2, b.residual_px, xerr=(hi - lo) / 2, yerr=b.residual_std_px, fmt="o",
                            color=colour, capsize=2, label=c.name if b is c.bands[0] and len(checks) > 1 else None)
            else:
                ax.axvspan(lo, hi, color="0.9")
    ax.axhline(drift_px, color="C3", lw=0.8, ls="--", label=f"drift threshold {drift_px:g} px")
    ax.set_xlabel({"focal_mm": "focal length (mm)", "hfov_deg": "horizontal field of view (deg)",
                   "zoom": "zoom position"}[key])
    ax.set_ylabel("residual after the calibration (px)")
    ax.set_title("calibration check: green ok, red drift, grey span: not enough lines", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with output_file(path, suffixes=(".png",)) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


#: ``--refine`` checks the flight again under the refined calibration and refines that, at most this
#: many rounds in all (lines found under a far-off calibration miss the most bent parts, and so
#: understate what is off), until no factor moves by more than REFINE_SETTLED, or (views) no band's
#: residual was over REFINE_SETTLED_PX.
REFINE_ROUNDS, REFINE_SETTLED, REFINE_SETTLED_PX = 2, 0.005, 0.05
#: A calibration without samples (a law built in or imported) is refined through its law's values at
#: this many zooms over its range (even in log f).
LAW_SAMPLES = 9


def refined(calibration, check, size, kind="auto", recheck=None, rounds=None, flights=None):
    """A new calibration: the law refitted to what the flight's confident bands measured.

    ``check``: the :class:`FlightCheck` of the flights (several pooled as :func:`check_lines` does);
    ``recheck(calibration)``: the same flights checked again under another calibration, for further
    rounds (none without it); ``flights``: their names for the provenance (``check.name``'s).

    Where bands were measured by their views, what they say is off (the terms added to k1 and k2, and
    how they change across each band: :func:`~zoomcorr.calib.views.flight_views`) is added to every
    ground sample: at its zoom, linear between the bands' ends and medians and held beyond them; and
    the centre's move, where the check kept one, to every sample's centre. Bands measured by lines
    alone are then left out and named. Otherwise the factors by which the
    calibration's k1 and k2 are off (:func:`flight_factors`, one pair per band, fitted to all the
    bands' lines together) correct every ground sample: at its zoom, linear between the bands' medians
    and held beyond them (where nothing was seen, the nearest band's correction is the best guess: a
    lens copy or a refocus changes the whole range), and a band whose own factors would move the
    correction at its zoom from both its confident neighbours' by more than DRIFT_PX and three standard
    deviations is left out and named. A band beyond the calibrated range adds a sample at its median,
    so that the law reaches it. The ground samples stay in the file, marked as corrected by the flight.
    A flight that found no drift within the calibrated range leaves the calibration as it is (its
    residuals, under DRIFT_PX, are not worth folding in).
    """
    view = calibration.frames(size)
    shape = (size[1], size[0])
    steps, new = [], calibration
    for rnd in range((rounds or REFINE_ROUNDS) if recheck is not None else 1):
        if rnd:
            check = recheck(new)
        def model_at(x, law=new.law):
            return view(law.held(x))

        seen = [b for b in check.bands if b.confident and b.measured_by == "views"]
        if seen:
            bands = seen
            left_out = [f"{check.name} {describe_range(check.key, *b.x_range)}: measured by lines alone, not "
                        "folded in with the views" for b in check.bands if b.confident and b.measured_by == "lines"]
        else:
            try:
                bands, left_out = _agreeing_bands(check, model_at, shape)
            except InputError:
                if not rnd:
                    raise
                break                          # checked again, no band was confident: the last round stands
        lo, hi = new.law.focal_range_mm
        if not rnd and not any(b.verdict == "drift" for b in bands) and all(lo <= b.x_median <= hi for b in bands):
            # nothing drifted where the calibration reaches: what its bands measured is within the noise
            steps.append(("factors", np.array([b.x_median for b in bands]), *np.ones((2, len(bands)))))
            settled = True
        elif seen:
            steps.append(("additions", *view_additions(bands, view, model_at, shape)))
            settled = max(b.residual_px for b in bands) < REFINE_SETTLED_PX
        else:
            nodes, f1, f2 = flight_factors(bands, model_at, shape)
            steps.append(("factors", nodes, f1, f2))
            settled = max(np.max(np.abs(f1 - 1)), np.max(np.abs(f2 - 1))) < REFINE_SETTLED
        new = _corrected(calibration, steps, bands, left_out, flights or [check.name], kind)
        if settled:
            break
    new.provenance["refine_rounds"] = len(steps)
    return new


def view_additions(bands, view, model_at, shape):
    """What the views of ``bands`` say to add to the calibration's k1, k2 and centre (in the calibration's
    frame, which ``view``, a FrameView, maps to the check's; None where they are the same), at the ends
    and median of each band's frames: (law variables, k1, k2, xc and yc additions)."""
    nodes, adds = [], []
    back = view.back if view is not None else (lambda m: m)
    for b in sorted(bands, key=lambda b: b.views.x_median):
        v = b.views
        for x in sorted({v.x_range[0], v.x_median, v.x_range[1]}):
            now, then = back(model_at(x)), back(corrected_at(v, model_at, shape, x))
            nodes.append(x)
            adds.append([then.k1 - now.k1, then.k2 - now.k2, then.xc - now.xc, then.yc - now.yc])
    return (np.array(nodes), *np.array(adds).T)


def _agreeing_bands(check, model_at, shape):
    """The check's confident bands but those whose own factors disagree with both neighbours', and
    a line naming each band left out."""
    conf = [b for b in check.bands if b.confident]
    if not conf:
        raise InputError("no confident band to refine with: every band has too few lines")
    h, w = shape
    own = [flight_factors([b], model_at, shape) for b in conf]

    def scaled(m, f):
        return DivisionModel(m.k1 * f[1][0], m.xc, m.yc, m.k2 * f[2][0])
    used, left_out = [], []
    for i, b in enumerate(conf):
        m = model_at(b.x_median)
        nb = [j for j in (i - 1, i + 1) if 0 <= j < len(conf)]
        apart = [model_difference(scaled(m, own[i]), scaled(m, own[j]), w, h) for j in nb]
        if len(nb) == 2 and all(d > max(DRIFT_PX, 3 * math.hypot(b.residual_std_px, conf[j].residual_std_px))
                                for d, j in zip(apart, nb)):
            left_out.append(f"{check.name} {describe_range(check.key, *b.x_range)}: its correction differs from "
                            f"its neighbours' by {min(apart):.2f} px or more")
        else:
            used.append(b)
    if not used:
        raise InputError("no confident band to refine with: " + "; ".join(left_out))
    return used, left_out


def _corrected(calibration, steps, bands, left_out, flights, kind):
    """``calibration`` with every ground sample's k1 and k2 (and centre) corrected by the flights'
    ``steps`` (rounds of ("factors", band medians, k1 factors, k2 factors), multiplied, or ("additions",
    law variables, k1, k2, xc and yc additions), added; one after the other), and a sample at each of
    ``bands`` beyond its range."""
    from ..host.calibration import Calibration
    from .calibrate import law_of_samples

    key, law = calibration.zoom_key, calibration.law

    def fixed(x, p):
        """The parameters ``p`` (k1, k2, xc, yc) at ``x`` after every step."""
        for how, at, *by in steps:
            a = np.array([float(np.interp(x, at, v)) for v in by])
            p = p * np.append(a, [1.0, 1.0]) if how == "factors" else p + a
        return p

    def corrected(s, x, model=None):
        was = dict(zip(("k1", "k2", "xc", "yc"), (model.k1, model.k2, model.xc, model.yc) if model is not None
                       else (s["k1"], s.get("k2", 0.0), s["xc"], s["yc"])))
        now = fixed(x, np.array(list(was.values()), dtype=np.float64))
        return dict(s, **dict(zip(was, map(float, now))), confident=True,
                    source="calibration corrected by the flight",
                    method="flight " + ("views" if any(st[0] == "additions" for st in steps) else "lines"),
                    before_flight=was)

    samples, new = [], []
    for s in calibration.samples:
        s = dict(s)
        if key in s and s.get("confident"):
            new.append(corrected(s, law.snap(calibration.variable(s[key], key))))
            s["confident"], s["reasons"] = False, ["corrected by the flight: see the refined samples"]
        samples.append(s)
    lo, hi = law.focal_range_mm
    if not new:                                # a law without samples (built in, imported): its own values
        for x in (spread(lo, hi, LAW_SAMPLES) if hi > lo else [lo]):
            m = law.at(x)
            new.append(corrected({key: float(from_law(key, x)), "k1": m.k1, "k2": m.k2, "xc": m.xc, "yc": m.yc,
                                  "centre_std_px": None, "taken_from": "the calibration's law"}, x))
    for b in bands:
        if not lo <= b.x_median <= hi:         # a flight that zoomed beyond the calibrated range
            m = law.held(b.x_median)
            new.append(corrected({key: float(from_law(key, b.x_median)), "xc": m.xc, "yc": m.yc,
                                  "centre_std_px": None, "frames": b.frames, "lines": b.lines}, b.x_median, m))
    span = (min(lo, min(b.x_range[0] for b in bands)), max(hi, max(b.x_range[1] for b in bands)))
    new_law = law_of_samples(new, key, span, kind, calibration.frame_size)
    prov = dict(calibration.provenance, refined_from_flights=list(flights),
                refined_with_bands=[f"{describe_range(key, *b.x_range)}" for b in bands], bands_left_out=left_out)
    for how, join in (("factors", np.prod), ("additions", np.sum)):
        sel = [st for st in steps if st[0] == how]
        if sel:                                # the steps of one kind together, where the last one was taken
            at = sel[-1][1]
            prov["flight_" + how] = {"at": [float(from_law(key, x)) for x in at], **{
                k: [float(join([np.interp(x, st[1], st[j]) for st in sel])) for x in at]
                for j, k in enumerate(("k1", "k2", "xc", "yc")[:len(sel[-1]) - 2], 2)}}
    return Calibration(calibration.frame_size, new_law, samples + new, prov, calibration.sensor_width_mm)
