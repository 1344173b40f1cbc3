"""Least-squares refinement of the search's result (beyond the paper).

Starting from the best grid candidate, (k1[, k2], xc, yc) are fitted by
Levenberg-Marquardt to make the inlier edge points straight (the plumb-line
fit of the two-parameter division model, as IPOL 2016 does after its Hough
search): the residual of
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
from .hough import (
    HoughFrame,
    hough_bins,
    hough_lines,
    line_membership,
    line_votes,
    undistorted_edges,
)
from .search import DEFAULT_CONFIG, SearchConfig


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
    #: standard deviations of k1 (px^-2), xc, yc (px)[, k2 (px^-4) where fitted]
    param_std: tuple = (math.inf, math.inf, math.inf)


#: Lines the refinement takes from the Hough transform (more than the search's
#: top_n: every long straight edge adds a constraint).
REFINE_TOP_N = 64


def group_points(edges: Edges, model: DivisionModel, config: SearchConfig, min_points=20, max_gap=20.0):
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
    dx, dy = edges.points[:, 0] - model.xc, edges.points[:, 1] - model.yc
    r2 = dx * dx + dy * dy
    stretch = np.maximum(1 / model.denominator(r2), model.radial_stretch(r2))
    # A Hough line can gather separate segments that only look collinear
    # under a wrong model; split each group at gaps along the line so that a
    # group is one connected edge.
    return merge_collinear(np.column_stack([x, y]), _segments(x, y, edges.normals, groups, lines[:, 0],
                                                              stretch, min_points, max_gap))


#: A segment is two edges (the two sides of a thin line) where one straight line fits it to
#: more than POLARITY_SPLIT_PX (RMS, px) and over twice as badly as its dark-to-light and
#: light-to-dark points each (a chessboard's row edge, whose polarity alternates along one
#: line, stays one group). A side too short to be a line is dropped.
POLARITY_SPLIT_PX = 0.3


def _segments(x, y, normals, groups, theta, stretch, min_points, max_gap):
    """Each line's inliers cut into segments at gaps along the line, each segment split by
    polarity where it is two edges (POLARITY_SPLIT_PX): a group index per point, numbered in the
    order of the lines, of the segments along each line and of the sides (dark-to-light first),
    groups under ``min_points`` dropped (-1).

    All lines at once: the points sorted by (line, position along it), the segments as runs of
    that order, their moments as sums over the runs.
    """
    out = np.full(len(groups), -1)
    count = np.bincount(groups[groups >= 0], minlength=len(theta))
    idx = np.flatnonzero(groups >= 0)
    idx = idx[count[groups[idx]] >= min_points]
    if len(idx) == 0:
        return out
    # the lines' directions by math.sin / math.cos, one line at a time (NumPy's may round otherwise)
    sin = np.array([math.sin(a) for a in theta.tolist()])
    cos = np.array([math.cos(a) for a in theta.tolist()])
    g = groups[idx]
    t = -x[idx] * sin[g] + y[idx] * cos[g]
    order = np.lexsort((t, g))
    idx, g, t = idx[order], g[order], t[order]
    # the gap is measured in distorted pixels: divide by the map's stretch
    s_ = stretch[idx]
    cut = (np.diff(g) != 0) | (np.diff(t) > max_gap * np.maximum(s_[1:], s_[:-1]))
    starts = np.flatnonzero(np.concatenate([[True], cut]))
    seg = np.cumsum(np.concatenate([[True], cut])) - 1
    up = normals[idx, 0] * cos[g] + normals[idx, 1] * sin[g] > 0
    ux, uy = x[idx], y[idx]
    terms = (np.ones(len(idx)), ux, uy, ux * ux, ux * uy, uy * uy)
    every = [np.add.reduceat(v, starts) for v in terms]
    ups, downs = ([np.add.reduceat(np.where(side, v, 0.0), starts) for v in terms] for side in (up, ~up))
    n, n_up = every[0], ups[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        both = line_rms(every)
        split = (n_up >= 3) & (n - n_up >= 3) & (both > POLARITY_SPLIT_PX) \
            & (both > 2 * np.maximum(line_rms(ups), line_rms(downs)))
    # two slots per segment: the whole segment (or its dark-to-light side), its other side
    size = np.column_stack([np.where(split, n_up, n), np.where(split, n - n_up, 0)])
    kept = size >= min_points
    label = np.where(kept, np.cumsum(kept.ravel()).reshape(kept.shape) - 1, -1)
    out[idx] = label[seg, (split[seg] & ~up).astype(int)]
    return out


#: Segments in directions within MERGE_ANGLE_DEG are one line where one straight line fits
#: all their points to MERGE_RMS_PX (RMS distance, px).
MERGE_RMS_PX = 0.4
MERGE_ANGLE_DEG = 1.0


def _covariance(n, sx, sy, sxx, sxy, syy):
    """The points' covariance (cxx, cxy, cyy) from their moments (Python floats or arrays)."""
    return sxx / n - (sx / n) ** 2, sxy / n - sx * sy / n ** 2, syy / n - (sy / n) ** 2


