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
from dataclasses import dataclass, field

import numpy as np

from ..host.errors import InputError
from ..host.model import DivisionModel
from ..host.zoomkey import describe_range, from_law, spread
from .confidence import _orientation_spread_deg
from .edges import detect_edges
from .linefit import fit_lines
from .metrics import after_difference, model_difference
from .observe import _reduced
from .refine import group_points
from .search import DEFAULT_CONFIG

#: A confident band whose residual exceeds this (px at the frames' size) has drifted.
DRIFT_PX = 0.4
#: The residual's uncertainty also comes from a jackknife over this many groups of the band's frames.
JACKKNIFE_GROUPS = 5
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


def frame_lines(image, model, index=0, x=0.0, config=DEFAULT_CONFIG):
    """The edge points of ``image`` on lines under ``model`` (its calibration at the frame's zoom)."""
    small, _ = _reduced(np.asarray(image))
    edges = detect_edges(small)
    h0, w0 = np.asarray(image).shape[:2]
    h, w = edges.shape
    sx, sy = w0 / w, h0 / h
    if len(edges) < 50:
        return FrameLines(index, x, np.zeros((0, 2)), np.zeros(0, int), 0)
    groups = group_points(edges, model.scaled(1 / sx, 1 / sy), config)
    sel = groups >= 0
    pts = (edges.points[sel] + 0.5) * [sx, sy] - 0.5
    grp = np.unique(groups[sel], return_inverse=True)[1].ravel() if sel.any() else np.zeros(0, int)
    return FrameLines(index, x, model.undistort_points(pts) if len(pts) else pts, grp,
                      int(grp.max()) + 1 if len(grp) else 0)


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

    def to_dict(self):
        lo, hi = sorted(from_law(self.key, v) for v in self.x_range)
        r = None if not math.isfinite(self.residual_px) else round(self.residual_px, 4)
        return {self.key: [round(lo, 4), round(hi, 4)], "frames": self.frames, "lines": self.lines,
                "residual_px": r, "residual_std_px": None if not math.isfinite(self.residual_std_px)
                else round(self.residual_std_px, 4), "confident": self.confident, "verdict": self.verdict,
                "reasons": list(self.reasons)}


def measure_band(band, frames, shape, model_at, centre="auto", drift_px=DRIFT_PX):
    """Fill ``band`` from its frames' lines: the pooled residual fit, its confidence and verdict.

    ``model_at(x)``: the calibration's model of the frames at the law variable ``x``; the residual is
    measured after the model at the band's median.
    """
    h, w = shape
    used = [f for f in frames if f.lines >= MIN_FRAME_LINES]
    band.used = used
    band.frames = len(used)
    pts, grp = pooled(used)
    band.lines = int(grp.max()) + 1 if len(grp) else 0
    band.x_median = float(np.median([f.x for f in used])) if used else math.nan
    reasons = []
    if band.frames < MIN_FRAMES:
        reasons.append(f"{band.frames} frames with lines (need {MIN_FRAMES})")
    if band.lines < MIN_LINES:
        reasons.append(f"{band.lines} lines (need {MIN_LINES})")
    if not reasons:
        spread = _orientation_spread_deg(pts, grp)
        if spread < MIN_SPREAD_DEG:
            reasons.append(f"lines of one orientation only ({spread:.0f} deg spread, need {MIN_SPREAD_DEG:g})")
    if not reasons:
        c0 = DivisionModel(0.0, (w - 1) / 2, (h - 1) / 2)
        ref = residual_fit(pts, grp, (h, w), c0, centre).refinement
        base = model_at(band.x_median)
        band.residual = ref.model
        band.residual_px = after_difference(ref.model, base, w, h)
        band.residual_std_px = sd = max(float(ref.corner_std), _jackknife_std(used, (h, w), c0, base,
                                                                              band.residual_px))
        # decided where the residual is known well, or lies clear of the threshold either way
        clear = abs(band.residual_px - drift_px) > 2 * sd
        if not (sd <= MAX_RESIDUAL_STD_PX or clear):
            reasons.append(f"residual uncertain ({band.residual_px:.2f} +- {sd:.2f} px: neither known to "
                           f"{MAX_RESIDUAL_STD_PX} px nor clear of {drift_px:g} px by two standard deviations)")
    band.reasons = reasons
    band.confident = not reasons
    band.verdict = ("drift" if band.residual_px > drift_px else "ok") if band.confident else "not enough lines"
    return band


