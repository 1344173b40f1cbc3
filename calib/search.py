"""The coarse-to-fine edge-voting search (paper section 2.2): the driver.

For each candidate (k1, xc, yc) of a grid, a vote engine
(:mod:`zoomcorr.calib.vote_engine`) undistorts the edge points and their
normals, takes the top lines of an orientation-restricted Hough transform
(:mod:`zoomcorr.calib.hough`) and sums the votes ``1 / (1 + d)`` of the points
within ``delta_a`` of a line's direction and ``delta_d`` of the line
(eqs. 11-12). The grid then shrinks around the best candidate (eq. 10 and
step 5) until the k1 interval is under ``k1_tolerance``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np

from ..host.errors import InputError
from ..host.model import DivisionModel
from .edges import Edges
from .hough import MAX_BETA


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
        Hough bins over the normal angle [0, pi); at most ``hough.MAX_BETA``.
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

    def __post_init__(self):
        if not 1 <= self.n_beta <= MAX_BETA:
            raise InputError(f"n_beta must be 1..{MAX_BETA}, got {self.n_beta}")


# -- the search ------------------------------------------------------------------
#: The default settings (frozen, so one instance serves every default argument).
DEFAULT_CONFIG = SearchConfig()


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


def search(engine, centre="search", progress=None):
    """Coarse-to-fine search of (k1, xc, yc) maximising the linearity votes.

    Parameters
    ----------
    engine : VoteEngine
        Counts the votes over its edge points with its settings
        (:class:`~zoomcorr.calib.vote_engine.OpenCLVoteEngine` or its twin
        :class:`~zoomcorr.calib.vote_engine.NumpyVoteEngine`); build it on
        :func:`subsample` of the image's edges.
    centre : {"search", "fixed"} or (float, float)
        Search the centre in the window, or keep it at the image centre (or
        at the given (x, y)).
    progress : callable, optional
        Called as ``progress(level, n_levels_estimate, best)`` after each level.

    Returns
    -------
    SearchResult
    """
    config = engine.config
    h, w = engine.shape
    if len(engine.edges) < config.min_line_points:
        raise InputError(f"too few edge points for the search: {len(engine.edges)}")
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
        votes = engine.votes(cand)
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
    v, lines = engine.votes(np.array([[k, x, y]]), with_lines=True)
    return SearchResult(DivisionModel(k, x, y), float(v[0]), lines[0], level, total, history)


def stderr_progress(level, n_levels, best):
    """A progress indicator on stderr: one line redrawn on a terminal; on a log, only the last level's line."""
    k, x, y = best["best"]
    text = f"search level {level}/{n_levels}: k1={k:.4g} centre=({x:.1f}, {y:.1f}) votes={best['votes']:.1f}"
    if sys.stderr.isatty():
        sys.stderr.write(f"\r{text}   " + ("\n" if level >= n_levels else ""))
    elif level >= n_levels:
        sys.stderr.write(text + "\n")
    sys.stderr.flush()