def _least_variance(cxx, cxy, cyy, sqrt, maximum):
    """The covariance's smaller eigenvalue (the mean squared distance to the total-least-squares line),
    with the ``sqrt`` and ``maximum`` of Python floats or of arrays."""
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    return maximum(tr / 2 - sqrt(maximum(tr * tr / 4 - det, 0.0)), 0.0)


def line_fit(mom):
    """RMS distance of the points behind moments ``mom`` ([n, sum x, sum y, sum xx, sum xy, sum yy],
    Python floats: it runs in loops, where NumPy scalars cost more than the arithmetic) to their
    total-least-squares line, and its direction."""
    cxx, cxy, cyy = _covariance(*mom)
    return math.sqrt(_least_variance(cxx, cxy, cyy, math.sqrt, max)), (0.5 * math.atan2(2 * cxy, cxx - cyy)) % math.pi


def line_rms(mom):
    """:func:`line_fit`'s RMS distance for many point sets at once (``mom``: six arrays)."""
    return np.sqrt(_least_variance(*_covariance(*mom), np.sqrt, np.maximum))


def merge_collinear(u, groups):
    """Join point groups that lie on one straight line (undistorted points ``u``).

    The Hough transform and the gaps split a long line into several groups
    (crossing lines interrupt it, a line slightly curved under a wrong model
    falls into several bins); as one group it counts as one long line and
    costs the fit one line's parameters, not several. Groups in directions
    within ``MERGE_ANGLE_DEG`` are joined where one straight line fits the
    points of both to ``MERGE_RMS_PX``; chains of such joins become one
    group, each join checked on everything joined so far (so the two sides
    of a thin line, a few pixels apart, stay apart however short their
    pieces are).
    """
    n = int(groups.max()) + 1 if (groups >= 0).any() else 0
    if n < 2:
        return groups
    sel = groups >= 0
    g, ux, uy = groups[sel], u[sel, 0], u[sel, 1]
    mom = np.column_stack([np.bincount(g, v, n) for v in (np.ones(len(g)), ux, uy, ux * ux, ux * uy, uy * uy)])
    acc = mom.tolist()   # Python floats: line_fit runs in the loops below
    angle = np.array([line_fit(m)[1] for m in acc])
    # the groups within MERGE_ANGLE_DEG of each (directions wrap at pi)
    diff = np.abs(angle[:, None] - angle[None, :])
    near = [np.flatnonzero(row).tolist() for row in np.minimum(diff, math.pi - diff) < math.radians(MERGE_ANGLE_DEG)]
    parent = list(range(n))

    def root(q):
        while parent[q] != q:
            parent[q] = parent[parent[q]]
            q = parent[q]
        return q

    for a in np.argsort(-mom[:, 0]).tolist():   # longest groups first
        for b in near[a]:
            ra, rb = root(a), root(b)
            if ra == rb:
                continue
            both = [p + q for p, q in zip(acc[ra], acc[rb])]
            if line_fit(both)[0] <= MERGE_RMS_PX:
                parent[rb] = ra
                acc[ra] = both
    roots = np.array([root(q) for q in range(n)])
    _, relabel = np.unique(roots, return_inverse=True)
    out = groups.copy()
    out[sel] = relabel[groups[sel]]
    return out


