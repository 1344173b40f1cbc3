"""Least-squares refinement of the search's result (beyond the paper).

Starting from the best grid candidate, (k1, xc, yc) are fitted by
Levenberg-Marquardt to make the inlier edge points straight: the residual of
a point is its distance to the total-least-squares line of its group, both
in undistorted coordinates, converted back to distorted pixels (divided by
the map's stretch across the line) so that compressing the image cannot
shrink the residuals. The lines are re-fitted at every evaluation, the point
groups re-formed between rounds, outliers down-weighted (Huber), and steps
that would reach the model's pole are refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..host.model import DivisionModel
from .edges import Edges
from .search import (HoughFrame, SearchConfig, hough_bins, hough_lines, line_membership, line_votes,
                     undistorted_edges)


@dataclass
class Refinement:
    """The refined model and what the fit saw."""

    model: DivisionModel
    lines: int
    inliers: int
    residual_rms: float
    corner_std: float  # px of the distorted image, at the frame's corners and edge midpoints
    rounds: int
    groups: np.ndarray
    param_std: tuple = (math.inf, math.inf, math.inf)  # standard deviations of k1 (px^-2), xc, yc (px)  # line index of every edge point (-1: not an inlier)


#: Lines the refinement takes from the Hough transform (more than the search's
#: top_n: every long straight edge adds a constraint).
REFINE_TOP_N = 64


def group_points(edges: Edges, model: DivisionModel, config: SearchConfig, min_points=20, max_gap=8.0):
    """Inliers of the lines found under ``model``: a segment index per edge point (-1: none).

    Each line's inliers are split where consecutive points along the line lie
    more than ``max_gap`` px apart; segments under ``min_points`` are dropped.
    """
    config = replace(config, top_n=max(config.top_n, REFINE_TOP_N))
    h, w = edges.shape
    frame = HoughFrame.for_image(w, h, config.rho_step)
    pts = np.column_stack([edges.points, edges.normals])
    x, y, beta, valid, scale = undistorted_edges(pts, model, frame)
    bins = hough_bins(x, y, beta, valid, config, frame)
    lines, peaks = hough_lines(bins, config, frame)
    member = line_membership(bins, peaks, config, frame)
    votes = line_votes(x, y, beta, member, lines, config, scale)
    groups = np.where(votes > 0, member, -1)
    d = edges.points - model.centre
    kr2 = model.k1 * np.sum(d * d, axis=1)
    stretch = np.maximum(1 / (1 + kr2), (1 - kr2) / (1 + kr2) ** 2)
    # A Hough line can gather separate segments that only look collinear
    # under a wrong model; split each group at gaps along the line so that a
    # group is one connected edge.
    out = np.full(len(groups), -1)
    n_out = 0
    for q in range(len(lines)):
        idx = np.flatnonzero(groups == q)
        if len(idx) < min_points:
            continue
        t = -x[idx] * math.sin(lines[q, 0]) + y[idx] * math.cos(lines[q, 0])
        order = np.argsort(t)
        # the gap is measured in distorted pixels: divide by the map's stretch
        s_ = stretch[idx[order]]
        cuts = np.flatnonzero(np.diff(t[order]) > max_gap * np.maximum(s_[1:], s_[:-1])) + 1
        for seg in np.split(idx[order], cuts):
            if len(seg) >= min_points:
                out[seg] = n_out
                n_out += 1
    return out


def straightness_residuals(points, groups, model: DivisionModel, n_groups):
    """Signed distance (distorted px) of each point to its group's fitted line, after undistortion."""
    u = model.undistort_points(points)
    cnt = np.bincount(groups, minlength=n_groups).astype(float)
    mx = np.bincount(groups, u[:, 0], n_groups) / cnt
    my = np.bincount(groups, u[:, 1], n_groups) / cnt
    dx, dy = u[:, 0] - mx[groups], u[:, 1] - my[groups]
    sxx = np.bincount(groups, dx * dx, n_groups)
    syy = np.bincount(groups, dy * dy, n_groups)
    sxy = np.bincount(groups, dx * dy, n_groups)
    # normal of the TLS line: eigenvector of the smaller eigenvalue of the scatter
    theta = 0.5 * np.arctan2(2 * sxy, sxx - syy) + np.pi / 2
    nx, ny = np.cos(theta)[groups], np.sin(theta)[groups]
    dist = dx * nx + dy * ny
    # stretch of the map across the line at the point: |J n|, J = g I + h d d^T
    d = points - model.centre
    r2 = np.sum(d * d, axis=1)
    g = 1.0 / (1.0 + model.k1 * r2)
    h = -2.0 * model.k1 * g * g
    dn = d[:, 0] * nx + d[:, 1] * ny
    jx, jy = g * nx + h * dn * d[:, 0], g * ny + h * dn * d[:, 1]
    return dist / np.hypot(jx, jy)


