"""A zoom law from a flight alone: the scene's lines, pooled per band of zoom, then fitted over all frames.

No template and no calibration: a flight over a scene with straight lines
(buildings, roads, field edges) and the zoom of each frame (a focal log or
telemetry). The sampled frames are grouped by zoom into bands as the check
groups them (:mod:`zoomcorr.calib.check`). In each band the voting search on a
few frames near the band's median zoom gives a start; every frame's edge
points are grouped into lines under it, and one plumb-line fit of all of them
(:func:`~zoomcorr.calib.linefit.fit_lines`: the centre where the data
determine it, k2 where it pays) gives the band's model, regrouped and fitted
once more. A band is *seen* with enough frames, lines of several
orientations and a model known to MAX_RESIDUAL_STD_PX (the fit's own
uncertainty or a jackknife over its frames, the larger), as a check's band is
confident.

A law through the seen bands' models would take each band's frames as one
zoom, and distortion changes fast at the wide end. So it is only a start:
every frame's lines are regrouped under it at the frame's own zoom, and what
is to be added to its k1 and k2 is fitted to all of them at once
(:func:`~zoomcorr.calib.check.flight_factors`, ``additive``), at the seen
range's two ends and the bands' medians, linear in the zoom between them,
SCENE_ROUNDS times. The calibration's samples are the law's values there,
and its range the seen bands'; the bands not seen are named.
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
from ..host.zoomkey import describe_range, from_law, to_law
from .check import (MAX_RESIDUAL_STD_PX, MIN_FRAME_LINES, MIN_FRAMES, MIN_LINES, Band, FrameLines, band_rows,
                    edge_lines, flight_factors, frame_edges, line_reasons, map_frames, pooled, sampled_video,
                    split_bands, view_additions)
from .linefit import fit_lines
from .metrics import model_difference
from .observe import search_edges
from .search import subsample
from .views import features, flight_views, track_pairs

#: Bands of zoom a flight is cut into by default (each needs MIN_FRAMES frames with lines).
SCENE_BANDS = 8
#: The voting search runs on this many frames of each band, nearest its median zoom: their median k1
#: is the start the band's lines are grouped under.
STARTS_PER_BAND = 3
#: Rounds of the fit over all frames (each regroups the lines under the last round's law) ...
SCENE_ROUNDS = 2
#: ... then rounds of the views' terms added to the law (:func:`~zoomcorr.calib.views.flight_views`).
VIEW_ROUNDS = 2
#: Frames sampled from a video by default.
SCENE_MAX_FRAMES = 160
#: A frame's edge points are held (for its lines' regrouping) up to this many: beyond it, texture and
#: corners are dropped first, then an even subsample (a 1080p aerial frame holds about 136000, 8.7 MB;
#: a 720x576 one of the benchmark's 20000-40000).
SCENE_MAX_EDGE_POINTS = 60000


@dataclass
class SceneCalibration:
    """A calibration from a flight's scene, and what each band of zoom saw."""

    calibration: object
    bands: list
    name: str = "flight"
    sampled: int = 0
    duplicates: int = 0
    seconds: float = 0.0
    warnings: list = field(default_factory=list)

    @property
    def not_seen(self):
        """Lines naming the zoom ranges whose bands saw too little, and why."""
        return [_unseen(b) for b in self.bands if not b.confident]

    def table(self):
        """What each band saw, as lines of text."""
        return [f"{self.name}: {self.sampled} frames sampled ({self.duplicates} near-duplicates skipped); "
                f"{sum(b.confident for b in self.bands)} of {len(self.bands)} bands seen"] \
            + band_rows(self.bands, "distortion px")


def _unseen(band):
    """A band that saw too little: its zoom range and why."""
    return f"{describe_range(band.key, *band.x_range)}: {'; '.join(band.reasons)}"


def _held(image, x, index):
    """What a frame is calibrated from: (its :func:`~zoomcorr.calib.check.frame_edges`, at most
    SCENE_MAX_EDGE_POINTS of them; their scale; ``x``; ``index``; its :func:`~zoomcorr.calib.views.features`)."""
    edges, scale = frame_edges(image)
    return (subsample(edges, SCENE_MAX_EDGE_POINTS) if len(edges) > SCENE_MAX_EDGE_POINTS else edges), scale, x, \
        index, features(image)


