"""Ground calibration of a zoom lens: the search on templates, then the zoom law."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ..host.calibration import Calibration
from ..host.errors import InputError
from ..host.imageio import output_file
from ..host.zoomkey import (
    KEYS,
    check_key,
    check_sensor_width,
    check_value,
    describe,
    describe_span,
    from_law,
    spread,
    to_law,
)
from .estimate import estimate_joint
from .zoomfit import candidates, fit_zoom_law, leave_one_out, spline_fitter
from .zoomprior import position, uncertainty_of


def _reading(name, focal):
    """(zoom key, value) of a template's tag: a focal length in mm, or a (key, value) pair."""
    key, value = focal if isinstance(focal, tuple) else ("focal_mm", focal)
    try:
        return check_key(key), check_value(key, value)
    except InputError as exc:
        raise InputError(f"template {name}: {exc}") from None


def _grouped(templates):
    """(zoom key, templates by reading in the order first seen: [(reading, [(name, image), ...]), ...])."""
    out, keys = {}, {}
    for name, image, focal in templates:
        key, v = _reading(name, focal)
        keys.setdefault(key, name)
        out.setdefault(v, []).append((name, image))
    if len(keys) > 1:
        raise InputError("templates are tagged by different zoom keys (" + ", ".join(
            f"{k} from {n}" for k, n in keys.items()) + "); tag every template the same way")
    return next(iter(keys), "focal_mm"), list(out.items())


def sample_of(focal, est, key="focal_mm"):
    """A calibration sample (JSON-ready) from a focal length's (or another key's reading's) estimate."""
    s = {key: float(focal), "k1": est.k1, "k2": est.k2, "model": est.model_kind, "xc": est.xc, "yc": est.yc,
         "centre": est.centre_mode,
         "centre_std_px": float(max(est.xc_std, est.yc_std)) if est.centre_mode == "fitted" else None,
         "confident": bool(est.confident), "method": est.method, "lines": est.lines,
         "residual_px": est.residual_rms, "border_std_px": est.border_std, "seconds": est.seconds,
         "images": est.per_image}
    if len(est.per_image) == 1:
        s["source"] = est.per_image[0]["source"]
    if not est.confident:
        s["reasons"] = est.reasons
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in s.items()}


def templates_from(templates=(), folder=None, focals=None):
    """(name, path, (zoom key, reading)) of templates given as ``PATH@24mm``, ``PATH@hfov=33.5`` or
    ``PATH@zoom=0.42`` texts (a bare number is mm), or a folder with a CSV of ``file`` and one of
    ``focal_mm``, ``hfov_deg``, ``zoom`` (a reading may repeat: several shots of one zoom setting)."""
    import csv

    from ..host.focal import path_at_focal

    items = []
    for t in templates:
        path, reading = path_at_focal(t, "template", "board.png@4.1", keyed=True)
        items.append((path, Path(path), reading))
    if folder:
        if not focals:
            raise InputError("--folder needs --focals CSV (columns: file, focal_mm)")
        try:
            rows = list(csv.DictReader(Path(focals).read_text().splitlines()))
        except OSError as exc:
            raise InputError(f"cannot read {focals!r}: {exc.strerror or exc}") from None
        columns = [k for k in KEYS if rows and k in rows[0]]
        if rows and len(columns) != 1:
            raise InputError(f"{focals}: expected columns file and one of {', '.join(KEYS)}; got {list(rows[0])}")
        for n, row in enumerate(rows, start=2):
            try:
                items.append((row["file"], Path(folder) / row["file"], (columns[0], float(row[columns[0]]))))
            except (KeyError, TypeError, ValueError):
                raise InputError(f"{focals} line {n}: expected columns file, {columns[0]}; got {row}") from None
    if not items:
        raise InputError("no templates: give PATH@FOCAL_MM arguments, --folder with --focals, "
                         "or --video with --focal-log")
    return items


