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
from .edges import to_gray_float

#: The smallest board looked for when the pattern size is not given: OpenCV grows it to the
#: whole board it finds (CALIB_CB_LARGER).
MIN_PATTERN = (4, 4)
#: A row or column of the grid is used as a line with at least this many corners.
MIN_LINE_POINTS = 4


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
    import cv2

    gray = np.clip(to_gray_float(image), 0, 255).astype(np.uint8)
    h, w = gray.shape
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    if pattern is None:
        found, corners, meta = cv2.findChessboardCornersSBWithMeta(gray, MIN_PATTERN, flags | cv2.CALIB_CB_LARGER)
        if not found:
            return None
        rows, cols = meta.shape
        if min(rows, cols) < MIN_LINE_POINTS:
            return None
    else:
        cols, rows = pattern
        found, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
        if not found:
            return None
    return GridLines(*grid_lines(np.asarray(corners, np.float64).reshape(rows, cols, 2)), (h, w), (cols, rows))


def grid_lines(grid, min_points=MIN_LINE_POINTS):
    """Points and line labels of a (rows, cols, 2) grid of corners: its rows and its columns,
    each of at least ``min_points`` corners. (Not its diagonals: where OpenCV grows a board
    (CALIB_CB_LARGER) it may skip a row or a column, which leaves rows and columns straight
    but bends the diagonals.)"""
    rows, cols = grid.shape[:2]
    i, j = np.mgrid[0:rows, 0:cols]
    pts, groups, n = [], [], 0
    for key in (i, j):
        for v in np.unique(key):
            sel = key == v
            if sel.sum() >= min_points:
                pts.append(grid[sel])
                groups.append(np.full(sel.sum(), n))
                n += 1
    return np.concatenate(pts), np.concatenate(groups)