def refine(edges: Edges, start: DivisionModel, config: SearchConfig = SearchConfig(), fit_centre=True,
           rounds=3, iterations=30, huber=1.0, max_k1_fraction=0.98, centre_window=0.2):
    """Levenberg-Marquardt fit of (k1[, xc, yc]) that straightens the inlier edges.

    Parameters
    ----------
    edges : Edges
        All edge points of the image.
    start : DivisionModel
        The search's best candidate.
    fit_centre : bool
        Fit the centre too, or keep ``start``'s.
    rounds : int
        Re-form the point groups this many times.
    huber : float
        Residuals beyond this (px) are down-weighted.
    max_k1_fraction : float
        Steps to ``|k1| >= max_k1_fraction * K_max`` are refused (the pole).
    centre_window : float
        Steps that take the centre out of the central ``centre_window`` of
        the width and height are refused (twice the search's window).

    Returns
    -------
    Refinement
    """
    h, w = edges.shape
    R = math.hypot(w, h) / 2

    def model_of(theta):
        if fit_centre:
            return DivisionModel(theta[0] / R ** 2, theta[1] * R, theta[2] * R)
        return DivisionModel(theta[0] / R ** 2, start.xc, start.yc)

    def allowed(m):
        if abs(m.xc - (w - 1) / 2) > centre_window / 2 * w or abs(m.yc - (h - 1) / 2) > centre_window / 2 * h:
            return False
        return abs(m.k1) < max_k1_fraction * m.k1_limit(w, h)

    theta = np.array([start.k1 * R ** 2, start.xc / R, start.yc / R] if fit_centre else [start.k1 * R ** 2])
    model = start
    groups = group_points(edges, model, config)
    info = (0, np.inf)
    for rnd in range(rounds):
        sel = groups >= 0
        n_groups = int(groups.max()) + 1 if sel.any() else 0
        if n_groups < 2 or sel.sum() < 3 * len(theta) + 2 * n_groups:
            break
        pts, grp = edges.points[sel], groups[sel]

        def residuals(t):
            return straightness_residuals(pts, grp, model_of(t), n_groups)

        lam = 1e-3
        r = residuals(theta)
        for _ in range(iterations):
            wgt = np.where(np.abs(r) <= huber, 1.0, huber / np.maximum(np.abs(r), 1e-12))
            cost = np.sum(wgt * r * r)
            J = np.empty((len(r), len(theta)))
            for k in range(len(theta)):
                step = 1e-7 * max(1.0, abs(theta[k]))
                tp = theta.copy()
                tp[k] += step
                J[:, k] = (residuals(tp) - r) / step
            A = J.T @ (wgt[:, None] * J)
            g = J.T @ (wgt * r)
            improved = False
            for _ in range(10):
                try:
                    delta = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), g)
                except np.linalg.LinAlgError:
                    lam *= 10
                    continue
                cand = theta + delta
                if allowed(model_of(cand)):
                    rc = residuals(cand)
                    if np.sum(wgt * rc * rc) < cost:
                        theta, r = cand, rc
                        lam = max(lam / 3, 1e-9)
                        improved = True
                        break
                lam *= 10
            if not improved or np.max(np.abs(delta)) < 1e-12:
                break
        model = model_of(theta)
        info = (len(r), A, wgt, r)
        groups = group_points(edges, model, config)
    # uncertainty of the corrected border from the parameters' covariance
    corner_std = math.inf
    rms = math.inf
    param_std = (math.inf, math.inf, math.inf)
    if isinstance(info[1], np.ndarray):
        m_pts, A, wgt, r = info
        n_groups = int(groups.max()) + 1 if (groups >= 0).any() else 0
        dof = max(1, m_pts - len(theta) - 2 * n_groups)
        sigma2 = float(np.sum(wgt * r * r) / dof)
        rms = float(np.sqrt(np.mean(r * r)))
        try:
            cov = sigma2 * np.linalg.inv(A)
            sd = np.sqrt(np.maximum(np.diag(cov), 0))
            param_std = (float(sd[0] / R ** 2),) + ((float(sd[1] * R), float(sd[2] * R)) if fit_centre else (0.0, 0.0))
            border = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1],
                               [(w - 1) / 2, 0], [0, (h - 1) / 2]], float)
            base = model.undistort_points(border)
            Jc = np.empty((len(border), 2, len(theta)))
            for k in range(len(theta)):
                step = 1e-7 * max(1.0, abs(theta[k]))
                tp = theta.copy()
                tp[k] += step
                Jc[:, :, k] = (model_of(tp).undistort_points(border) - base) / step
            var = np.einsum("nik,kl,nil->n", Jc, cov, Jc)
            # in distorted pixels: divide by the map's radial stretch dr_u/dr_d there
            d = border - model.centre
            kr2 = model.k1 * np.sum(d * d, axis=1)
            stretch = (1 - kr2) / (1 + kr2) ** 2
            corner_std = float(np.sqrt(np.max(var / stretch ** 2)))
        except np.linalg.LinAlgError:
            pass
    n_lines = int(groups.max()) + 1 if (groups >= 0).any() else 0
    return Refinement(model, n_lines, int((groups >= 0).sum()), rms, corner_std, rounds, groups, param_std)