#: Lines whose RMS straightness residual under the first fit exceeds this many times the median line's
#: (and 0.25 px) are left out of the second: a curve grouped as a line (a kerb, a shadow, two edges
#: merged where lines cross) would pull the fit.
LINE_OUTLIER_FACTOR = 3.0


def residual_fit(pts, grp, shape, c0, centre="auto"):
    """The pooled residual fit, refitted without the lines the first fit leaves bent."""
    return _fit_straight_lines(pts, grp, shape, c0, centre=centre, k2=RESIDUAL_K2)


def _fit_straight_lines(pts, grp, shape, start, **kw):
    """:func:`fit_lines` (``kw``), then again without the lines its fit leaves bent."""
    from .refine import straightness_residuals

    fit = fit_lines(pts, grp, shape, start, **kw)
    n = int(grp.max()) + 1 if len(grp) else 0
    r = straightness_residuals(pts, grp, fit.refinement.model, n)
    rms = np.sqrt(np.bincount(grp, r * r, minlength=n) / np.maximum(np.bincount(grp, minlength=n), 1))
    bad = rms > max(LINE_OUTLIER_FACTOR * float(np.median(rms)), 0.25)
    if not bad.any() or (~bad).sum() < MIN_LINES:
        return fit
    keep = ~bad[grp]
    g = np.unique(grp[keep], return_inverse=True)[1].ravel()
    return fit_lines(pts[keep], g, shape, fit.refinement.model, **kw)


def band_model(band, base, shape):
    """The lens's model at the band's median zoom, fitted to the band's own lines: (k1, then k2 where it
    pays) from ``base`` (the calibration there), its centre kept.

    The frames' points, undistorted by the calibration at each frame's zoom, are distorted again by
    ``base``: the band's lines as the frame at its median zoom would show them. The centre stays the
    calibration's: freed, it also takes up what bends in the scene itself (on the benchmark's photos
    more than it gains where the centre moved)."""
    pts, grp = pooled(band.used)
    pts = base.distort_points(pts, invalid="nan")
    ok = np.all(np.isfinite(pts), axis=1)
    grp = np.unique(grp[ok], return_inverse=True)[1].ravel()
    return _fit_straight_lines(pts[ok], grp, shape, base, centre="fixed", k2=True, from_start=True).refinement.model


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
    if len(vals) < 2:
        return 0.0
    vals = np.array(vals)
    return float(np.sqrt((len(vals) - 1) / len(vals) * np.sum((vals - vals.mean()) ** 2)))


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

    @property
    def verdict(self):
        verdicts = {b.verdict for b in self.bands}
        return "drift" if "drift" in verdicts else "ok" if "ok" in verdicts else "unknown"

    def to_dict(self):
        return {"name": self.name, "bands": [b.to_dict() for b in self.bands], "verdict": self.verdict,
                "frames_sampled": self.sampled, "frames_with_lines": self.with_lines,
                "near_duplicates_skipped": self.duplicates, "seconds": round(self.seconds, 3),
                "frames_per_s": round(self.sampled / max(self.seconds, 1e-9), 2), "warnings": self.warnings}


def _thumb(image):
    import cv2
    g = image if image.ndim == 2 else cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2GRAY)
    return cv2.resize(g, (64, 48), interpolation=cv2.INTER_AREA).astype(np.float32)