def calibrate_templates(templates, kind="auto", focal_range_mm=None, progress=True, log=None, centre="auto",
                        pattern=None, sensor_width_mm=None):
    """Estimate each focal length from its templates, jointly, and fit the zoom law to the confident ones.

    Parameters
    ----------
    templates : sequence of (name, image or path, focal)
        Template images (chessboards, line grids, straight-edged scenes) and
        the focal length each was taken at, mm, or a reading of another zoom
        key as ``(key, value)``: ``("hfov_deg", 33.5)``, ``("zoom", 0.42)``
        (every template the same key; the law is keyed by it). Several at one
        reading are one sample (:func:`~zoomcorr.calib.estimate.estimate_joint`).
        All of one frame size.
    kind : str or dict
        Law kind(s), see :func:`zoomcorr.calib.fit_zoom_law`.
    focal_range_mm : (float, float), optional
        The lens's range, if wider than the templates' (readings of the
        templates' key).
    sensor_width_mm : float, optional
        The sensor's width, kept in the calibration: with it a law keyed by
        focal length takes fields of view, and the other way round.
    progress : bool
        A progress line per focal length on ``log``.
    centre : {"auto", "fit", "fixed"}
    pattern : (int, int), "auto" or "none", optional
        The chessboard's inner corners (see :func:`~zoomcorr.calib.observe.observe`).

    Returns
    -------
    Calibration
        Its samples list every focal length (with each image's residual);
        those with ``confident: false`` were left out of the fit. One focal
        length gives a constant law.

    Raises
    ------
    InputError
        No confident focal length, or templates of different sizes.
    """
    sensor_width_mm = check_sensor_width(sensor_width_mm, "sensor width (mm)")
    key, groups = _grouped(templates)
    samples = Samples(key, len(groups), centre, pattern, progress, log)
    for focal, items in groups:
        samples.add(focal, items)
    return samples.calibration(kind, focal_range_mm, len(templates), sensor_width_mm)


class Samples:
    """Calibration samples estimated one reading at a time (progress lines on ``log``), and the
    calibration of the confident ones."""

    def __init__(self, key, total, centre="auto", pattern=None, progress=True, log=None):
        self.key, self.total, self.centre, self.pattern = key, total, centre, pattern
        self.progress, self.log = progress, log or sys.stderr
        self.samples, self.size = [], None
        #: the last :meth:`calibration`'s :class:`~zoomcorr.calib.zoomprior.Uncertainty` (None: no band)
        self.uncertainty = None

    def add(self, focal, items):
        """Estimate one reading from its templates ``items`` ((name, image), ...) jointly; its sample."""
        key = self.key
        est = estimate_joint([im for _, im in items], centre=self.centre, pattern=self.pattern,
                             names=[n for n, _ in items])
        if self.size is None:
            self.size = (est.width, est.height)
        elif self.size != (est.width, est.height):
            raise InputError(f"templates at {describe(key, focal)} are {est.width}x{est.height}, the others "
                             f"{self.size[0]}x{self.size[1]}")
        self.samples.append(sample_of(focal, est, key))
        if self.progress:
            state = "ok" if est.confident else "NOT CONFIDENT (left out): " + "; ".join(est.reasons)
            odd = [p["source"] for p in est.per_image if p["disagrees"]]
            print(f"[{len(self.samples)}/{self.total}] {describe(key, focal)}, {len(items)} "
                  f"image{'s' * (len(items) > 1)} ({est.method}): k1={est.k1:.4g} k2={est.k2:.4g} "
                  f"centre=({est.xc:.1f}, {est.yc:.1f}) {est.centre_mode}, residual {est.residual_rms:.3f} px, "
                  f"{est.seconds:.2f} s {state}" + (f"; disagreeing, left out: {', '.join(odd)}" if odd else ""),
                  file=self.log, flush=True)
        return self.samples[-1]

    def calibration(self, kind="auto", focal_range_mm=None, templates=None, sensor_width_mm=None):
        """The :class:`Calibration` of the confident samples so far, with its band."""
        key, samples = self.key, self.samples
        self.uncertainty = None
        good = [s for s in samples if s["confident"]]
        if not good:
            raise InputError(f"none of the {len(samples)} focal lengths gave a confident estimate: "
                             + "; ".join(f"{describe(key, s[key])}: {', '.join(s['reasons'])}" for s in samples))
        span = None if focal_range_mm is None else tuple(sorted(to_law(key, v) for v in focal_range_mm))
        law = law_of_samples(good, key, span, kind, self.size)
        from .. import __version__
        cal = Calibration(self.size, law, list(samples), {
            "tool": f"zoomcorr {__version__}", "law_kind": kind, "templates": templates or len(samples),
            "focal_lengths": len(samples), "used": len(good)}, sensor_width_mm)
        self.uncertainty = uncertainty_of(cal) if law.focal_range_mm[1] > law.focal_range_mm[0] else None
        if self.uncertainty is not None:
            cal.band = self.uncertainty.band()
        return cal


