"""Known-grid templates: a chessboard's rows and columns as collinear point sets.

A chessboard's inner corners, found with sub-pixel accuracy by OpenCV's
``findChessboardCornersSB``, lie on straight lines in the scene: every row
and every column of corners. Their membership is known, so the plumb-line
fit needs no Hough transform and no voting: :func:`find_chessboard` gives the
points and their line of each, and :mod:`zoomcorr.calib.estimate` fits the
model to them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..host.errors import InputError
from .edges import area_reduced, to_frame_px, to_gray_float

#: The smallest board looked for when the pattern size is not given: OpenCV grows it to the
#: whole board it finds (CALIB_CB_LARGER).
MIN_PATTERN = (4, 4)
RNG_SEED = 20150
#: Frames with a side this long are searched for a board at half size first (see find_chessboard).
GATE_SIDE = 1280
#: A row or column of the grid is used as a line with at least this many corners.
MIN_LINE_POINTS = 4
#: A detection is a board with at least MIN_GRID_LINES lines in each direction, straight to
#: GRID_MAX_RMS_PX (median RMS under a first fit).
MIN_GRID_LINES, GRID_MAX_RMS_PX = 3, 2.0
#: ... and where it turns by at most this much (degrees) from one corner to the next (a
#: distorted straight line bends gently; a row OpenCV assembled wrongly zigzags).
MAX_TURN_DEG = 8.0


@dataclass(frozen=True)
class GridLines:
    """Points known to lie on straight lines of the scene.

    Attributes
    ----------
    points : ndarray, float64, shape (N, 2)
        (x, y) px; a chessboard corner appears once per line it lies on (its row and its column).
    groups : ndarray of int, shape (N,)
        The line of each point.
    shape : (int, int)
        Image (height, width).
    pattern : (int, int)
        Inner corners (columns, rows) of the board.
    """

    points: np.ndarray
    groups: np.ndarray
    shape: tuple
    pattern: tuple
    #: a first fit's model (k1, the centre held at the image centre), and the lines' median RMS under it
    model: object = None
    rms: float = 0.0

    @property
    def lines(self):
        return int(self.groups.max()) + 1 if len(self.groups) else 0


def parse_pattern(text):
    """``"COLSxROWS"`` (inner corners, e.g. ``9x6``) -> (cols, rows)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m or min(int(m.group(1)), int(m.group(2))) < MIN_LINE_POINTS:
        raise InputError(f"pattern must be COLSxROWS inner corners, each at least 4 (e.g. 9x6), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def find_chessboard(image, pattern=None):
    """The chessboard's rows and columns of corners, or None where the image holds none.

    Parameters
    ----------
    image : ndarray, HxW or HxWxC
    pattern : (int, int), optional
        Inner corners (columns, rows). Without it the board's size is found:
        the search starts from the smallest board and takes the whole one.

    Returns
    -------
    GridLines or None
    """
    gray = np.clip(to_gray_float(image), 0, 255).astype(np.uint8)
    h, w = gray.shape
    # OpenCV's plain detection decides whether a board is there; its CALIB_CB_ACCURACY
    # detection places the corners better. Each now and then returns part of the board (or
    # mixes two columns on strongly distorted frames), so both run, and from GATE_SIDE up both
    # on the frame at half size (on a frame without a board a full-size search costs several
    # times as much for nothing, and the accurate one at full size was most of a chessboard's
    # estimate), with the plain one at full size as a third (it finds more of the board). A
    # detection's lines (wrong ones pruned, see prune_lines) must be at least MIN_GRID_LINES in
    # two directions, straight to GRID_MAX_RMS_PX under a first fit (a grid of thin lines can
    # pass for a board, its crossings for corners, and come out torn); the detection with the
    # most lines is kept, the straightest of those with as many. OpenCV's detector draws
    # random numbers: seeded, one image always gives one answer.
    steps = [(gray, False), (gray, True)]
    if max(h, w) >= GATE_SIDE:
        half = area_reduced(gray, 2)
        steps = [(half, False), (half, True), (gray, False)]
    found = []
    for n, (g, accurate) in enumerate(steps):
        got = _detect(g, pattern, accurate)
        lines = None if got is None else \
            _board_lines(to_frame_px(got[0].reshape(-1, 2), w / g.shape[1], h / g.shape[0]), *got[1:], (h, w))
        if lines is not None:
            found.append(lines)
        elif n == 0:
            return None
    return max(found, key=lambda g: (g.lines, -g.rms))


def _detect(gray, pattern, accurate=False):
    """OpenCV's detection, seeded: (corners, rows, cols), or None where it finds no board of at
    least MIN_LINE_POINTS corners each way. ``accurate``: with CALIB_CB_ACCURACY."""
    import cv2

    flags = cv2.CALIB_CB_EXHAUSTIVE | (cv2.CALIB_CB_ACCURACY if accurate else 0)
    cv2.setRNGSeed(RNG_SEED)
    if pattern is None:
        ok, corners, meta = cv2.findChessboardCornersSBWithMeta(gray, MIN_PATTERN, flags | cv2.CALIB_CB_LARGER)
        rows, cols = meta.shape if ok else (0, 0)
    else:
        cols, rows = pattern
        ok, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    return (corners, rows, cols) if ok and min(rows, cols) >= MIN_LINE_POINTS else None


def _board_lines(corners, rows, cols, shape):
    """A detection's GridLines, or None where they do not make a board (see find_chessboard)."""
    pts, groups = grid_lines(np.asarray(corners, np.float64).reshape(rows, cols, 2))
    if len(pts) == 0:
        return None
    pts, groups, rms, model, directions = prune_lines(pts, groups, shape)
    if rms > GRID_MAX_RMS_PX or min(directions) < MIN_GRID_LINES:
        return None
    return GridLines(pts, groups, shape, (cols, rows), model, rms)


#: A line whose RMS distance to straightness under the first fit exceeds PRUNE_FACTOR times the
#: lines' median and PRUNE_MIN_PX is dropped (corners assembled into a wrong row).
PRUNE_FACTOR, PRUNE_MIN_PX = 4.0, 1.0


def prune_lines(points, groups, shape):
    """Lines of corners kept after a first fit (k1, centre at the image centre): their points and
    labels, their median RMS (px), the fit's model, and how many of them run nearer the x axis and
    how many nearer the y axis."""
    from ..host.model import DivisionModel
    from .edges import Edges
    from .refine import refine, straightness_residuals

    h, w = shape
    n = int(groups.max()) + 1
    fit = refine(Edges.of_points(points, shape), DivisionModel(0.0, (w - 1) / 2, (h - 1) / 2), fit_centre=False,
                 groups=groups)
    r = straightness_residuals(points, groups, fit.model, n)
    rms = np.sqrt(np.bincount(groups, r * r, n) / np.bincount(groups, minlength=n))
    med = float(np.median(rms))
    keep = rms <= max(PRUNE_FACTOR * med, PRUNE_MIN_PX)
    sel = keep[groups]
    relabel = np.cumsum(keep) - 1
    ends = np.array([np.ptp(points[groups == q], axis=0) for q in np.flatnonzero(keep)])
    along_x = int(np.sum(ends[:, 0] >= ends[:, 1]))
    return (points[sel], relabel[groups[sel]], float(np.median(rms[keep])), fit.model,
            (along_x, len(ends) - along_x))


def grid_lines(grid, min_points=MIN_LINE_POINTS):
    """Points and line labels of a (rows, cols, 2) grid of corners: its rows and its columns,
    each of at least ``min_points`` corners and turning by at most MAX_TURN_DEG from one
    corner to the next. Where OpenCV grows a board (CALIB_CB_LARGER) it may skip a row or a
    column (rows and columns stay straight, so the diagonals are not used) or, now and
    then, mix two columns into one: such a line zigzags, and is dropped."""
    rows, cols = grid.shape[:2]
    pts, groups, n = [], [], 0
    for line in [grid[r] for r in range(rows)] + [grid[:, c] for c in range(cols)]:
        if len(line) >= min_points and max_turn_deg(line) <= MAX_TURN_DEG:
            pts.append(line)
            groups.append(np.full(len(line), n))
            n += 1
    if not pts:
        return np.zeros((0, 2)), np.zeros(0, int)
    return np.concatenate(pts), np.concatenate(groups)


def max_turn_deg(line):
    """Largest turn (degrees) between consecutive segments of a polyline."""
    d = np.diff(line, axis=0)
    a = np.arctan2(d[:, 1], d[:, 0])
    t = np.abs(np.angle(np.exp(1j * np.diff(a))))
    return float(np.degrees(t.max())) if len(t) else 0.0