def _measure(band, found, shape, centre, pool):
    """Fill ``band`` from its frames' edges ``found``: the start, the pooled fit and whether it was seen."""
    h, w = shape
    c0 = DivisionModel(0.0, (w - 1) / 2, (h - 1) / 2)
    xs = np.array([f[2] for f in found])
    band.x_median = float(np.median(xs)) if len(xs) else math.nan
    reasons = []
    if len(found) < MIN_FRAMES:
        band.frames = len(found)
        reasons.append(f"{len(found)} frames sampled (need {MIN_FRAMES})")
    else:
        near = [found[i] for i in np.argsort(np.abs(xs - band.x_median), kind="stable")[:STARTS_PER_BAND]]
        starts = list(pool.map(lambda f: search_edges(f[0], "fixed")[1].model.scaled(*f[1]), near))
        model = DivisionModel(float(np.median([m.k1 for m in starts])), c0.xc, c0.yc)
        for _ in range(2):                     # grouped under the start, fitted; regrouped under the fit
            used = [fl for fl in pool.map(lambda f: edge_lines(f[0], f[1], model, f[3], f[2], raw=True), found)
                    if fl.lines >= MIN_FRAME_LINES]
            pts, grp = pooled(used)
            band.frames, band.lines = len(used), int(grp.max()) + 1 if len(grp) else 0
            if band.frames < MIN_FRAMES or band.lines < MIN_LINES:
                break
            fit = fit_lines(pts, grp, shape, model, centre)
            model = fit.refinement.model
        band.used = used
        reasons = line_reasons(band, pts, grp)
        if not reasons:
            band.residual = model
            band.residual_px = model_difference(model, c0, w, h)
            band.residual_std_px = sd = float(fit.refinement.corner_std)
            if sd > MAX_RESIDUAL_STD_PX:
                reasons.append(f"model uncertain (+- {sd:.2f} px, need {MAX_RESIDUAL_STD_PX})")
    band.reasons = reasons
    band.confident = not reasons
    band.verdict = "seen" if band.confident else "not enough lines"
    return band