#: Grid points of the band :func:`band_report` prints (every BAND_STEP-th, and the worst).
BAND_STEP = 5


def next_shots(calibration, count=2):
    """The ``count`` (law variable, worst band after it) whose templates would shrink the calibration's
    band most (:meth:`~zoomcorr.calib.zoomprior.Uncertainty.suggest`); none without a band."""
    return uncertainty_of(calibration).suggest(count) if calibration.band is not None and count else []


def band_report(calibration, shots=()):
    """Lines for a person: the law's band along its range, and the next shots (:func:`next_shots`)."""
    band = calibration.band
    if band is None:
        return []
    law, (w, h) = calibration.law, calibration.frame_size
    wx, wpx = band.worst()
    cells = [f"{_short(law, x)} {px:.2f}" for x, px in zip(band.x[::BAND_STEP], band.px[::BAND_STEP])]
    lines = [f"band (how far the correction may be off, px at {w}x{h}): " + " | ".join(cells),
             f"  worst {wpx:.2f} px at {_short(law, wx)}"]
    if shots:
        lines.append("next to shoot: " + ", then ".join(
            f"{_short(law, x)} (worst band after it {px:.2f} px)" for x, px in shots))
    return lines


def _short(law, x):
    """The law variable ``x`` as a reading of its key, to three significant digits."""
    return describe(law.key, float(f"{from_law(law.key, x):.3g}"))


def law_of_samples(good, key="focal_mm", span=None, kind="auto", frame_size=None):
    """The zoom law of calibration samples (dicts with the key's reading, k1, k2, xc, yc, centre_std_px);
    ``span``: the law's range in its variable (the samples' by default)."""
    std = [s["centre_std_px"] if s.get("centre_std_px") is not None else math.inf for s in good]
    return fit_zoom_law([to_law(key, s[key]) for s in good], [s["k1"] for s in good], [s["xc"] for s in good],
                        [s["yc"] for s in good], kind=kind, focal_range_mm=span, centre_std_px=std,
                        k2=[s.get("k2", 0.0) for s in good], frame_size=frame_size, key=key)


#: Frames picked from a zoom sweep by default: one per band of the focal range.
SWEEP_FRAMES = 12


def sharpness(image):
    """Variance of the Laplacian of the frame reduced to at most 640 px wide: higher is sharper."""
    import cv2

    from .edges import to_gray_float

    g = to_gray_float(image)
    if g.shape[1] > 640:
        g = cv2.resize(g, (640, max(2, round(g.shape[0] * 640 / g.shape[1]))), interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(g, cv2.CV_32F).var())


