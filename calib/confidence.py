"""When to trust an estimate: the confidence rules and their reasons (README "Confidence").

An estimate is confident when none of the rules fails; :func:`reasons` says
which failed, in words a user can act on.
"""

from __future__ import annotations

import numpy as np

from .observe import concatenate
from .refine import group_scatter


#: Confidence rules (see :class:`Estimate` and README "Confidence").
MIN_LINES = 4
MIN_INLIERS = 300
MIN_INLIER_FRACTION = 0.05
MAX_BORDER_STD_PX = 1.25
MAX_RESIDUAL_RMS_PX = 0.6
MIN_ORIENTATION_SPREAD_DEG = 20.0
MIN_LONG_LINES = 4
LONG_LINE_FRACTION = 0.25  # of the shorter image side


def _line_directions(u, groups):
    """Direction (radians, 0..pi) of the total-least-squares line of every group of at least 2 points: the
    :func:`~zoomcorr.calib.refine.line_fit` direction, for all groups at once (a check pools hundreds)."""
    n = int(groups.max()) + 1
    count = np.bincount(groups, minlength=n).astype(np.float64)
    _, _, sxx, sxy, syy = group_scatter(u[:, 0], u[:, 1], groups, n, np.maximum(count, 1))
    return ((0.5 * np.arctan2(2 * sxy, sxx - syy)) % np.pi)[count >= 2]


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


def reasons(obs, ref, m, scale):
    """The confidence rules that fail for an estimate from ``obs`` (see :class:`~zoomcorr.calib.estimate.Estimate`)."""
    h, w = obs[0].shape
    pts, grp = concatenate(obs)
    failed = []
    if ref.lines < MIN_LINES:
        failed.append(f"{ref.lines} straight lines (need {MIN_LINES})")
    n_long = long_lines(pts, grp, LONG_LINE_FRACTION * min(w, h))
    if n_long < MIN_LONG_LINES:
        failed.append(f"{n_long} lines longer than {LONG_LINE_FRACTION:.0%} of the image side (need {MIN_LONG_LINES})")
    spread = _orientation_spread_deg(m.undistort_points(pts), grp)
    if spread < MIN_ORIENTATION_SPREAD_DEG:
        failed.append(f"lines of one orientation only ({spread:.0f} deg spread)")
    edge_obs = [o for o in obs if o.method == "edges"]
    if edge_obs:
        on = sum(len(o.points) for o in edge_obs)
        need = max(MIN_INLIERS, MIN_INLIER_FRACTION * sum(o.edge_points for o in edge_obs))
        if on < need:
            failed.append(f"{on} of {sum(o.edge_points for o in edge_obs)} edge points on lines (need {need:.0f})")
    if not ref.corner_std / scale <= MAX_BORDER_STD_PX:
        failed.append(f"border uncertainty {ref.corner_std / scale:.2f} px (max {MAX_BORDER_STD_PX})")
    if not ref.residual_rms / scale <= MAX_RESIDUAL_RMS_PX:
        failed.append(f"residual {ref.residual_rms / scale:.2f} px (max {MAX_RESIDUAL_RMS_PX})")
    return failed