def group_scatter(x, y, groups, n_groups, count):
    """Each point's offset from its group's mean, and each group's scatter (sums of dx dx, dx dy, dy dy).

    ``count``: the groups' point counts (at least 1 where a group may be empty)."""
    dx = x - (np.bincount(groups, x, n_groups) / count)[groups]
    dy = y - (np.bincount(groups, y, n_groups) / count)[groups]
    return (dx, dy, np.bincount(groups, dx * dx, n_groups), np.bincount(groups, dx * dy, n_groups),
            np.bincount(groups, dy * dy, n_groups))


class Straightness:
    """Straightness residuals of fixed points on known lines, for one model or several.

    The residual of a point is its signed distance to the total-least-squares
    line of its group, both undistorted, divided by the map's stretch across
    the line there (so in distorted px). The lines are refitted for every
    model. Distances to a fitted line do not depend on where the undistorted
    points sit, so the centre is not added back.

    Parameters
    ----------
    points : ndarray (N, 2)
        Distorted points, px.
    groups : ndarray of int (N,)
        The line of each point, 0 .. n_groups - 1.
    n_groups : int
    """

    def __init__(self, points, groups, n_groups):
        p = np.asarray(points, dtype=np.float64)
        self.points, self.x, self.y = p, np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
        self.groups, self.n_groups = np.asarray(groups), int(n_groups)
        self.count = np.bincount(self.groups, minlength=self.n_groups).astype(np.float64)

    def __call__(self, model: DivisionModel):
        """The residuals (N,) under ``model``."""
        return self.at(model.k1, model.k2, model.xc, model.yc)

    def of(self, coefficients):
        """The residuals (M, N) under M models, rows of (k1, k2, xc, yc).

        One model at a time: evaluated as stacked (M, N) arrays, the rows
        took longer here than one after another (larger temporaries)."""
        return np.array([self.at(*c) for c in np.asarray(coefficients, dtype=np.float64)])

    def at(self, k1, k2, xc, yc):
        """The residuals (N,) under the model of these coefficients (no DivisionModel to validate)."""
        g_, n = self.groups, self.n_groups
        dx0, dy0 = self.x - xc, self.y - yc
        r2 = dx0 * dx0 + dy0 * dy0
        denom = 1.0 + r2 * (k1 + k2 * r2)
        if not (denom > 0).all():
            DivisionModel(k1, xc, yc, k2).undistort_points(self.points)   # raises its DomainError
        g = 1.0 / denom
        dx, dy, sxx, sxy, syy = group_scatter(dx0 * g, dy0 * g, g_, n, self.count)
        # normal of the TLS line: eigenvector of the smaller eigenvalue of the scatter
        theta = 0.5 * np.arctan2(2 * sxy, sxx - syy) + np.pi / 2
        nx, ny = np.cos(theta)[g_], np.sin(theta)[g_]
        dist = dx * nx + dy * ny
        # stretch of the map across the line at the point: |J n|, J = g I + h d d^T, so
        # |J n|^2 = g^2 + (d.n)^2 h (2 g + h r^2)
        h = -2.0 * (k1 + 2.0 * k2 * r2) * g * g
        dn = dx0 * nx + dy0 * ny
        return dist / np.sqrt(g * g + dn * dn * h * (2.0 * g + h * r2))


def straightness_residuals(points, groups, model: DivisionModel, n_groups):
    """Signed distance (distorted px) of each point to its group's fitted line, after undistortion
    (:class:`Straightness`, once)."""
    return Straightness(points, groups, n_groups)(model)


def _parameterisation(start: DivisionModel, fit_centre, fit_k2, R):
    """theta <-> coefficients (k1, k2, xc, yc): theta is k1 R^2, [k2 R^4], [xc / R, yc / R] (all of order 1).

    Returns theta, ``coefficients(thetas)`` (rows of theta to rows of coefficients) and ``model_of(theta)``.
    """
    def coefficients(t):
        t = np.atleast_2d(t)
        out = np.tile([start.k1, start.k2, start.xc, start.yc], (len(t), 1))
        out[:, 0] = t[:, 0] / R ** 2
        if fit_k2:
            out[:, 1] = t[:, 1] / R ** 4
        if fit_centre:
            out[:, 2:] = t[:, -2:] * R
        return out

    def model_of(t):
        k1, k2, xc, yc = coefficients(t)[0]
        return DivisionModel(k1, xc, yc, k2)

    theta = [start.k1 * R ** 2] + ([start.k2 * R ** 4] if fit_k2 else []) \
        + ([start.xc / R, start.yc / R] if fit_centre else [])
    return np.array(theta), coefficients, model_of