def sweep_frames(video, focal, count=SWEEP_FRAMES, progress=True, ends=True):
    """Frames of a zoom sweep spread over its focal range: in each of ``count`` bands of the range
    (equal steps of log f: distortion changes fastest at the wide end) the sharpest frame, and
    (``ends``) the sharpest of those logged at either end of the range (so that a law from them
    covers it all).

    Parameters
    ----------
    video : str or path
        The sweep filmed in front of a template.
    focal : FocalSource
        The focal length of each frame (a focal log).
    count : int
    progress : bool
        A progress bar on stderr (silent where stderr is not a terminal).

    Returns
    -------
    list of (name, image, (zoom key, reading))
        At most ``count`` + 2 frames, by focal length; bands no frame fell in are left out.
    """
    from ..host.stream.av import VideoSource
    from ..host.stream.runner import Frame, Progress

    if int(count) < 1:
        raise InputError(f"frames to pick must be at least 1, got {count}")
    keys = getattr(focal, "focal_mm", None)
    if keys is None or np.ndim(keys) == 0:
        raise InputError("a zoom sweep needs a focal log (--focal-log), not one focal length")
    law_x = np.vectorize(lambda v: to_law(focal.zoom_key, v))     # bands in the law's variable
    lo, hi = float(np.min(law_x(keys))), float(np.max(law_x(keys)))
    edges = spread(lo, hi, int(count) + 1) if hi > lo else np.array([lo, hi])
    best = {}
    src = VideoSource(video)
    bar = Progress(src.frames_hint, enabled=progress, desc="picking frames")
    try:
        n = 0
        for item in src:
            if not isinstance(item, Frame):
                continue
            f = focal.at(item.index, item.time_s)
            x = float(law_x(f))
            band = int(np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2))
            sh = sharpness(item.image)
            at_end = [end for end, v in (("lo", lo), ("hi", hi)) if ends and abs(x - v) <= 1e-9 * max(abs(v), 1)]
            for slot in [band] + at_end:
                if slot not in best or sh > best[slot][0]:
                    best[slot] = (sh, item.index, item.image.copy(), f)
            n += 1
            bar(n)
    finally:
        bar.close()
        src.container.close()
    if not best:
        raise InputError(f"{video}: no video frames decoded")
    picked = sorted({b[1]: b for b in best.values()}.values(), key=lambda b: (b[3], b[1]))
    return [(f"frame {i}", img, (focal.zoom_key, f)) for _, i, img, f in picked]


#: A sweep keeps this many candidate frames per frame it calibrates from (:func:`sweep_frames`'s bands).
SWEEP_CANDIDATES = 3


def calibrate_video(video, focal, count=SWEEP_FRAMES, progress=True, log=None, kind="auto", focal_range_mm=None,
                    centre="auto", pattern=None, sensor_width_mm=None):
    """A :class:`Calibration` from ``count`` frames of a zoom sweep, taken where the law is least sure.

    :func:`sweep_frames` keeps SWEEP_CANDIDATES * ``count`` candidates (and the frames at both ends of
    the log's range). The frames at the two ends are calibrated first; then, one at a time, the
    candidate whose sample would shrink the law's worst band most
    (:meth:`~zoomcorr.calib.zoomprior.Uncertainty.best_next`), until ``count`` frames are in. Where
    no law is there yet to go by, the candidate farthest (in 1/f) from those taken. The other
    arguments are :func:`calibrate_templates`'.
    """
    log = log or sys.stderr
    sensor_width_mm = check_sensor_width(sensor_width_mm, "sensor width (mm)")
    frames = sweep_frames(video, focal, SWEEP_CANDIDATES * int(count), progress)
    key = frames[0][2][0]
    x = np.array([to_law(key, f[2][1]) for f in frames])
    u = position(x, x.min(), x.max(), key != "zoom")
    if progress:
        print(f"{video}: {len(frames)} candidate frames, {describe_span(key, frames[0][2][1], frames[-1][2][1])}; "
              f"calibrating from {min(count, len(frames))}, each where the law is least sure", file=log, flush=True)
    samples = Samples(key, min(count, len(frames)), centre, pattern, progress, log)
    todo, taken = list(range(len(frames))), []

    def take(i):
        todo.remove(i)
        taken.append(i)
        name, image, (_, reading) = frames[i]
        samples.add(reading, [(name, image)])

    for i in sorted({0, len(frames) - 1}):
        take(i)
    while todo and len(taken) < count:
        try:
            samples.calibration(kind, focal_range_mm)
        except InputError:    # no confident sample yet, so no uncertainty
            pass
        if samples.uncertainty is not None:
            take(todo[samples.uncertainty.best_next(x[todo])[0]])
        else:
            take(max(todo, key=lambda i: min(abs(u[i] - u[j]) for j in taken)))
    cal = samples.calibration(kind, focal_range_mm, len(taken), sensor_width_mm)
    cal.samples.sort(key=lambda s: s[key])
    cal.provenance["video"] = str(video)
    if progress:
        print(f"{video}: {len(taken)} frames picked of {len(frames)} candidates", file=log, flush=True)
    return cal


