"""Estimation of (k1[, k2], xc, yc): from one image, or jointly from several of one focal length.

Each image gives an :class:`Observation`: points that lie on straight lines of
the scene and the line of each. Where the image holds a chessboard its rows
and columns of corners are those lines (:mod:`zoomcorr.calib.grid`: known
membership, sub-pixel corners); elsewhere the edge-voting search finds the
lines among the image's edges (:mod:`zoomcorr.calib.search`) and the
refinement groups the edge points on them (:mod:`zoomcorr.calib.refine`).
Then one plumb-line fit over all the observations (:func:`fit_lines`) chooses
the model: the centre fitted only where the data determine it, k2 only where
it pays for itself.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..host.errors import InputError
from ..host.imageio import read_image
from ..host.model import DivisionModel
from .edges import Edges, detect_edges
from .grid import find_chessboard
from .refine import (
    _line_fit,
    _moments,
    group_points,
    refine,
    robust_cost,
    straightness_residuals,
)
from .search import DEFAULT_CONFIG, SearchConfig, search, subsample
from .vote_engine import OpenCLVoteEngine

#: Confidence rules (see :class:`Estimate` and README "Confidence").
MIN_LINES = 4
MIN_INLIERS = 300
MIN_INLIER_FRACTION = 0.05
MAX_BORDER_STD_PX = 1.25
MAX_RESIDUAL_RMS_PX = 0.6
MIN_ORIENTATION_SPREAD_DEG = 20.0
MIN_LONG_LINES = 4
LONG_LINE_FRACTION = 0.25  # of the shorter image side
#: The centre is fitted where its standard deviation is at most this fraction of the shorter
#: image side (and the fit did not stop at the window's edge); else it is fixed at the image centre.
MAX_CENTRE_STD_FRACTION = 0.01
#: The refinement keeps the centre in the central CENTRE_WINDOW of the width and height.
CENTRE_WINDOW = 0.2
#: k2 is kept only where its model's correction differs from the one-parameter one's by at
#: least this much somewhere in the frame (px, up to a uniform scale and shift).
MIN_K2_EFFECT_PX = 0.1
#: The edges path keeps, of its refined starts, those within this factor of the smallest residual.
REFINE_RMS_FACTOR = 1.5
#: Frames with a longer side than this have their lines found at a reduced size.
MAX_SIDE = 2048
#: In a joint estimate, an image disagrees with the others where its residual under the joint
#: model exceeds DISAGREE_FACTOR times the images' median and the median by DISAGREE_MARGIN_PX.
DISAGREE_FACTOR, DISAGREE_MARGIN_PX = 2.0, 0.15


@dataclass
class Observation:
    """One image's straight lines.

    Attributes
    ----------
    name : str
    points : ndarray, shape (N, 2)
        Points on lines, px of the image.
    groups : ndarray of int, shape (N,)
        The line of each point.
    shape : (int, int)
        Image (height, width).
    start : DivisionModel
        Where the fit starts (the search's answer; no distortion for a grid).
    method : str
        ``"chessboard"`` (corners, known lines) or ``"edges"`` (found by the search).
    edge_points : int
        Edge points of the image (edges path).
    scale : float
        Image pixels per pixel the lines were found at (> 1 for frames over MAX_SIDE).
    pattern : (int, int) or None
        The board's inner corners (columns, rows).
    reasons : list of str
        Why the image gave no lines, where it gave none.
    """

    name: str
    points: np.ndarray
    groups: np.ndarray
    shape: tuple
    start: DivisionModel
    method: str
    edge_points: int = 0
    scale: float = 1.0
    pattern: tuple = None
    reasons: list = field(default_factory=list)
    search_model: DivisionModel = None
    search_votes: float = 0.0
    levels: int = 0
    candidates: int = 0
    #: the edge points at the size the lines were found at, and that size's scale (sx, sy)
    edges: Edges = None
    sx: float = 1.0
    sy: float = 1.0
    config: SearchConfig = None
    #: a chessboard's corners (points, line of each), px of the image
    corners: tuple = None

    @property
    def lines(self):
        return int(self.groups.max()) + 1 if len(self.groups) else 0

    def set_edge_groups(self, groups):
        """Points and lines from the corners (if any) and the edge points grouped as ``groups``."""
        sel = groups >= 0
        pts = (self.edges.points[sel] + 0.5) * [self.sx, self.sy] - 0.5
        grp = groups[sel]
        if self.corners is not None:
            cp, cg = self.corners
            pts, grp = np.concatenate([cp, pts]), np.concatenate([cg, grp + int(cg.max()) + 1])
        self.points = pts
        self.groups = np.unique(grp, return_inverse=True)[1].ravel() if len(grp) else grp.astype(int)

    def regroup(self, model):
        """The edge points grouped into lines under ``model`` (px of the image); the corners kept."""
        if self.edges is None or len(self.edges) < 50:
            if self.corners is not None:
                self.points, self.groups = self.corners
            return
        self.set_edge_groups(group_points(self.edges, model.scaled(1 / self.sx, 1 / self.sy),
                                          self.config or DEFAULT_CONFIG))


@dataclass
class Estimate:
    """The distortion parameters of one focal length (one image or several) and how much to trust them.

    Attributes
    ----------
    k1, xc, yc, k2 : float
        The model (px^-2, px, px^-4); k2 = 0 where the one-parameter model was kept.
    model_kind : str
        ``"k1"`` or ``"k1k2"``: k2 is kept where it lowers the robust residual by
        more than the Bayesian information criterion allows one more parameter
        (``bic_gain`` > 0) and changes the correction by MIN_K2_EFFECT_PX.
    centre_mode : str
        ``"fitted"``: the data determine the centre (its standard deviation at most
        MAX_CENTRE_STD_FRACTION of the shorter side, the fit not stopped at the
        window's edge); ``"fixed"``: held at the image centre.
    method : str
        ``"chessboard"``, ``"edges"`` or ``"mixed"``: where the lines came from.
    lines, inliers, edge_points : int
        Straight lines and the points on them; all edge points (edges path).
    residual_rms : float
        RMS distance (px) of the points to their lines after the fit, at the size
        the lines were found at.
    k1_std, xc_std, yc_std, k2_std : float
        Standard deviations from the fit's covariance; for a fixed centre, the
        free fit's (what fixing it avoided).
    border_std : float
        Standard deviation of the corrected position of the frame's corners and
        edge midpoints implied by the covariance, px of the distorted image.
    confident : bool
        True when no rule of ``reasons`` failed.
    reasons : list of str
        The failed rules: fewer than MIN_LINES lines or MIN_LONG_LINES long ones
        (LONG_LINE_FRACTION of the shorter side), lines of one orientation only,
        too few edge points on lines, a border uncertainty over
        MAX_BORDER_STD_PX, a residual over MAX_RESIDUAL_RMS_PX.
    images : int
        Images fitted jointly; ``per_image`` has each one's residual and
        whether it disagreed with the others (left out of the fit).
    """

    k1: float
    xc: float
    yc: float
    lines: int
    inliers: int
    edge_points: int
    residual_rms: float
    border_std: float
    confident: bool
    reasons: list = field(default_factory=list)
    k1_std: float = math.inf
    xc_std: float = math.inf
    yc_std: float = math.inf
    seconds: float = 0.0
    votes: float = 0.0
    search_k1: float = 0.0
    search_centre: tuple = (0.0, 0.0)
    levels: int = 0
    candidates: int = 0
    width: int = 0
    height: int = 0
    k2: float = 0.0
    k2_std: float = math.inf
    model_kind: str = "k1"
    bic_gain: float = 0.0
    reduced_by: float = 1.0
    centre_mode: str = "fixed"
    method: str = "edges"
    images: int = 1
    per_image: list = field(default_factory=list)

    @property
    def model(self):
        return DivisionModel(self.k1, self.xc, self.yc, self.k2)

    def to_dict(self):
        d = asdict(self)
        d["model"] = d.pop("model_kind")
        d["centre"] = d.pop("centre_mode")
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        d["search_centre"] = list(self.search_centre)
        return d


def _at_edge(m, w, h, window=CENTRE_WINDOW):
    """The centre stopped at the refinement's window (within 1 px of it)."""
    return abs(m.xc - (w - 1) / 2) > window / 2 * w - 1 or abs(m.yc - (h - 1) / 2) > window / 2 * h - 1


@dataclass
class LineFit:
    """What :func:`fit_lines` chose and why."""

    refinement: object
    centre_mode: str
    bic_gain: float
    free_std: tuple


def fit_lines(points, groups, shape, start, centre="auto", config: SearchConfig = DEFAULT_CONFIG):
    """Plumb-line fit of the division model to points of known lines.

    The one-parameter model with the centre fixed at the image centre first;
    then with the centre free, kept where ``centre`` is ``"fit"`` or, for
    ``"auto"``, where the data determine it; then k2, kept by the Bayesian
    information criterion.

    Parameters
    ----------
    points : ndarray (N, 2)
    groups : ndarray of int (N,)
        The line of each point.
    shape : (int, int)
        (height, width).
    start : DivisionModel
    centre : {"auto", "fit", "fixed"}

    Returns
    -------
    LineFit
    """
    if centre not in ("auto", "fit", "fixed"):
        raise InputError(f"centre must be auto, fit or fixed, got {centre!r}")
    h, w = shape
    e = Edges.of_points(points, shape)
    c0 = ((w - 1) / 2, (h - 1) / 2)
    best = refine(e, DivisionModel(start.k1, *c0), config, fit_centre=False, groups=groups,
                  centre_window=CENTRE_WINDOW)
    mode, free_std = "fixed", (math.inf, math.inf)
    if centre != "fixed":
        sx, sy = (start.xc, start.yc) if not _at_edge(start, w, h) else c0
        free = refine(e, DivisionModel(best.model.k1, sx, sy), config, fit_centre=True, groups=groups,
                      centre_window=CENTRE_WINDOW)
        free_std = tuple(free.param_std[1:3])
        determined = max(free_std) <= MAX_CENTRE_STD_FRACTION * min(w, h) and not _at_edge(free.model, w, h)
        if centre == "fit" or determined:
            best, mode = free, "fitted"
    fitted = mode == "fitted"
    two = refine(e, best.model, config, fit_centre=fitted, fit_k2=True, groups=groups, centre_window=CENTRE_WINDOW)
    bic = 0.0
    if not (fitted and _at_edge(two.model, w, h)):
        c1, n = robust_cost(e, groups, best.model)
        c2, _ = robust_cost(e, groups, two.model)
        if c2 > 0 and c1 > c2 and model_difference(two.model, best.model, w, h) >= MIN_K2_EFFECT_PX:
            bic = n * math.log(c1 / c2) - math.log(n)
    if bic > 0:
        best = two
    return LineFit(best, mode, bic, free_std)


def _reduced(image):
    """The frame reduced (area average) by an integer factor to at most MAX_SIDE px, and the factor.

    4K and up: lines are found on the reduced frame. Edge thresholds, smoothing and every pixel
    tolerance of the search were set at that size; at full 4K the percentile threshold falls into
    the sensor noise (and OpenCV's chessboard detector takes four times as long).
    """
    import cv2

    h0, w0 = image.shape[:2]
    factor = -(-max(h0, w0) // MAX_SIDE)
    if factor == 1:
        return image, 1
    return cv2.resize(image, (w0 // factor, h0 // factor), interpolation=cv2.INTER_AREA), factor


def observe(image, name="", centre="auto", config: SearchConfig = DEFAULT_CONFIG, engine=OpenCLVoteEngine,
            pattern=None, progress=None):
    """An image's straight lines: a chessboard's rows and columns and its edges, or the edges the search finds.

    Where OpenCV finds a chessboard (:func:`~zoomcorr.calib.grid.find_chessboard`), its rows and
    columns of corners are lines of known membership, and a first fit to them groups the image's
    edge points into lines too (the squares' sides reach the frame's border, where the corners do
    not): no voting. Elsewhere the voting search finds the model the edge points are grouped under.

    ``pattern``: (cols, rows) inner corners, ``"auto"`` / None (find the board's size), or
    ``"none"`` (use the search even where a chessboard is seen). An image file is read first.
    """
    if isinstance(image, (str, os.PathLike)):
        name = name or str(image)
        image = read_image(image)
    image = np.asarray(image)
    h0, w0 = image.shape[:2]
    small, _ = _reduced(image)
    grid = None
    if pattern != "none":
        grid = find_chessboard(small, None if pattern in (None, "auto") else pattern)
        if grid is None and pattern not in (None, "auto"):
            raise InputError(f"no {pattern[0]}x{pattern[1]} chessboard found in {name or 'the image'} "
                             "(give --pattern auto to find its size, or none to use the edges)")
    edges = detect_edges(small)
    h, w = edges.shape
    sx, sy = w0 / w, h0 / h
    o = Observation(name, np.zeros((0, 2)), np.zeros(0, int), (h0, w0), DivisionModel(0, (w0 - 1) / 2, (h0 - 1) / 2),
                    "chessboard" if grid else "edges", len(edges), 0.5 * (sx + sy), edges=edges, sx=sx, sy=sy,
                    config=config)
    if grid is not None:
        o.pattern = grid.pattern
        o.corners = ((grid.points + 0.5) * [sx, sy] - 0.5, grid.groups)
        # the first fit's model (k1, the centre held) groups the edges; the fit itself comes later
        o.start = grid.model.scaled(sx, sy)
        o.regroup(o.start)
        return o
    if len(edges) < 50:
        o.reasons = [f"fewer than 50 edge points ({len(edges)})"]
        return o
    sub = subsample(edges, config.max_points)
    # a line needs min_line_points edge points at full resolution; the subsample holds fewer
    scfg = replace(config, min_line_points=max(8, round(config.min_line_points * len(sub) / len(edges))))
    eng = engine(sub, scfg)
    res = search(eng, centre="fixed" if centre == "fixed" else "search", progress=progress)
    # Starts for the refinement: the full search's best, the best k1 at the image centre (a
    # cheap 1-D search: the coarse grid can settle on a wrong centre) and no distortion at the
    # image centre, fitted with its centre held (lines of a real photo are nearly straight
    # locally: this start groups them without trusting the votes). Of the refined answers
    # with a residual within REFINE_RMS_FACTOR of the smallest, the one with the most points
    # on lines wins: a wrong basin (the votes of texture) straightens few points badly.
    fit_c = centre != "fixed"
    starts = [(res.model, fit_c)] + ([(search(eng, centre="fixed").model, fit_c)] if fit_c else []) \
        + [(DivisionModel(0.0, (w - 1) / 2, (h - 1) / 2), False)]
    # (each start is judged after one round of the refinement; the winner gets the other two)
    refs = [(refine(edges, s, config, fit_centre=f, centre_window=CENTRE_WINDOW, rounds=1), f) for s, f in starts]
    refs = [r for r in refs if not _at_edge(r[0].model, w, h)] or refs[-1:]
    best_rms = min(r.residual_rms for r, _ in refs)
    ref, f = max((r for r in refs if r[0].residual_rms <= REFINE_RMS_FACTOR * best_rms), key=lambda r: r[0].inliers)
    ref = refine(edges, ref.model, config, fit_centre=f, centre_window=CENTRE_WINDOW, rounds=2)
    o.search_model, o.search_votes = res.model.scaled(sx, sy), res.votes
    o.levels, o.candidates = res.levels, res.candidates
    o.set_edge_groups(ref.groups)
    o.start = ref.model.scaled(sx, sy)
    if not o.lines:
        o.reasons = ["no straight lines found"]
    return o


def _residuals(obs, model):
    """Each observation's points' straightness residuals under ``model`` (px of the image)."""
    out = []
    for o in obs:
        out.append(straightness_residuals(o.points, o.groups, model, o.lines) if len(o.points) else np.zeros(0))
    return out


def _line_directions(u, groups):
    n = int(groups.max()) + 1
    return np.array([_line_fit(_moments(u[groups == q]))[1] for q in range(n) if np.sum(groups == q) >= 2])


def _orientation_spread_deg(u, groups):
    """Largest angle between the directions of the fitted lines, degrees (0..90)."""
    if len(groups) == 0 or groups.max() < 1:
        return 0.0
    d = _line_directions(u, groups)
    diff = np.abs(d[:, None] - d[None, :])
    return float(np.degrees(np.minimum(diff, np.pi - diff).max()))


def long_lines(points, groups, min_length):
    """How many point groups span at least ``min_length`` px along their line."""
    n = 0
    for q in range(int(groups.max(initial=-1)) + 1):
        p = points[groups == q]
        if len(p) < 2:
            continue
        c = p - p.mean(axis=0)
        _, _, vt = np.linalg.svd(c, full_matrices=False)
        t = c @ vt[0]
        n += int(t.max() - t.min() >= min_length)
    return n


def _concatenate(obs):
    pts, grp, off = [], [], 0
    for o in obs:
        pts.append(o.points)
        grp.append(o.groups + off)
        off += o.lines
    return np.concatenate(pts), np.concatenate(grp)


def estimate_joint(images, centre="auto", config: SearchConfig = DEFAULT_CONFIG, engine=OpenCLVoteEngine,
                   pattern=None, progress=None, names=None):
    """One model from several images of one focal length (shared k1, k2 and centre).

    Each image's lines are found on their own (:func:`observe`), then one fit
    straightens all of them. An image whose residual under the joint model is
    far above the others' (DISAGREE_FACTOR, DISAGREE_MARGIN_PX: it moved, is
    blurred, or was taken at another zoom) is flagged and left out, and the
    rest refitted.

    Parameters
    ----------
    images : sequence of ndarray or paths
        All of one frame size.
    centre : {"auto", "fit", "fixed"}
        ``"auto"``: the centre fitted where the data determine it. (``"search"``
        is taken as ``"fit"``.)
    config : SearchConfig
    engine : class
        The search's vote engine (:class:`OpenCLVoteEngine` or :class:`NumpyVoteEngine`).
    pattern : (int, int), "auto" or "none", optional
        The chessboard's inner corners (see :func:`observe`).
    progress : callable, optional
        See :func:`zoomcorr.calib.search.search`.
    names : sequence of str, optional

    Returns
    -------
    Estimate
    """
    t0 = time.perf_counter()
    centre = "fit" if centre == "search" else centre
    if centre not in ("auto", "fit", "fixed"):
        raise InputError(f"centre must be auto, fit or fixed, got {centre!r}")
    images = list(images)
    if not images:
        raise InputError("no images to estimate from")
    names = list(names) if names is not None else [str(im) if isinstance(im, (str, os.PathLike)) else f"image {i + 1}"
                                                    for i, im in enumerate(images)]
    obs = [observe(im, n, centre, config, engine, pattern, progress) for im, n in zip(images, names)]
    shapes = {o.shape for o in obs}
    if len(shapes) > 1:
        raise InputError(f"images of one estimate must be of one size, got {sorted(f'{s[1]}x{s[0]}' for s in shapes)}")
    h, w = obs[0].shape
    use = [o for o in obs if o.lines >= 1]
    per_image = [{"source": o.name, "method": o.method, "lines": o.lines, "residual_px": None,
                  "disagrees": False, **({"reasons": o.reasons} if o.reasons else {})} for o in obs]
    if sum(o.lines for o in use) < 2:
        reasons = sorted({r for o in obs for r in o.reasons}) or ["fewer than 2 straight lines"]
        return Estimate(0.0, (w - 1) / 2, (h - 1) / 2, sum(o.lines for o in obs), 0, sum(o.edge_points for o in obs),
                        math.inf, math.inf, False, reasons, seconds=time.perf_counter() - t0, width=w, height=h,
                        method=_method(obs), images=len(obs), per_image=per_image,
                        reduced_by=obs[0].scale)
    start = DivisionModel(float(np.median([o.start.k1 for o in use])),
                          *np.median([[o.start.xc, o.start.yc] for o in use], axis=0))
    fit = fit_lines(*_concatenate(use), (h, w), start, centre, config)
    # the edge points regrouped under the fitted model (it follows the lines out to the corners of
    # the frame, where the first grouping's model may not), and the fit repeated
    for o in use:
        o.regroup(fit.refinement.model)
    use = [o for o in use if o.lines >= 1]
    fit = fit_lines(*_concatenate(use), (h, w), fit.refinement.model, centre, config)
    if len(use) > 1:
        rms = np.array([np.sqrt(np.mean(r * r)) / o.scale for r, o in zip(_residuals(use, fit.refinement.model), use)])
        med = float(np.median(rms))
        bad = (rms > DISAGREE_FACTOR * med) & (rms > med + DISAGREE_MARGIN_PX)
        if bad.any() and not bad.all():
            for o in np.array(use, dtype=object)[bad]:
                per_image[obs.index(o)]["disagrees"] = True
            use = [o for o, b in zip(use, bad) if not b]
            fit = fit_lines(*_concatenate(use), (h, w), fit.refinement.model, centre, config)
    ref, m = fit.refinement, fit.refinement.model
    for o, r in zip(obs, _residuals(obs, m)):
        if len(r):
            per_image[obs.index(o)]["residual_px"] = float(np.sqrt(np.mean(r * r)) / o.scale)
    scale = float(np.mean([o.scale for o in use]))
    reasons = _reasons(use, ref, m, scale)
    std = ref.param_std if fit.centre_mode == "fitted" else (ref.param_std[0],) + fit.free_std + ref.param_std[3:]
    first = use[0]
    return Estimate(
        k1=m.k1, xc=m.xc, yc=m.yc, lines=ref.lines, inliers=ref.inliers, edge_points=sum(o.edge_points for o in obs),
        residual_rms=ref.residual_rms / scale, border_std=ref.corner_std, confident=not reasons, reasons=reasons,
        k1_std=std[0], xc_std=std[1], yc_std=std[2], seconds=time.perf_counter() - t0,
        votes=first.search_votes, search_k1=first.search_model.k1 if first.search_model else 0.0,
        search_centre=(first.search_model.xc, first.search_model.yc) if first.search_model else ((w - 1) / 2, (h - 1) / 2),
        levels=first.levels, candidates=first.candidates, width=w, height=h, k2=m.k2,
        k2_std=std[3] if len(std) > 3 else (math.inf if m.k2 else 0.0), model_kind=m.parameters,
        bic_gain=fit.bic_gain, reduced_by=scale, centre_mode=fit.centre_mode, method=_method(use), images=len(obs),
        per_image=per_image)


def _method(obs):
    kinds = {o.method for o in obs}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def _reasons(obs, ref, m, scale):
    """The confidence rules that fail (see :class:`Estimate`)."""
    h, w = obs[0].shape
    pts, grp = _concatenate(obs)
    reasons = []
    if ref.lines < MIN_LINES:
        reasons.append(f"{ref.lines} straight lines (need {MIN_LINES})")
    n_long = long_lines(pts, grp, LONG_LINE_FRACTION * min(w, h))
    if n_long < MIN_LONG_LINES:
        reasons.append(f"{n_long} lines longer than {LONG_LINE_FRACTION:.0%} of the image side (need {MIN_LONG_LINES})")
    spread = _orientation_spread_deg(m.undistort_points(pts), grp)
    if spread < MIN_ORIENTATION_SPREAD_DEG:
        reasons.append(f"lines of one orientation only ({spread:.0f} deg spread)")
    edge_obs = [o for o in obs if o.method == "edges"]
    if edge_obs:
        on = sum(len(o.points) for o in edge_obs)
        need = max(MIN_INLIERS, MIN_INLIER_FRACTION * sum(o.edge_points for o in edge_obs))
        if on < need:
            reasons.append(f"{on} of {sum(o.edge_points for o in edge_obs)} edge points on lines (need {need:.0f})")
    if not ref.corner_std / scale <= MAX_BORDER_STD_PX:
        reasons.append(f"border uncertainty {ref.corner_std / scale:.2f} px (max {MAX_BORDER_STD_PX})")
    if not ref.residual_rms / scale <= MAX_RESIDUAL_RMS_PX:
        reasons.append(f"residual {ref.residual_rms / scale:.2f} px (max {MAX_RESIDUAL_RMS_PX})")
    return reasons


def estimate(image, centre="auto", config: SearchConfig = DEFAULT_CONFIG, engine=OpenCLVoteEngine, progress=None,
             pattern=None):
    """Estimate the division model of one image from its straight lines (:func:`estimate_joint` of one).

    Parameters
    ----------
    image : ndarray, HxW or HxWxC (BGR), uint8, uint16 or float; or a path
    centre : {"auto", "fit", "fixed"}
    config : SearchConfig
    engine : class
        :class:`~zoomcorr.calib.vote_engine.OpenCLVoteEngine` or its twin ``NumpyVoteEngine``.
    progress : callable, optional
    pattern : (int, int), "auto" or "none", optional

    Returns
    -------
    Estimate
    """
    return estimate_joint([image], centre, config, engine, pattern, progress)


def model_difference(a: DivisionModel, b: DivisionModel, width, height, step=32):
    """Largest difference (px) between two corrections over the frame, up to a uniform scale and shift.

    A uniform scale and shift of the corrected image change no line's
    straightness; what is left is what one model straightens and the other
    does not.
    """
    xs, ys = np.meshgrid(np.linspace(0, width - 1, max(2, width // step)),
                         np.linspace(0, height - 1, max(2, height // step)))
    p = np.column_stack([xs.ravel(), ys.ravel()])
    ua, ub = a.undistort_points(p), b.undistort_points(p)
    ca, cb = ua.mean(axis=0), ub.mean(axis=0)
    da, db = ua - ca, ub - cb
    s = float(np.sum(da * db) / max(np.sum(db * db), 1e-300))
    return float(np.max(np.hypot(*(da - s * db).T)))


def checkpoint_rmse(true: DivisionModel, est: DivisionModel, width, height, step=16):
    """RMSE (px) between true and estimated undistortion of a grid of checkpoints.

    The paper's eq. (13), as corrected in docs/paper-errata.md:
    ``sqrt(mean((x_p - x_b)^2 + (y_p - y_b)^2))`` over checkpoints every
    ``step`` px of the distorted frame.
    """
    xs, ys = np.meshgrid(np.arange(0, width, step, dtype=float), np.arange(0, height, step, dtype=float))
    p = np.column_stack([xs.ravel(), ys.ravel()])
    d = true.undistort_points(p) - est.undistort_points(p)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def equivalent_k1(model: DivisionModel, width, height, n=200):
    """The one-parameter k1 whose correction is closest to ``model``'s over the frame, up to a uniform scale.

    For comparing a two-parameter estimate with one-parameter tools: at its
    own centre, ``1 + k1 r^2`` is fitted (least squares over radii out to the
    farthest corner) to ``s (1 + k1' r^2 + k2' r^4)``, the scale ``s`` free.
    A one-parameter model returns its own k1.
    """
    if model.k2 == 0:
        return model.k1
    r2 = np.linspace(0.0, model.r_max(width, height), n) ** 2
    a, b = np.polyfit(r2, 1 + model.k1 * r2 + model.k2 * r2 * r2, 1)[::-1]
    return float(b / a)
