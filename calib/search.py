"""The coarse-to-fine edge-voting search (paper section 2.2).

For each candidate (k1, xc, yc) of a grid, the edge points and their normals
are undistorted, an orientation-restricted Hough transform gives the top
lines, and every point within ``delta_a`` of a line's direction and
``delta_d`` of the line votes ``1 / (1 + d)`` (eqs. 11-12). The grid then
shrinks around the best candidate (eq. 10 and step 5) until the k1 interval
is under ``k1_tolerance``.

A whole level is one launch of ``kernels/vote.cl``
(:class:`VoteEngine`); :func:`vote_candidates_reference` is its NumPy twin
and :func:`search` takes either.
"""

from __future__ import annotations

import functools
import math
import sys
from dataclasses import dataclass, field

import numpy as np

from ..host.device import build_program, default_context, device_kind
from ..host.errors import InputError
from ..host.model import DivisionModel
from .edges import Edges


@dataclass(frozen=True)
class SearchConfig:
    """Settings of the search; the defaults are the paper's where it gives them.

    Attributes
    ----------
    n1, n2, n3 : int
        Grid intervals for k1, xc and yc per level (paper: 10, 5, 5).
    k1_tolerance : float
        Stop when the k1 interval is under this (px^-2; paper: 1e-10).
    centre_window : float
        The centre is searched in [0.5 - w/2, 0.5 + w/2] of the width and
        height (paper: 0.1, i.e. [0.45 w, 0.55 w]).
    k1_fraction : float
        k1 is searched in +-k1_fraction * K_max (K_max = 1 / r_max^2; the
        model's pole and eq. 9 bound it at 1).
    delta_a_deg, delta_d : float
        Vote thresholds: direction (degrees) and distance (px) (paper: 2, 2).
    top_n : int
        Lines taken from each candidate's Hough transform.
    n_beta : int
        Hough bins over the normal angle [0, pi).
    rho_step : float
        Hough bin width in distance, px.
    min_line_points : int
        A Hough peak needs this many points to count as a line (at full
        resolution: :func:`zoomcorr.calib.estimate` scales it to the subsample).
    max_points : int
        The search uses at most this many edge points (an even subsample).
    """

    n1: int = 10
    n2: int = 5
    n3: int = 5
    k1_tolerance: float = 1e-10
    centre_window: float = 0.1
    k1_fraction: float = 0.999
    delta_a_deg: float = 2.0
    delta_d: float = 2.0
    top_n: int = 24
    n_beta: int = 180
    rho_step: float = 2.0
    min_line_points: int = 60
    max_points: int = 1500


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
        n_rho = 2 * int(math.ceil(1.5 * half_diag / rho_step))
        return cls((width - 1) / 2, (height - 1) / 2, n_rho * rho_step / 2, n_rho)


def _edge_array(edges: Edges):
    return np.column_stack([edges.points, edges.normals]).astype(np.float32)


# -- the NumPy twin -----------------------------------------------------------
def vote_candidates_reference(edges: Edges, candidates, config: SearchConfig, frame: HoughFrame):
    """Votes of each candidate, computed plainly with NumPy (the kernel's twin).

    Parameters
    ----------
    edges : Edges
    candidates : ndarray, shape (C, 3)
        (k1, xc, yc) per candidate.
    config : SearchConfig
    frame : HoughFrame

    Returns
    -------
    votes : ndarray, float64, shape (C,)
    lines : list of ndarray, shape (L, 2)
        (beta, rho) of each candidate's top lines, rho from (ox, oy).
    """
    pts = _edge_array(edges).astype(np.float64)
    votes, lines = [], []
    for k1, xc, yc in np.asarray(candidates, dtype=np.float64):
        v, ln = _vote_one(pts, DivisionModel(k1, xc, yc), config, frame)
        votes.append(v)
        lines.append(ln)
    return np.array(votes), lines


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
    """Undistorted (x - ox, y - oy), normal angle beta in [0, pi), validity, and 1 + k1 r_d^2 + k2 r_d^4."""
    d = pts[:, :2] - model.centre
    den = model.denominator(np.sum(d * d, axis=1))
    valid = den > 0
    u = np.full((len(pts), 2), np.nan)
    n = np.full((len(pts), 2), np.nan)
    if valid.any():
        u[valid] = model.undistort_points(pts[valid, :2])
        n[valid] = model.undistort_normals(pts[valid, :2], pts[valid, 2:])
    beta = fast_atan2(n[:, 1], n[:, 0])
    beta = np.where(beta < 0, beta + np.pi, beta)
    beta = np.where(beta >= np.pi, beta - np.pi, beta)
    x, y = u[:, 0] - frame.ox, u[:, 1] - frame.oy
    return x, y, beta, valid, den