def plot_law(calibration, path, reference=None, shots=()):
    """k1(f), xc(f), yc(f): samples, the fitted law, leave-one-out residuals; the band and the next
    ``shots`` (:func:`next_shots`); PNG at ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    law = calibration.law
    key = law.key
    good = [s for s in calibration.samples if s.get("confident")]
    bad = [s for s in calibration.samples if not s.get("confident")]
    lo, hi = law.focal_range_mm
    fs = np.linspace(lo, hi, 400)
    xlabel = {"focal_mm": "focal length (mm)", "hfov_deg": "focal length in sensor widths, 1 / (2 tan(hfov/2))",
              "zoom": "zoom position"}[key]
    fig, axes = plt.subplots(2, 4, figsize=(17, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    for j, name in enumerate(("k1", "xc", "yc")):
        ax = axes[0, j]
        ax.plot(fs, getattr(law, name)(fs), "C0", lw=1.5,
                label=f"fit: {(law.choices or {}).get(name, '')}")
        if reference is not None:
            ax.plot(fs, getattr(reference, name)(fs), "k--", lw=0.9, label="reference law")
        ax.plot([to_law(key, s[key]) for s in good], [s[name] for s in good], "o", color="C1", label="samples")
        if bad:
            ax.plot([to_law(key, s[key]) for s in bad], [s[name] for s in bad], "x", color="C3", label="refused")
        ax.set_title(f"{name}(f)")
        ax.legend(fontsize=7)
        f = np.array([to_law(key, s[key]) for s in good])
        v = np.array([s[name] for s in good])
        order = np.argsort(f)
        label = (law.choices or {}).get(name)
        fitter = dict(candidates(len(f), name, True, key != "zoom")).get(label)
        if label and label.startswith("spline("):   # the spline's residuals (of a halfway one too)
            fitter = spline_fitter(label[len("spline("):label.index(")")])
        if fitter is not None and len(f) >= 3:
            res = leave_one_out(f[order], v[order], fitter)
            axes[1, j].stem(f[order][1:-1], res)
        axes[1, j].axhline(0, color="k", lw=0.6)
        axes[1, j].set_title("leave-one-out residual", fontsize=8)
        axes[1, j].set_xlabel(xlabel)
    ax = axes[0, 3]
    band = calibration.band
    if band is not None:
        ax.fill_between(band.x, 0, band.px, color="C0", alpha=0.3, label="band")
        ax.plot([to_law(key, s[key]) for s in good], [band.at(to_law(key, s[key])) for s in good], "o", color="C1",
                label="samples")
        for i, (x, _) in enumerate(shots):
            ax.axvline(x, color="C2", ls="--", lw=0.9, label="next to shoot" if i == 0 else None)
        ax.legend(fontsize=7)
    ax.set_title(f"band: how far the correction may be off (px at {calibration.frame_size[0]}x"
                 f"{calibration.frame_size[1]})", fontsize=8)
    ax.tick_params(labelbottom=True)
    ax.set_xlabel(xlabel)
    axes[1, 3].axis("off")
    fig.tight_layout()
    with output_file(path, suffixes=(".png",)) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return Path(path)