def _thinned_per_group(idx, grp, n_groups, thin):
    """``idx`` thinned within each group: ranks 0, thin, 2 thin, ... of the group's points, and its middle
    and last (so that a group of at least 3 keeps 3, and every group its extent)."""
    order = np.argsort(grp, kind="stable")
    g = grp[order]
    count = np.bincount(g, minlength=n_groups)
    rank = np.arange(len(g)) - (np.cumsum(count) - count)[g]
    keep = (rank % thin == 0) | (rank == count[g] - 1) | (rank == count[g] // 2)
    return np.sort(idx[order[keep]])


def _steps(theta):
    """The forward-difference steps of each parameter."""
    return 1e-7 * np.maximum(1.0, np.abs(theta))


def _jacobian(fun, theta, base):
    """Forward differences of ``fun`` at ``theta`` (``base = fun(theta)``), one column per parameter."""
    J = np.empty(base.shape + (len(theta),))
    for k, step in enumerate(_steps(theta)):
        tp = theta.copy()
        tp[k] += step
        J[..., k] = (fun(tp) - base) / step
    return J


def robust_cost(edges: Edges, groups, model: DivisionModel, huber=1.0):
    """Huber cost of the straightness residuals of grouped edge points under ``model``, and their count."""
    sel = groups >= 0
    n_groups = int(groups.max()) + 1 if sel.any() else 0
    r = straightness_residuals(edges.points[sel], groups[sel], model, n_groups)
    a = np.abs(r)
    return float(np.sum(np.where(a <= huber, r * r, 2 * huber * a - huber * huber))), int(sel.sum())


#: The fit stops where the Gauss-Newton step would lower the (weighted) cost by under this fraction of
#: it: converged to the rounding of the cost (larger fractions stopped early enough to change answers).
CONVERGED = 1e-15


def refine(edges: Edges, start: DivisionModel, config: SearchConfig = DEFAULT_CONFIG, fit_centre=True,
           rounds=3, iterations=30, huber=1.0, max_k1_fraction=0.98, centre_window=0.2, fit_k2=False,
           groups=None, max_fit_points=8000, first_groups=None):
    """Levenberg-Marquardt fit of (k1[, k2][, xc, yc]) that straightens the inlier edges.

    Parameters
    ----------
    edges : Edges
        All edge points of the image.
    start : DivisionModel
        The search's best candidate (or an earlier refinement).
    fit_centre : bool
        Fit the centre too, or keep ``start``'s.
    rounds : int
        Re-form the point groups this many times.
    huber : float
        Residuals beyond this (px) are down-weighted.
    max_k1_fraction : float
        With k1 alone, steps to ``|k1| >= max_k1_fraction * K_max`` are
        refused (the pole); with k2, steps that bring the model's pole or
        fold within ``1 / sqrt(max_k1_fraction)`` of the frame's radius.
    centre_window : float
        Steps that take the centre out of the central ``centre_window`` of
        the width and height are refused (twice the search's window).
    fit_k2 : bool
        Fit the second coefficient too (from ``start.k2``).
    groups : ndarray of int, optional
        Keep these point groups (one round, no regrouping): to compare two
        models on the same points.
    max_fit_points : int
        The fit uses about this many inliers (every k-th, of each line
        where that would leave a line under 3 points); the covariance is
        scaled to all of them.
    first_groups : ndarray of int, optional
        The point groups under ``start`` where the caller has them (the
        ``groups`` of an earlier refinement that ended at ``start``): the
        first round starts from them instead of forming them again.

    Returns
    -------
    Refinement
    """
    h, w = edges.shape
    R = math.hypot(w, h) / 2

    def allowed(m):
        if abs(m.xc - (w - 1) / 2) > centre_window / 2 * w or abs(m.yc - (h - 1) / 2) > centre_window / 2 * h:
            return False
        if m.k2 == 0:
            return abs(m.k1) < max_k1_fraction * m.k1_limit(w, h)
        return m.radial_limit() > m.r_max(w, h) / math.sqrt(max_k1_fraction)

    theta, coefficients, model_of = _parameterisation(start, fit_centre, fit_k2, R)
    model = start
    fixed = groups is not None
    if fixed:
        rounds = 1
    else:
        groups = group_points(edges, model, config) if first_groups is None else first_groups
    info = (0, np.inf)
    for rnd in range(rounds):
        sel = groups >= 0
        n_groups = int(groups.max()) + 1 if sel.any() else 0
        if n_groups < 2 or sel.sum() < 3 * len(theta) + 2 * n_groups:
            break
        # at most max_fit_points, every k-th point of the inliers (each group keeps its extent)
        idx = np.flatnonzero(sel)
        thin = max(1, -(-len(idx) // max_fit_points))
        kept = idx[::thin]
        if np.bincount(groups[kept], minlength=n_groups).min() < 3:
            # a short line left with under 3 points (many lines, as a check's pooled frames): every
            # k-th point of each line, and its middle and last
            kept = _thinned_per_group(idx, groups[idx], n_groups, thin)
            thin = len(idx) / len(kept)
        pts, grp = edges.points[kept], groups[kept]

        plan = Straightness(pts, grp, n_groups)

        def residuals(t):
            return plan.at(*coefficients(t)[0])

        def jacobian(t, base):
            # every parameter's forward difference in one evaluation of the plan
            steps = _steps(t)
            return ((plan.of(coefficients(t + np.diag(steps))) - base) / steps[:, None]).T

        lam = 1e-3
        r = residuals(theta)
        for _ in range(iterations):
            wgt = np.where(np.abs(r) <= huber, 1.0, huber / np.maximum(np.abs(r), 1e-12))
            cost = np.sum(wgt * r * r)
            J = jacobian(theta, r)
            A = J.T @ (wgt[:, None] * J)
            g = J.T @ (wgt * r)
            # Marquardt damping, floored: a parameter the residuals do not see yet (the centre at
            # k1 = 0) gets no wild step from its finite-difference noise
            damping = np.diag(np.maximum(np.diag(A), 1e-9 * np.diag(A).max() + 1e-300))
            # converged: even the Gauss-Newton step would lower the linearised cost by next to
            # nothing (g' A^-1 g; trying steps, ever shorter, would spend evaluations on rounding noise)
            try:
                if 0 <= g @ np.linalg.solve(A + 1e-9 * damping, g) <= CONVERGED * cost:
                    break
            except np.linalg.LinAlgError:
                pass
            improved = False
            for _ in range(10):
                try:
                    delta = -np.linalg.solve(A + lam * damping, g)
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
        info = (len(r), A, wgt, r, thin)
        if not fixed:
            groups = group_points(edges, model, config)
    # uncertainty of the corrected border from the parameters' covariance
    corner_std = math.inf
    rms = math.inf
    param_std = (math.inf, math.inf, math.inf)
    if isinstance(info[1], np.ndarray):
        m_pts, A, wgt, r, thin = info
        n_groups = int(groups.max()) + 1 if (groups >= 0).any() else 0
        dof = max(1, m_pts - len(theta) - 2 * n_groups)
        sigma2 = float(np.sum(wgt * r * r) / dof)
        rms = float(np.sqrt(np.mean(r * r)))
        try:
            cov = sigma2 * np.linalg.inv(A) / thin   # as if every inlier had been fitted
            sd = np.sqrt(np.maximum(np.diag(cov), 0))
            param_std = (float(sd[0] / R ** 2),) + ((float(sd[-2] * R), float(sd[-1] * R)) if fit_centre
                                                    else (0.0, 0.0)) \
                + ((float(sd[1] / R ** 4),) if fit_k2 else ())
            border = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1],
                               [(w - 1) / 2, 0], [0, (h - 1) / 2]], float)
            base = model.undistort_points(border)
            Jc = _jacobian(lambda t: model_of(t).undistort_points(border), theta, base)
            var = np.einsum("nik,kl,nil->n", Jc, cov, Jc)
            # in distorted pixels: divide by the map's radial stretch dr_u/dr_d there
            d = border - model.centre
            stretch = model.radial_stretch(np.sum(d * d, axis=1))
            corner_std = float(np.sqrt(np.max(var / stretch ** 2)))
        except np.linalg.LinAlgError:
            pass
    n_lines = int(groups.max()) + 1 if (groups >= 0).any() else 0
    return Refinement(model, n_lines, int((groups >= 0).sum()), rms, corner_std, rounds, groups, param_std)
