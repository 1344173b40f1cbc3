"""Single-image estimation of (k1[, k2], xc, yc): edges, search, refinement, confidence."""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..host.imageio import read_image
from ..host.model import DivisionModel
from .edges import detect_edges
from .refine import refine, robust_cost
from .search import SearchConfig, VoteEngine, search, subsample

#: Confidence rules (see :func:`estimate`).
MIN_LINES = 4
MIN_INLIERS = 300
MIN_INLIER_FRACTION = 0.05
MAX_BORDER_STD_PX = 1.0
MAX_RESIDUAL_RMS_PX = 0.6
MIN_ORIENTATION_SPREAD_DEG = 20.0
MIN_LONG_LINES = 4
LONG_LINE_FRACTION = 0.25  # of the shorter image side
#: k2 is kept only where its model's correction differs from the one-parameter one's by at
#: least this much somewhere in the frame (px, up to a uniform scale and shift).
MIN_K2_EFFECT_PX = 0.1
#: Frames with a longer side than this are estimated at a reduced size (see estimate()).
MAX_SIDE = 2048


@dataclass
class Estimate:
    """The distortion parameters of one image and how much to trust them.

    Attributes
    ----------
    k1, xc, yc : float
        The model (px^-2, px).
    k2 : float
        The second coefficient (px^-4); 0 where the one-parameter model was kept.
    model_kind : str
        ``"k1"`` or ``"k1k2"``: the second coefficient is kept where it lowers
        the edges' residual by more than the Bayesian information criterion
        says one more parameter would by chance.
    votes : float
        Linearity votes (eq. 12) of the estimate.
    votes_k1_zero : float
        Votes of k1 = 0 at the same centre; ``gain = votes / votes_k1_zero``.
    lines, inliers, edge_points : int
        Straight lines and the edge points on them after refinement; all edge points.
    residual_rms : float
        RMS distance (px) of the inliers to their lines after refinement.
    k1_std, xc_std, yc_std : float
        Standard deviations of the parameters from the fit's covariance
        (the centre's is large where the distortion is weak).
    border_std : float
        Standard deviation of the corrected position of the frame's corners
        and edge midpoints implied by the fit's covariance, in pixels of the
        distorted image (divided by the map's radial stretch there).
    confident : bool
        False when the image has too few long straight edges to trust the
        answer: fewer than MIN_LINES lines or MIN_LONG_LINES long ones (at
        least LONG_LINE_FRACTION of the shorter side), lines of one orientation only,
        fewer than MIN_INLIERS (or MIN_INLIER_FRACTION) edge points on lines, a border
        uncertainty over MAX_BORDER_STD_PX or a residual over MAX_RESIDUAL_RMS_PX.
    reasons : list of str
        Which of those rules failed.
    seconds : float
        Wall time of the whole estimation.
    """

    k1: float
    xc: float
    yc: float
    votes: float
    votes_k1_zero: float
    gain: float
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
    search_seconds: float = 0.0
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

    @property
    def model(self):
        return DivisionModel(self.k1, self.xc, self.yc, self.k2)

    def rescaled(self, sx, sy, width, height, seconds):
        """This estimate for the frame resampled by (sx, sy) (see :meth:`DivisionModel.scaled`)."""
        m = self.model.scaled(sx, sy)
        s = 0.5 * (sx + sy)
        return replace(self, k1=m.k1, k2=m.k2, xc=m.xc, yc=m.yc, k1_std=self.k1_std / s ** 2,
                       k2_std=self.k2_std / s ** 4, xc_std=self.xc_std * sx, yc_std=self.yc_std * sy,
                       residual_rms=self.residual_rms * s, border_std=self.border_std * s,
                       search_k1=self.search_k1 / s ** 2,
                       search_centre=tuple(((np.array(self.search_centre) + 0.5) * [sx, sy] - 0.5).tolist()),
                       width=width, height=height, seconds=seconds, reduced_by=float(s))

    def to_dict(self):
        d = asdict(self)
        d["model"] = d.pop("model_kind")
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        d["search_centre"] = list(self.search_centre)
        return d


def _orientation_spread_deg(edges, groups, model):
    """Largest angle between the directions of the fitted lines, degrees (0..90)."""
    if groups.max(initial=-1) < 1:
        return 0.0
    n = model.undistort_normals(edges.points[groups >= 0], edges.normals[groups >= 0])
    g = groups[groups >= 0]
    ang = np.mod(np.arctan2(n[:, 1], n[:, 0]), np.pi)
    # circular mean of each line's direction (doubled angles)
    c = np.bincount(g, np.cos(2 * ang))
    s = np.bincount(g, np.sin(2 * ang))
    dirs = np.mod(0.5 * np.arctan2(s, c), np.pi)
    diff = np.abs(dirs[:, None] - dirs[None, :])
    diff = np.minimum(diff, np.pi - diff)
    return float(np.degrees(diff.max()))