MARK_DB, MARK_DR = 1, 2  # the box of bins around a line whose points vote for it (vote.cl)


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
    for k, o in enumerate((0, -1, 1)):
        b = (own + o) % nb
        bc = ((b + 0.5) * beta_step).astype(np.float32).astype(np.float64)
        rho = x * np.cos(bc) + y * np.sin(bc)
        br = np.floor((np.nan_to_num(rho, nan=-1e9) + frame.rho_max) / config.rho_step).astype(int)
        ok = valid & (br >= 0) & (br < nr)
        bins[:, k] = np.where(ok, b * nr + br, -1)
    return bins


def hough_lines(bins, config, frame):
    """Orientation-restricted Hough transform: its top lines and their peak bins.

    Peaks are local maxima of the 3x3 box sums among bins with at least
    ``max(3, min_line_points / 2)`` votes and box sums of at least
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

    hot = np.flatnonzero(acc >= max(3, config.min_line_points // 2))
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
    bq, rq = lines[member[has], 0], lines[member[has], 1]
    da = np.abs(beta[has] - bq)
    da = np.minimum(da, np.pi - da)
    d = np.abs(x[has] * np.cos(bq) + y[has] * np.sin(bq) - rq) * scale[has]
    ok = (da < math.radians(config.delta_a_deg)) & (d < config.delta_d)
    votes[has] = np.where(ok, 1.0 / (1.0 + d), 0.0)
    return votes


def _vote_one(pts, model, config, frame):
    x, y, beta, valid, scale = undistorted_edges(pts, model, frame)
    bins = hough_bins(x, y, beta, valid, config, frame)
    lines, peaks = hough_lines(bins, config, frame)
    member = line_membership(bins, peaks, config, frame)
    return float(line_votes(x, y, beta, member, lines, config, scale).sum()), lines


# -- the OpenCL engine --------------------------------------------------------
class VoteEngine:
    """Evaluates a level of candidates in one launch of ``kernels/vote.cl``.

    A plan for one set of edge points: the program, the kernel and the
    scratch buffers are made once and reused for every level.

    Parameters
    ----------
    edges : Edges
        The points the votes are counted over.
    config : SearchConfig
    context, queue : optional
        As for :class:`zoomcorr.Corrector`.
    """

    WG = 64

    def __init__(self, edges: Edges, config: SearchConfig, context=None, queue=None):
        import pyopencl as cl

        if context is None:
            context, default_queue = default_context()
            queue = queue or default_queue
        self.context, self.queue = context, queue or cl.CommandQueue(context)
        self.config = config
        h, w = edges.shape
        self.frame = HoughFrame.for_image(w, h, config.rho_step)
        self.n_pts = len(edges)
        if self.n_pts == 0:
            raise InputError("no edge points to vote with")
        self.max_hot = 4096
        cpu = device_kind(self.queue.device) == "cpu"
        defines = {"WG": self.WG, "TOP_N": config.top_n, "MAX_HOT": self.max_hot, "MAX_PEAKS": 512,
                   "SERIAL_HISTOGRAM": int(cpu), "ZC_PORTABLE": int(not cpu)}
        self.program = build_program(context, "vote.cl", defines)
        self.kernel = cl.Kernel(self.program, "vote_candidates")
        self.kernel.set_scalar_arg_dtypes(
            [None, np.int32, None, np.int32, np.float32, np.float32, np.float32, np.int32, np.int32,
             np.int32, np.float32, np.float32] + [None] * 8)
        device = self.queue.device
        self.n_groups = max(8, 4 * device.max_compute_units)
        mf = cl.mem_flags
        self._pts = cl.Buffer(context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=_edge_array(edges))
        nbins = config.n_beta * self.frame.n_rho
        self._acc = cl.Buffer(context, mf.READ_WRITE, self.n_groups * nbins * 4)
        cl.enqueue_fill_buffer(self.queue, self._acc, np.int32(0), 0, self.n_groups * nbins * 4)
        self._upts = cl.Buffer(context, mf.READ_WRITE, self.n_groups * self.n_pts * 16)
        self._ubin = cl.Buffer(context, mf.READ_WRITE, self.n_groups * self.n_pts * 16)
        self._hot = cl.Buffer(context, mf.READ_WRITE, self.n_groups * self.max_hot * 4)
        self._next = cl.Buffer(context, mf.READ_WRITE, 4)   # the kernel's candidate counter
        self._zero = np.zeros(1, np.int32)
        self._cap = 0

    def _outputs(self, n):
        import pyopencl as cl

        if n > self._cap:
            mf = cl.mem_flags
            self._cap = max(n, 512)
            self._cands = cl.Buffer(self.context, mf.READ_ONLY, self._cap * 16)
            self._votes = cl.Buffer(self.context, mf.WRITE_ONLY, self._cap * 4)
            self._nlines = cl.Buffer(self.context, mf.WRITE_ONLY, self._cap * 4)
            self._lines = cl.Buffer(self.context, mf.WRITE_ONLY, self._cap * self.config.top_n * 8)

    def votes(self, candidates, with_lines=False):
        """Votes of each candidate (C, 3) of (k1, xc, yc); with lines if asked."""
        import pyopencl as cl

        cands = np.zeros((len(candidates), 4), np.float32)
        cands[:, :3] = candidates
        n = len(cands)
        self._outputs(n)
        cl.enqueue_copy(self.queue, self._cands, cands)
        f, cfg = self.frame, self.config
        groups = min(self.n_groups, n)
        cl.enqueue_copy(self.queue, self._next, self._zero)
        self.kernel(self.queue, (groups * self.WG,), (self.WG,),
                    self._pts, self.n_pts, self._cands, n,
                    f.ox, f.oy, f.rho_max, f.n_rho, cfg.n_beta, cfg.min_line_points,
                    math.radians(cfg.delta_a_deg), cfg.delta_d,
                    self._acc, self._upts, self._ubin, self._hot,
                    self._votes, self._nlines, self._lines, self._next)
        votes = np.empty(n, np.float32)
        cl.enqueue_copy(self.queue, votes, self._votes)
        if not with_lines:
            return votes.astype(np.float64)
        nl = np.empty(n, np.int32)
        lines = np.empty((n, cfg.top_n, 2), np.float32)
        cl.enqueue_copy(self.queue, nl, self._nlines)
        cl.enqueue_copy(self.queue, lines, self._lines)
        return votes.astype(np.float64), [lines[i, :nl[i]].astype(np.float64) for i in range(n)]


# -- the search ------------------------------------------------------------------
@dataclass
class SearchResult:
    """The best candidate of the search and how it got there."""

    model: DivisionModel
    votes: float
    lines: np.ndarray
    levels: int
    candidates: int
    history: list = field(default_factory=list)


def subsample(edges: Edges, max_points, min_coherence=0.7):
    """At most ``max_points`` edge points for the search (deterministic).

    Points on texture and at corners (structure-tensor coherence under
    ``min_coherence``) are dropped first, when enough remain; then an even
    subsample is taken.
    """
    coherent = np.flatnonzero(edges.coherence >= min_coherence)
    idx = coherent if len(coherent) >= min(max_points, len(edges)) // 2 else np.arange(len(edges))
    if len(idx) > max_points:
        idx = idx[np.linspace(0, len(idx) - 1, max_points).round().astype(int)]
    return edges.subset(idx)


def _grid(lo, hi, n):
    return np.linspace(lo, hi, n + 1) if n > 0 else np.array([(lo + hi) / 2])


def search(edges: Edges, config: SearchConfig = SearchConfig(), centre="search", engine="opencl",
           progress=None):
    """Coarse-to-fine search of (k1, xc, yc) maximising the linearity votes.

    Parameters
    ----------
    edges : Edges
        Edge points (subsampled to ``config.max_points``).
    config : SearchConfig
    centre : {"search", "fixed"} or (float, float)
        Search the centre in the window, or keep it at the image centre (or
        at the given (x, y)).
    engine : {"opencl", "numpy"} or VoteEngine
        Who counts the votes: the kernel or its NumPy twin.
    progress : callable, optional
        Called as ``progress(level, n_levels_estimate, best)`` after each level.

    Returns
    -------
    SearchResult
    """
    h, w = edges.shape
    pts = subsample(edges, config.max_points)
    if len(pts) < config.min_line_points:
        raise InputError(f"too few edge points for the search: {len(pts)}")
    frame = HoughFrame.for_image(w, h, config.rho_step)
    if engine == "opencl":
        engine = VoteEngine(pts, config)
    if engine == "numpy":
        def evaluate(c, with_lines=False):
            v, ln = vote_candidates_reference(pts, c, config, frame)
            return (v, ln) if with_lines else v
    else:
        evaluate = engine.votes

    if centre == "search":
        win = config.centre_window / 2
        xr, yr = [(0.5 - win) * w, (0.5 + win) * w], [(0.5 - win) * h, (0.5 + win) * h]
        n2, n3 = config.n2, config.n3
    else:
        cx, cy = ((w - 1) / 2, (h - 1) / 2) if centre == "fixed" else centre
        xr, yr, n2, n3 = [cx, cx], [cy, cy], 0, 0
    kmax = DivisionModel(0, (w - 1) / 2, (h - 1) / 2).k1_limit(w, h)
    kr = [-config.k1_fraction * kmax, config.k1_fraction * kmax]
    n_levels = 1 + max(0, math.ceil(math.log((kr[1] - kr[0]) / config.k1_tolerance) / math.log(config.n1 / 2)))
    history, total = [], 0
    level = 0
    while True:
        ks, xs, ys = _grid(*kr, config.n1), _grid(*xr, n2), _grid(*yr, n3)
        cand = np.array([(k, x, y) for k in ks for x in xs for y in ys])
        # keep candidates inside the model's domain for their own centre
        ok = np.abs(cand[:, 0]) < DivisionModel.k1_limits(cand[:, 1], cand[:, 2], w, h)
        cand = cand[ok]
        votes = evaluate(cand)
        total += len(cand)
        best = int(np.argmax(votes))
        k, x, y = cand[best]
        history.append({"level": level, "k1_range": list(kr), "candidates": len(cand),
                        "best": [float(k), float(x), float(y)], "votes": float(votes[best])})
        level += 1
        if progress:
            progress(level, n_levels, history[-1])
        dk = (kr[1] - kr[0]) / config.n1
        if kr[1] - kr[0] < config.k1_tolerance:
            break
        dx = (xr[1] - xr[0]) / n2 if n2 else 0.0
        dy = (yr[1] - yr[0]) / n3 if n3 else 0.0
        kr, xr, yr = [k - dk, k + dk], [x - dx, x + dx], [y - dy, y + dy]
    v, lines = evaluate(np.array([[k, x, y]]), with_lines=True)
    return SearchResult(DivisionModel(k, x, y), float(v[0]), lines[0], level, total, history)


def stderr_progress(level, n_levels, best):
    """A one-line progress indicator on stderr."""
    k, x, y = best["best"]
    sys.stderr.write(f"\rsearch level {level}/{n_levels}: k1={k:.4g} centre=({x:.1f}, {y:.1f}) "
                     f"votes={best['votes']:.1f}   ")
    if level >= n_levels:
        sys.stderr.write("\n")
    sys.stderr.flush()