def calibrate_frames(frames, size, key="focal_mm", bands=SCENE_BANDS, centre="fixed", kind="auto", workers=None,
                     progress=None, name="flight"):
    """A :class:`SceneCalibration` from a flight's frames ((image, law variable, index), any iterable) of
    ``size`` (w, h), their zoom readings of ``key``.

    ``centre``: "fixed" (default) holds the centre at the frame's centre; "fit" or "auto" free it where
    the lines determine it (:func:`~zoomcorr.calib.linefit.fit_lines`). Held by default: the scene's
    own bends would move it, and most of what a moved centre changes is a homography, which keeps
    lines straight (``zoomcorr.calib.metrics.projective_difference``), so a flight's lines say little
    of it. ``kind``: the law's kind (:func:`~zoomcorr.calib.zoomfit.fit_zoom_law`; "auto" is the
    spline)."""
    from .. import __version__
    from ..host.calibration import Calibration
    from .calibrate import law_of_samples

    t0 = time.perf_counter()
    w, h = size
    shape = (h, w)
    # the samples are values of one fitted curve, not each an estimate with its own noise: "auto" takes
    # the spline through them (from 6 samples it would lean to a smooth form, which averages noise)
    kind = "spline" if kind == "auto" else kind
    found = map_frames(_held, frames, workers, progress)
    if not found:
        raise InputError(f"{name}: no frames to calibrate from")
    in_band = [(rng, [found[i] for i in members]) for rng, members in split_bands([f[2] for f in found], bands)]
    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        out = [_measure(Band(rng, key), fs, shape, centre, pool) for rng, fs in in_band]
        seen = [(b, fs) for b, (_, fs) in zip(out, in_band) if b.confident]
        if not seen:
            raise InputError(f"{name}: no band of zoom saw enough straight lines to calibrate from ("
                             + "; ".join(map(_unseen, out)) + ")")
        span = (seen[0][0].x_range[0], seen[-1][0].x_range[1])

        def sample(x, m, **extra):
            return {key: float(from_law(key, x)), "k1": m.k1, "k2": m.k2, "xc": m.xc, "yc": m.yc, "confident": True,
                    "centre_std_px": None, "method": "flight lines", "source": name, **extra}

        law = law_of_samples([sample(b.x_median, b.residual) for b, _ in seen], key, span, kind, size)
        nodes = np.unique([span[0]] + [b.x_median for b, _ in seen] + [span[1]])
        for _ in range(SCENE_ROUNDS):
            for b, fs in seen:                 # each frame's lines under the law at its own zoom
                b.used = [fl for fl in pool.map(lambda f, law=law: edge_lines(f[0], f[1], law.held(f[2]), f[3], f[2]),
                                                fs) if fl.lines >= MIN_FRAME_LINES]
            nodes, a1, a2 = flight_factors([b for b, _ in seen], law.held, shape, nodes=nodes, additive=True)
            models = [law.held(x) for x in nodes]
            samples = [sample(x, DivisionModel(m.k1 + d1, m.xc, m.yc, m.k2 + d2))
                       for x, m, d1, d2 in zip(nodes, models, a1, a2)]
            law = law_of_samples(samples, key, span, kind, size)
        # then what that law leaves, measured against the other frames: a scene's own bends, which the
        # lines take for the lens's, do not enter
        viewed = [[FrameLines(f[3], f[2], np.zeros((0, 2)), np.zeros(0, int), 0, features=f[4]) for f in fs]
                  for _, fs in seen]
        track_pairs(viewed, workers)
        for _ in range(VIEW_ROUNDS):
            # the centre held, as the lines hold it: where they free it band by band, one move shared by
            # every band does not follow them
            for (b, _), fit in zip(seen, flight_views(viewed, law.held, shape, centre=False)[0]):
                b.views = fit
            by_views = [b for b, _ in seen if not b.views.reason and b.views.residual_std_px <= MAX_RESIDUAL_STD_PX]
            for b, _ in seen:
                b.measured_by = "views" if any(b is v for v in by_views) else "lines"
            if not by_views:
                break
            at, d1, d2, _, _ = view_additions(by_views, None, law.held, shape)
            # the views' nodes, and the lines' where no band's views decided
            kept = [x for x in nodes if not any(b.views.x_range[0] <= x <= b.views.x_range[1] for b in by_views)]
            samples = sorted([sample(x, DivisionModel(m.k1 + a, m.xc, m.yc, m.k2 + c), method="flight views")
                              for x, m, a, c in zip(at, map(law.held, at), d1, d2)]
                             + [sample(x, law.held(x)) for x in kept], key=lambda s: to_law(key, s[key]))
            nodes = np.array([to_law(key, s[key]) for s in samples])
            law = law_of_samples(samples, key, span, kind, size)
    cal = Calibration(size, law, samples, {
        "tool": f"zoomcorr {__version__}", "law_kind": kind, "calibrated_from_flight": name,
        "method": "scene lines of a flight", "bands_seen": [describe_range(key, *b.x_range) for b, _ in seen],
        "not_seen": [_unseen(b) for b in out if not b.confident]})
    for b in out:
        b.used = []
    return SceneCalibration(cal, out, name, len(found), seconds=time.perf_counter() - t0)


def calibrate_scene(video, focal, bands=SCENE_BANDS, every=None, max_frames=SCENE_MAX_FRAMES, centre="fixed",
                    kind="auto", workers=None, progress=True, log=sys.stderr):
    """:func:`calibrate_frames` of a video's sampled frames (every ``every``-th, or about ``max_frames``
    over it; near-duplicates skipped, as the check samples them), their zoom from ``focal``."""
    with sampled_video(video, None, focal, every, max_frames, progress, log, "lines of") as v:
        scene = calibrate_frames(v.frames, v.size, focal.zoom_key, bands, centre, kind, workers, v.bar, v.name)
    scene.duplicates = v.counts["duplicates"]
    scene.warnings += v.warnings
    return scene