def long_lines(edges, groups, min_length):
    """How many point groups span at least ``min_length`` px along their line."""
    n = 0
    for q in range(groups.max(initial=-1) + 1):
        p = edges.points[groups == q]
        if len(p) < 2:
            continue
        c = p - p.mean(axis=0)
        _, _, vt = np.linalg.svd(c, full_matrices=False)
        t = c @ vt[0]
        n += int(t.max() - t.min() >= min_length)
    return n


def estimate(image, centre="search", config: SearchConfig = SearchConfig(), engine="opencl",
             progress=None):
    """Estimate the division model of one image from its straight edges.

    The voting search finds (k1, xc, yc); a Levenberg-Marquardt fit of the
    edge points' straightness refines them, then fits k2 too. k2 is kept
    where its fit lowers the robust residual by more than the Bayesian
    information criterion allows one more parameter, and where the two
    corrections differ by ``MIN_K2_EFFECT_PX`` somewhere in the frame; the
    answer's ``model_kind`` says which. Frames over ``MAX_SIDE`` pixels are
    estimated reduced (area average) and the answer scaled back.

    Parameters
    ----------
    image : ndarray, HxW or HxWxC (BGR), uint8, uint16 or float; or a path
        An image file is read as :func:`~zoomcorr.host.imageio.read_image` does.
    centre : {"search", "fixed"}
        Search the centre in the central 10 % window, or fix it at the image centre.
    config : SearchConfig
    engine : {"opencl", "numpy"}
        The search's vote counter: the OpenCL kernel or its NumPy twin.
    progress : callable, optional
        See :func:`zoomcorr.calib.search.search`.

    Returns
    -------
    Estimate
    """
    t0 = time.perf_counter()
    if isinstance(image, (str, os.PathLike)):
        image = read_image(image)
    image = np.asarray(image)
    h0, w0 = image.shape[:2]
    factor = -(-max(h0, w0) // MAX_SIDE)
    if factor > 1:
        # 4K and up: estimated on the frame reduced (area average) to at most MAX_SIDE, the
        # answer scaled back. Edge thresholds, smoothing and every pixel tolerance of the
        # search were set at that size; at full 4K the percentile threshold falls into the
        # sensor noise.
        import cv2

        small = cv2.resize(image, (w0 // factor, h0 // factor), interpolation=cv2.INTER_AREA)
        est = estimate(small, centre, config, engine, progress)
        return est.rescaled(w0 / small.shape[1], h0 / small.shape[0], w0, h0, time.perf_counter() - t0)
    edges = detect_edges(image)
    h, w = edges.shape
    if len(edges) < 50:
        return Estimate(0.0, (w - 1) / 2, (h - 1) / 2, 0.0, 0.0, 1.0, 0, 0, len(edges), math.inf,
                        math.inf, False, ["fewer than 50 edge points"], time.perf_counter() - t0,
                        width=w, height=h)
    sub = subsample(edges, config.max_points)
    # A line needs min_line_points edge points at full resolution; the
    # subsample holds fewer of them.
    scfg = replace(config, min_line_points=max(8, round(config.min_line_points * len(sub) / len(edges))))
    eng = VoteEngine(sub, scfg) if engine == "opencl" else "numpy"
    if eng == "numpy":
        from .search import HoughFrame, vote_candidates_reference
        frame = HoughFrame.for_image(w, h, config.rho_step)

        def votes_of(c):
            return vote_candidates_reference(sub, c, scfg, frame)[0]
    else:
        votes_of = eng.votes
    res = search(sub, scfg, centre=centre, engine=eng, progress=progress)
    t_search = time.perf_counter() - t0
    fit_centre = centre == "search"
    # Two starts for the refinement: the full search's best and the best k1
    # at the image centre (a cheap 1-D search). The coarse grid can settle on
    # a wrong centre; of the refined results, the one whose centre stayed
    # inside the allowed window and that straightens the most edge points wins.
    starts = [res.model]
    if fit_centre:
        starts.append(search(sub, scfg, centre="fixed", engine=eng).model)
    refs = [refine(edges, s, config, fit_centre=fit_centre) for s in starts]
    win = 0.1  # refine()'s default centre window: a centre at its edge was stopped there

    def at_edge(mm):
        return fit_centre and (abs(mm.xc - (w - 1) / 2) > win * w - 1 or abs(mm.yc - (h - 1) / 2) > win * h - 1)

    ref = max(refs, key=lambda r: (not at_edge(r.model), r.inliers, -r.residual_rms))
    # The second coefficient, fitted from the best one-parameter answer whose centre
    # stayed inside the window (one coefficient alone may push the centre out to make
    # up for the missing one); kept where it lowers the robust residual by more than
    # the Bayesian information criterion allows one more parameter, both models
    # fitted to the same points.
    inside = [r for r in refs if not at_edge(r.model)]
    k2_start = max(inside, key=lambda r: (r.inliers, -r.residual_rms)).model if inside else \
        DivisionModel(starts[-1].k1, (w - 1) / 2, (h - 1) / 2)
    ref2 = refine(edges, k2_start, config, fit_centre=fit_centre, fit_k2=True)
    bic_gain = 0.0
    if ref2.lines >= 2 and not at_edge(ref2.model):
        # both fitted to the final groups (the refinement's last fit was on the previous ones)
        ref2 = refine(edges, ref2.model, config, fit_centre=fit_centre, fit_k2=True, groups=ref2.groups)
        same = refine(edges, k2_start, config, fit_centre=fit_centre, groups=ref2.groups)
        c1, n = robust_cost(edges, ref2.groups, same.model)
        c2, _ = robust_cost(edges, ref2.groups, ref2.model)
        if c2 > 0 and c1 > c2 and model_difference(ref2.model, same.model, w, h) >= MIN_K2_EFFECT_PX:
            bic_gain = n * math.log(c1 / c2) - math.log(n)
        if bic_gain > 0 or at_edge(ref.model):
            ref = ref2 if bic_gain > 0 else same
    m = ref.model
    final_votes = votes_of(np.array([[m.k1, m.xc, m.yc]]))
    v0 = float(votes_of(np.array([[0.0, m.xc, m.yc]]))[0])
    reasons = []
    if at_edge(m):
        reasons.append(f"centre ({m.xc:.1f}, {m.yc:.1f}) at the edge of the allowed window")
    if ref.lines < MIN_LINES:
        reasons.append(f"{ref.lines} straight lines (need {MIN_LINES})")
    n_long = long_lines(edges, ref.groups, LONG_LINE_FRACTION * min(w, h))
    if n_long < MIN_LONG_LINES:
        reasons.append(f"{n_long} lines longer than {LONG_LINE_FRACTION:.0%} of the image side "
                       f"(need {MIN_LONG_LINES})")
    spread = _orientation_spread_deg(edges, ref.groups, m)
    if spread < MIN_ORIENTATION_SPREAD_DEG:
        reasons.append(f"lines of one orientation only ({spread:.0f} deg spread)")
    need = max(MIN_INLIERS, MIN_INLIER_FRACTION * len(edges))
    if ref.inliers < need:
        reasons.append(f"{ref.inliers} of {len(edges)} edge points on lines (need {need:.0f})")
    if not ref.corner_std <= MAX_BORDER_STD_PX:
        reasons.append(f"border uncertainty {ref.corner_std:.2f} px (max {MAX_BORDER_STD_PX})")
    if not ref.residual_rms <= MAX_RESIDUAL_RMS_PX:
        reasons.append(f"residual {ref.residual_rms:.2f} px (max {MAX_RESIDUAL_RMS_PX})")
    return Estimate(
        k1=m.k1, xc=m.xc, yc=m.yc, votes=float(final_votes.max()), votes_k1_zero=v0,
        gain=float(final_votes.max()) / v0 if v0 > 0 else math.inf, lines=ref.lines, inliers=ref.inliers,
        edge_points=len(edges), residual_rms=ref.residual_rms, border_std=ref.corner_std,
        confident=not reasons, reasons=reasons, k1_std=ref.param_std[0], xc_std=ref.param_std[1],
        yc_std=ref.param_std[2], seconds=time.perf_counter() - t0,
        search_seconds=t_search, search_k1=res.model.k1, search_centre=(res.model.xc, res.model.yc),
        levels=res.levels, candidates=res.candidates, width=w, height=h, k2=m.k2,
        k2_std=ref.param_std[3] if len(ref.param_std) > 3 else (math.inf if m.k2 else 0.0),
        model_kind=m.parameters, bic_gain=bic_gain)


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

    The paper's eq. (13), as corrected in NOTES.md:
    ``sqrt(mean((x_p - x_b)^2 + (y_p - y_b)^2))`` over checkpoints every
    ``step`` px of the distorted frame.
    """
    xs, ys = np.meshgrid(np.arange(0, width, step, dtype=float), np.arange(0, height, step, dtype=float))
    p = np.column_stack([xs.ravel(), ys.ravel()])
    d = true.undistort_points(p) - est.undistort_points(p)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
