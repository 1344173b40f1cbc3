"""One image's straight lines: a chessboard's rows and columns and its edges, or the lines the search finds.

:func:`observe` gives an :class:`Observation`: points on straight lines of the
scene and the line of each. Where the image holds a chessboard its rows and
columns of corners are those lines (:mod:`zoomcorr.calib.grid`); elsewhere
the edge-voting search finds the lines among the image's edges
(:mod:`zoomcorr.calib.search`) and the refinement groups the edge points on
them (:mod:`zoomcorr.calib.refine`). Frames over MAX_SIDE are looked at
reduced.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import numpy as np

from ..host.errors import InputError
from ..host.imageio import read_image
from ..host.model import DivisionModel
from .edges import Edges, area_reduced, detect_edges, to_frame_px
from .grid import find_chessboard
from .linefit import CENTRE_WINDOW, at_edge
from .refine import group_points, refine, straightness_residuals
from .search import DEFAULT_CONFIG, SearchConfig, search, subsample
from .vote_engine import OpenCLVoteEngine

#: The edges path keeps, of its refined starts, those within this factor of the smallest residual.
REFINE_RMS_FACTOR = 1.5
#: Frames with a longer side than this have their lines found at a reduced size.
MAX_SIDE = 2048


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
        pts = to_frame_px(self.edges.points[sel], self.sx, self.sy)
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


def _reduced(image):
    """The frame reduced (area average) by an integer factor to at most MAX_SIDE px, and the factor.

    4K and up: lines are found on the reduced frame. Edge thresholds, smoothing and every pixel
    tolerance of the search were set at that size; at full 4K the percentile threshold falls into
    the sensor noise (and OpenCV's chessboard detector takes four times as long).
    """
    factor = -(-max(image.shape[:2]) // MAX_SIDE)
    return (image, 1) if factor == 1 else (area_reduced(image, factor), factor)


def search_edges(edges, centre="auto", config: SearchConfig = DEFAULT_CONFIG, engine=OpenCLVoteEngine,
                 progress=None):
    """The voting search over ``edges`` and the refinement of its best start: (search result,
    :class:`~zoomcorr.calib.refine.Refinement`), both in the edges' px."""
    h, w = edges.shape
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
    refs = [r for r in refs if not at_edge(r[0].model, w, h)] or refs[-1:]
    best_rms = min(r.residual_rms for r, _ in refs)
    ref, f = max((r for r in refs if r[0].residual_rms <= REFINE_RMS_FACTOR * best_rms), key=lambda r: r[0].inliers)
    ref = refine(edges, ref.model, config, fit_centre=f, centre_window=CENTRE_WINDOW, rounds=2,
                 first_groups=ref.groups)
    return res, ref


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
        o.corners = (to_frame_px(grid.points, sx, sy), grid.groups)
        # the first fit's model (k1, the centre held) groups the edges; the fit itself comes later
        o.start = grid.model.scaled(sx, sy)
        o.regroup(o.start)
        return o
    if len(edges) < 50:
        o.reasons = [f"fewer than 50 edge points ({len(edges)})"]
        return o
    res, ref = search_edges(edges, centre, config, engine, progress)
    o.search_model, o.search_votes = res.model.scaled(sx, sy), res.votes
    o.levels, o.candidates = res.levels, res.candidates
    o.set_edge_groups(ref.groups)
    o.start = ref.model.scaled(sx, sy)
    if not o.lines:
        o.reasons = ["no straight lines found"]
    return o


def residuals(obs, model):
    """Each observation's points' straightness residuals under ``model`` (px of the image)."""
    out = []
    for o in obs:
        out.append(straightness_residuals(o.points, o.groups, model, o.lines) if len(o.points) else np.zeros(0))
    return out


def concatenate(obs):
    pts, grp, off = [], [], 0
    for o in obs:
        pts.append(o.points)
        grp.append(o.groups + off)
        off += o.lines
    return np.concatenate(pts), np.concatenate(grp)