def sample_frames(src, calibration, focal, every=None, max_frames=240, counts=None):
    """Yield (image, law variable, index) of every ``every``-th frame of the open VideoSource ``src``
    (default: a step giving about ``max_frames`` over the video), near-duplicates of the last kept frame
    left out and counted in ``counts["duplicates"]``."""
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
        x = calibration.law.snap(calibration.variable(focal.at(item.index, item.time_s), focal.zoom_key))
        thumb = _thumb(item.image)
        if last is not None and float(np.mean(np.abs(thumb - last))) < DUPLICATE_GREY:
            counts["duplicates"] += 1
            continue
        last = thumb
        kept += 1
        yield item.image, x, item.index
        if every is None and kept >= max_frames:
            return


def lines_of_frames(frames, calibration, size, workers=None, progress=None):
    """:class:`FrameLines` of ``frames`` ((image, law variable, index), any iterable), found in parallel."""
    view = calibration.frames(size)
    law = calibration.law
    out = []

    def collect(fut):
        out.append(fut.result())
        if progress is not None:
            progress(len(out))

    n = workers or os.cpu_count() or 1
    with ThreadPoolExecutor(max_workers=n) as pool:
        pending = []
        for image, x, index in frames:
            pending.append(pool.submit(frame_lines, image, view(law.held(x)), index, x))
            while len(pending) > 2 * n:                # bounded: frames are not all held at once
                collect(pending.pop(0))
        for fut in pending:
            collect(fut)
    return out


def check_lines(found, calibration, size, name="flight", bands=6, centre="auto", drift_px=DRIFT_PX):
    """A :class:`FlightCheck` from frames' lines (one flight, or several pooled); the lines are kept
    (``lines_found``) so that several flights can be pooled without decoding them again."""
    law = calibration.law
    view = calibration.frames(size)

    def model_at(x):
        return view(law.held(x))

    out = []
    xs = [f.x for f in found]
    if xs:
        edges = band_edges(xs, bands)
        idx = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, len(edges) - 2)
        for b in range(len(edges) - 1):
            band = Band((float(edges[b]), float(edges[b + 1])), calibration.zoom_key)
            measure_band(band, [f for f, i in zip(found, idx) if i == b], (size[1], size[0]), model_at, centre,
                         drift_px)
            out.append(band)
    check = FlightCheck(name, calibration.zoom_key, out, sampled=len(found),
                        with_lines=sum(f.lines >= MIN_FRAME_LINES for f in found), lines_found=found,
                        size=tuple(size))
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
    found = lines_of_frames(frames, calibration, size, workers, progress)
    check = check_lines(found, calibration, size, name, bands, centre, drift_px)
    check.seconds = time.perf_counter() - t0
    return check


def check_video(video, calibration, focal, bands=6, every=None, max_frames=240, centre="auto",
                drift_px=DRIFT_PX, workers=None, progress=True, log=sys.stderr):
    """:class:`FlightCheck` of one video: frames sampled, lines found and pooled per band of zoom.

    ``progress``: a bar on ``log`` (True), none (False), or a callable given the count of frames
    done so far."""
    from pathlib import Path

    from ..host.stream.av import VideoSource
    from ..host.stream.runner import Progress

    t0 = time.perf_counter()
    name = Path(str(video)).name
    counts = {}
    src = VideoSource(video)
    bar = progress if callable(progress) else \
        Progress(max_frames if every is None else 0, enabled=progress, desc=f"checking {name}", file=log)
    try:
        size = (src.width, src.height)
        found = lines_of_frames(sample_frames(src, calibration, focal, every, max_frames, counts), calibration,
                                size, workers, bar)
    finally:
        if bar is not progress:
            bar.close()
        src.close()
    if not found:
        raise InputError(f"{video}: no frames decoded")
    check = check_lines(found, calibration, size, name, bands, centre, drift_px)
    check.duplicates = counts["duplicates"]
    check.seconds = time.perf_counter() - t0
    line = focal.uncovered()
    if line:
        check.warnings.append(line)
    return check


