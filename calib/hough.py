"""The Hough steps of the edge-voting search, in NumPy (paper section 2.2, steps 2-4).

Shared by the search's NumPy vote engine (:class:`~zoomcorr.calib.vote_engine.NumpyVoteEngine`,
the twin of ``kernels/vote.cl``) and the refinement's grouping of edge points into lines.
The constants that the kernel and these steps must agree on live here once, and reach
the kernel as ``-D`` build options (:data:`KERNEL_CONSTANTS`).

Hough space: normal angle beta in [0, pi) in ``n_beta`` bins, signed distance rho
in [-rho_max, rho_max) in ``n_rho`` bins, both from the image centre. A point votes
in the beta bin of its own undistorted normal and its two neighbours (the
orientation restriction); a line (beta, rho) is the line (beta + pi, -rho).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

#: The box of Hough bins (beta +- MARK_DB, rho +- MARK_DR) around a line whose points vote for it.
MARK_DB, MARK_DR = 1, 2
#: A bin is a peak candidate ("hot") with max(HOT_MIN_VOTES, min_line_points // HOT_DIVISOR) votes.
HOT_MIN_VOTES, HOT_DIVISOR = 3, 2
#: The kernel's local tables hold this many beta bins: SearchConfig.n_beta may not exceed it.
MAX_BETA = 360
#: The kernel's capacity per candidate: hot bins and local maxima. Beyond them the kernel
#: drops bins or peaks and says so (see :class:`~zoomcorr.calib.vote_engine.OpenCLVoteEngine`).
MAX_HOT, MAX_PEAKS = 4096, 512
#: Bits the kernel adds to a candidate's line count when a capacity was exceeded.
TRUNCATED_HOT, TRUNCATED_PEAKS = 1 << 16, 1 << 17

KERNEL_CONSTANTS = {"MARK_DB": MARK_DB, "MARK_DR": MARK_DR, "HOT_MIN_VOTES": HOT_MIN_VOTES,
                    "HOT_DIVISOR": HOT_DIVISOR, "MAX_BETA": MAX_BETA, "MAX_HOT": MAX_HOT,
                    "MAX_PEAKS": MAX_PEAKS, "TRUNCATED_HOT": TRUNCATED_HOT, "TRUNCATED_PEAKS": TRUNCATED_PEAKS}


def hot_votes(min_line_points):
    """Votes a bin needs to be a peak candidate (as ``vote.cl``)."""
    return max(HOT_MIN_VOTES, min_line_points // HOT_DIVISOR)


@dataclass(frozen=True)
class HoughFrame:
    """Where the Hough space sits: origin (image centre) and the rho range."""

    ox: float
    oy: float
    rho_max: float
    n_rho: int

    @classmethod
    def for_image(cls, width, height, rho_step):
        half_diag = 0.5 * math.hypot(width, height)
        n_rho = 2 * math.ceil(1.5 * half_diag / rho_step)
        return cls((width - 1) / 2, (height - 1) / 2, n_rho * rho_step / 2, n_rho)


def fast_atan2(y, x):
    """atan2 to about 1e-5 rad: Abramowitz & Stegun 4.4.47 on [0, 1], then the octant (as vote.cl)."""
    ax, ay = np.abs(x), np.abs(y)
    z = np.minimum(ax, ay) / np.maximum(np.maximum(ax, ay), 1e-30)
    z2 = z * z
    a = z * (0.9998660 + z2 * (-0.3302995 + z2 * (0.1801410 + z2 * (-0.0851330 + z2 * 0.0208351))))
    a = np.where(ay > ax, 0.5 * np.pi - a, a)
    a = np.where(x < 0, np.pi - a, a)
    return np.where(y < 0, -a, a)


def undistorted_edges(pts, model, frame):
    """Undistorted (x - ox, y - oy), normal angle beta in [0, pi), validity, and 1 + k1 r_d^2 + k2 r_d^4.

    Points at or beyond the model's pole (not valid) get NaN. The normals transform as
    :meth:`~zoomcorr.host.model.DivisionModel.undistort_normals` (``J = g I + h d d^T``); the
    arithmetic runs on the columns, not on (N, 2) arrays.
    """
    px, py, qx, qy = (pts[:, j] for j in range(4))
    dx, dy = px - model.xc, py - model.yc
    r2 = dx * dx + dy * dy
    den = model.denominator(r2)
    valid = den > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        den_v = np.where(valid, den, np.nan)       # NaN beyond the pole carries through to every output
        g = 1.0 / den_v
        x = model.xc + dx / den_v - frame.ox
        y = model.yc + dy / den_v - frame.oy
        h = -2.0 * (model.k1 + 2.0 * model.k2 * r2) * g * g
        f = h * (dx * qx + dy * qy) / (g + h * r2)
        mx, my = qx - f * dx, qy - f * dy
        norm = np.sqrt(mx * mx + my * my)
        beta = fast_atan2(my / norm, mx / norm)
    beta = np.where(beta < 0, beta + np.pi, beta)
    beta = np.where(beta >= np.pi, beta - np.pi, beta)
    return x, y, beta, valid, den


@functools.lru_cache(maxsize=8)
def _neighbours(nb, nr, db_max, dr_max):
    """Flat index of bin (b + db, r + dr) for every bin and offset, beta wrapped with rho mirrored.

    Returns (offsets, index) with index of shape (len(offsets), nb * nr); -1 outside the rho range.
    """
    b, r = np.meshgrid(np.arange(nb), np.arange(nr), indexing="ij")
    offsets, out = [], []
    for db in range(-db_max, db_max + 1):
        for dr in range(-dr_max, dr_max + 1):
            bb, rr = b + db, r + dr
            wrapped = (bb < 0) | (bb >= nb)
            rr = np.where(wrapped, nr - 1 - rr, rr)
            bb = np.mod(bb, nb)
            offsets.append((db, dr))
            out.append(np.where((rr >= 0) & (rr < nr), bb * nr + rr, -1).ravel())
    idx = np.array(out)
    idx.flags.writeable = False
    return offsets, idx


def hough_bins(x, y, beta, valid, config, frame):
    """Each point's bins: its own beta bin and the two beside it, rho at the bin centres.

    Returns an int array (N, 3) of flat bin indices in the order (own, own - 1,
    own + 1); -1 where the point does not vote.
    """
    nb, nr = config.n_beta, frame.n_rho
    beta_step = np.pi / nb
    own = np.minimum((np.nan_to_num(beta) / beta_step).astype(int), nb - 1)
    bins = np.full((len(x), 3), -1)
    # each beta bin's centre angle (as the kernel's float table) and its cosine and sine, once
    centre = ((np.arange(nb) + 0.5) * beta_step).astype(np.float32).astype(np.float64)
    cos_b, sin_b = np.cos(centre), np.sin(centre)
    for k, o in enumerate((0, -1, 1)):
        b = (own + o) % nb
        rho = x * cos_b[b] + y * sin_b[b]
        br = np.floor((np.nan_to_num(rho, nan=-1e9) + frame.rho_max) / config.rho_step).astype(int)
        ok = valid & (br >= 0) & (br < nr)
        bins[:, k] = np.where(ok, b * nr + br, -1)
    return bins


def hough_lines(bins, config, frame):
    """Orientation-restricted Hough transform: its top lines and their peak bins.

    Peaks are local maxima of the 3x3 box sums among bins with at least
    :func:`hot_votes` votes and box sums of at least
    ``min_line_points``; the ``top_n`` strongest (ties: lower bin first) are
    each moved to the vote-weighted centroid of their 3x3 box.

    Returns
    -------
    lines : ndarray, shape (L, 2)
        (beta, rho) of each line, strongest first.
    peaks : ndarray of int, shape (L,)
        Their flat bin indices.
    """
    nb, nr = config.n_beta, frame.n_rho
    acc = np.bincount(bins[bins >= 0], minlength=nb * nr)
    offsets, nbr = _neighbours(nb, nr, 1, 1)
    accz = np.append(acc, 0)  # index -1 (outside the rho range) reads 0

    def box_of(j):
        return accz[nbr[:, j]].sum(axis=0)

    hot = np.flatnonzero(acc >= hot_votes(config.min_line_points))
    box = box_of(hot)
    keep = box >= config.min_line_points
    hot, box = hot[keep], box[keep]
    is_max = np.ones(len(hot), bool)
    for k, (db, dr) in enumerate(offsets):
        if (db, dr) != (0, 0):
            nj = nbr[k, hot]
            nv = np.where(nj >= 0, box_of(np.maximum(nj, 0)), -1)
            is_max &= ~((nj >= 0) & ((nv > box) | ((nv == box) & (nj < hot))))
    peaks, pbox = hot[is_max], box[is_max]
    order = np.lexsort((peaks, -pbox))[:config.top_n]
    peaks = peaks[order]
    vals = accz[nbr[:, peaks]]
    # each peak moved to the vote-weighted centroid of its 3x3 box
    w = vals.astype(np.float64)                                    # (9, L)
    dbs = np.array([o[0] for o in offsets], float)[:, None]
    drs = np.array([o[1] for o in offsets], float)[:, None]
    tot = w.sum(axis=0)
    beta_step = np.pi / nb
    beta = (peaks // nr + 0.5 + (w * dbs).sum(axis=0) / tot) * beta_step
    rho = -frame.rho_max + (peaks % nr + 0.5 + (w * drs).sum(axis=0) / tot) * config.rho_step
    flip = (beta < 0) | (beta >= np.pi)
    beta = np.mod(beta, np.pi)
    rho = np.where(flip, -rho, rho)
    return np.column_stack([beta, rho]), peaks


def line_membership(bins, peaks, config, frame):
    """The line each point may vote for (-1: none), from the marked boxes around the peaks.

    The boxes (MARK_DB x MARK_DR bins around each peak) are marked weakest
    line first, so a stronger line wins where boxes overlap; a point takes the
    mark of the first of its bins (own, own - 1, own + 1) that has one.
    """
    nb, nr = config.n_beta, frame.n_rho
    mark = np.full(nb * nr, -1)
    _, nbr = _neighbours(nb, nr, MARK_DB, MARK_DR)
    for q in range(len(peaks) - 1, -1, -1):
        box = nbr[:, peaks[q]]
        mark[box[box >= 0]] = q
    q = np.full(len(bins), -1)
    for k in (2, 1, 0):  # the first marked bin wins: assign in reverse
        m = np.where(bins[:, k] >= 0, mark[np.maximum(bins[:, k], 0)], -1)
        q = np.where(m >= 0, m, q)
    return q


def line_votes(x, y, beta, member, lines, config, scale):
    """Per point: its vote 1/(1 + d) for its line (0 if it misses it), eqs. (11)-(12).

    ``d`` is measured in distorted pixels: the undistorted distance times
    ``scale`` = 1 + k1 r_d^2, so that shrinking the image (a pincushion
    correction) cannot gain votes.
    """
    votes = np.zeros(len(x))
    has = member >= 0
    if not has.any():
        return votes
    q = member[has]
    bq, rq = lines[q, 0], lines[q, 1]
    da = np.abs(beta[has] - bq)
    da = np.minimum(da, np.pi - da)
    d = np.abs(x[has] * np.cos(lines[:, 0])[q] + y[has] * np.sin(lines[:, 0])[q] - rq) * scale[has]
    ok = (da < math.radians(config.delta_a_deg)) & (d < config.delta_d)
    votes[has] = np.where(ok, 1.0 / (1.0 + d), 0.0)
    return votes


def edge_array(edges):
    """(x, y, nx, ny) per edge point, float32 (the kernel's layout)."""
    return np.column_stack([edges.points, edges.normals]).astype(np.float32)