def table(check):
    """The check as a small table (lines of text)."""
    rows = [f"{check.name}: {check.sampled} frames sampled ({check.duplicates} near-duplicates skipped), "
            f"{check.with_lines} with lines; verdict {check.verdict.upper()}",
            f"  {'zoom':>24} {'frames':>7} {'lines':>6} {'residual px':>12} {'+-':>6}  verdict"]
    for b in check.bands:
        res = "-" if not math.isfinite(b.residual_px) else f"{b.residual_px:.3f}"
        sd = "-" if not math.isfinite(b.residual_std_px) else f"{b.residual_std_px:.3f}"
        why = f" ({'; '.join(b.reasons)})" if b.reasons else ""
        rows.append(f"  {describe_range(b.key, *b.x_range):>24} {b.frames:>7} {b.lines:>6} {res:>12} {sd:>6}  "
                    f"{b.verdict}{why}")
    return rows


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


def refined(calibration, checks, size, kind="auto"):
    """A new calibration: the law refitted through what the flights' confident bands measured.

    A band that drifted gives the lens's model at its median zoom fitted to its own lines
    (:func:`band_model`); a band found ``ok`` gives the calibration's own model there. Beyond the
    outermost confident bands the ground samples stand; those within are kept in the file, marked as
    corrected by the flight. A band whose residual disagrees with both its confident neighbours
    (differs from each by more than DRIFT_PX and three standard deviations) is left out and named.
    """
    from ..host.calibration import Calibration
    from .calibrate import law_of_samples

    key, law = calibration.zoom_key, calibration.law
    view = calibration.frames(size)
    used, left_out = [], []
    for c in checks:
        conf = [b for b in c.bands if b.confident]
        for i, b in enumerate(conf):
            nb = [conf[j] for j in (i - 1, i + 1) if 0 <= j < len(conf)]
            if len(nb) == 2 and all(abs(b.residual_px - n.residual_px) > max(DRIFT_PX, 3 * math.hypot(
                    b.residual_std_px, n.residual_std_px)) for n in nb):
                left_out.append(f"{c.name} {describe_range(key, *b.x_range)}: residual {b.residual_px:.2f} px "
                                f"disagrees with its neighbours'")
                continue
            used.append((c.name, b))
    if not used:
        raise InputError("no confident band to refine with: " + ("; ".join(left_out) or "every band has too "
                                                                 "few lines"))
    used.sort(key=lambda nb: nb[1].x_median)
    span = (min(b.x_range[0] for _, b in used), max(b.x_range[1] for _, b in used))
    samples, kept = [], []
    for s in calibration.samples:
        s = dict(s)
        if key in s and s.get("confident"):
            if span[0] <= law.snap(calibration.variable(s[key], key)) <= span[1]:
                s["confident"], s["reasons"] = False, ["corrected by the flight: see the refined samples"]
            else:
                kept.append(s)
        samples.append(s)
    refined_samples = []
    for _, b in used:
        base = view(law.held(b.x_median))
        m = band_model(b, base, (size[1], size[0])) if b.verdict == "drift" else base
        cal_m = view.back(m)
        refined_samples.append({key: float(from_law(key, b.x_median)), "k1": cal_m.k1, "k2": cal_m.k2,
                                "xc": cal_m.xc, "yc": cal_m.yc, "confident": True,
                                "source": "calibration corrected by the flight", "method": "flight lines",
                                "centre_std_px": None, "frames": b.frames, "lines": b.lines,
                                "residual_px": float(model_difference(m, base, *size))})
    # a flight that zoomed beyond the calibrated range extends it where its bands were confident
    lo, hi = law.focal_range_mm
    new_law = law_of_samples(kept + refined_samples, key, (min(lo, span[0]), max(hi, span[1])), kind,
                             calibration.frame_size)
    prov = dict(calibration.provenance, refined_from_flights=[c.name for c in checks],
                refined_with_bands=[f"{n} {describe_range(key, *b.x_range)}" for n, b in used],
                bands_left_out=left_out)
    return Calibration(calibration.frame_size, new_law, samples + refined_samples, prov,
                       calibration.sensor_width_mm)
