"""Estimation of (k1[, k2], xc, yc): from one image, or jointly from several of one focal length.

Each image gives an :class:`Observation`: points that lie on straight lines of
the scene and the line of each. Where the image holds a chessboard its rows
and columns of corners are those lines (:mod:`zoomcorr.calib.grid`: known
membership, sub-pixel corners); elsewhere the edge-voting search finds the
lines among the image's edges (:mod:`zoomcorr.calib.search`) and the
refinement groups the edge points on them (:mod:`zoomcorr.calib.refine`).
Then one plumb-line fit over all the observations
(:func:`~zoomcorr.calib.linefit.fit_lines`) chooses the model: the centre
fitted only where the data determine it, k2 only where it pays for itself;
:mod:`~zoomcorr.calib.confidence` says how far to trust it. The rooms:
:mod:`.observe` (lines from an image), :mod:`.linefit` (the fit),
:mod:`.confidence` (the rules), :mod:`.metrics` (scores between models).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..host.errors import InputError
from ..host.model import DivisionModel
from .confidence import reasons as confidence_reasons
from .linefit import fit_lines
from .observe import concatenate, observe, residuals
from .search import DEFAULT_CONFIG, SearchConfig
from .vote_engine import OpenCLVoteEngine

#: In a joint estimate, an image disagrees with the others where its residual under the joint
#: model exceeds DISAGREE_FACTOR times the images' median and the median by DISAGREE_MARGIN_PX.
DISAGREE_FACTOR, DISAGREE_MARGIN_PX = 2.0, 0.15


@dataclass
class SearchRecord:
    """What the edge-voting search found before the fit (the first image's; zeros for a chessboard)."""

    votes: float = 0.0
    k1: float = 0.0
    centre: tuple = (0.0, 0.0)
    levels: int = 0
    candidates: int = 0


@dataclass
class Estimate:
    """The distortion parameters of one focal length (one image or several) and how much to trust them.

    Attributes
    ----------
    k1, xc, yc, k2 : float
        The model (px^-2, px, px^-4); k2 = 0 where the one-parameter model was kept.
    model_kind : str
        ``"k1"`` or ``"k1k2"``: k2 is kept where it lowers the robust residual by
        more than the Bayesian information criterion allows one more parameter
        (``bic_gain`` > 0) and changes the correction by MIN_K2_EFFECT_PX.
    centre_mode : str
        ``"fitted"``: the data determine the centre (its standard deviation at most
        MAX_CENTRE_STD_FRACTION of the shorter side, the fit not stopped at the
        window's edge); ``"fixed"``: held at the image centre.
    method : str
        ``"chessboard"``, ``"edges"`` or ``"mixed"``: where the lines came from.
    lines, inliers, edge_points : int
        Straight lines and the points on them; all edge points (edges path).
    residual_rms : float
        RMS distance (px) of the points to their lines after the fit, at the size
        the lines were found at.
    k1_std, xc_std, yc_std, k2_std : float
        Standard deviations from the fit's covariance; for a fixed centre, the
        free fit's (what fixing it avoided).
    border_std : float
        Standard deviation of the corrected position of the frame's corners and
        edge midpoints implied by the covariance, px of the distorted image.
    confident : bool
        True when no rule of ``reasons`` failed.
    reasons : list of str
        The failed rules: fewer than MIN_LINES lines or MIN_LONG_LINES long ones
        (LONG_LINE_FRACTION of the shorter side), lines of one orientation only,
        too few edge points on lines, a border uncertainty over
        MAX_BORDER_STD_PX, a residual over MAX_RESIDUAL_RMS_PX
        (:mod:`zoomcorr.calib.confidence`).
    search : SearchRecord
        What the voting search found before the fit (the JSON keeps it as
        the flat keys votes, search_k1, search_centre, levels, candidates).
    images : int
        Images fitted jointly; ``per_image`` has each one's residual and
        whether it disagreed with the others (left out of the fit).
    """

    k1: float
    xc: float
    yc: float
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
    search: SearchRecord = field(default_factory=SearchRecord)
    width: int = 0
    height: int = 0
    k2: float = 0.0
    k2_std: float = math.inf
    model_kind: str = "k1"
    bic_gain: float = 0.0
    reduced_by: float = 1.0
    centre_mode: str = "fixed"
    method: str = "edges"
    images: int = 1
    per_image: list = field(default_factory=list)

    @property
    def model(self):
        return DivisionModel(self.k1, self.xc, self.yc, self.k2)

    def to_dict(self):
        d = asdict(self)
        d["model"] = d.pop("model_kind")
        d["centre"] = d.pop("centre_mode")
        # the JSON keeps its flat keys: votes, search_k1, search_centre, levels, candidates
        s = d.pop("search")
        d.update(votes=s["votes"], search_k1=s["k1"], search_centre=list(s["centre"]), levels=s["levels"],
                 candidates=s["candidates"])
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return d


def estimate_joint(images, centre="auto", config: SearchConfig = DEFAULT_CONFIG, engine=OpenCLVoteEngine,
                   pattern=None, progress=None, names=None):
    """One model from several images of one focal length (shared k1, k2 and centre).

    Each image's lines are found on their own (:func:`observe`), then one fit
    straightens all of them. An image whose residual under the joint model is
    far above the others' (DISAGREE_FACTOR, DISAGREE_MARGIN_PX: it moved, is
    blurred, or was taken at another zoom) is flagged and left out, and the
    rest refitted.

    Parameters
    ----------
    images : sequence of ndarray or paths
        All of one frame size.
    centre : {"auto", "fit", "fixed"}
        ``"auto"``: the centre fitted where the data determine it. (``"search"``
        is taken as ``"fit"``.)
    config : SearchConfig
    engine : class
        The search's vote engine (:class:`OpenCLVoteEngine` or :class:`NumpyVoteEngine`).
    pattern : (int, int), "auto" or "none", optional
        The chessboard's inner corners (see :func:`observe`).
    progress : callable, optional
        See :func:`zoomcorr.calib.search.search`.
    names : sequence of str, optional

    Returns
    -------
    Estimate
    """
    t0 = time.perf_counter()
    centre = "fit" if centre == "search" else centre
    if centre not in ("auto", "fit", "fixed"):
        raise InputError(f"centre must be auto, fit or fixed, got {centre!r}")
    images = list(images)
    if not images:
        raise InputError("no images to estimate from")
    names = list(names) if names is not None else [str(im) if isinstance(im, (str, os.PathLike)) else f"image {i + 1}"
                                                    for i, im in enumerate(images)]
    obs = [observe(im, n, centre, config, engine, pattern, progress) for im, n in zip(images, names)]
    shapes = {o.shape for o in obs}
    if len(shapes) > 1:
        raise InputError(f"images of one estimate must be of one size, got {sorted(f'{s[1]}x{s[0]}' for s in shapes)}")
    h, w = obs[0].shape
    use = [o for o in obs if o.lines >= 1]
    per_image = [{"source": o.name, "method": o.method, "lines": o.lines, "residual_px": None,
                  "disagrees": False, **({"reasons": o.reasons} if o.reasons else {})} for o in obs]

    def refused():
        reasons = sorted({r for o in obs for r in o.reasons}) or ["fewer than 2 straight lines"]
        return Estimate(0.0, (w - 1) / 2, (h - 1) / 2, sum(o.lines for o in obs), 0, sum(o.edge_points for o in obs),
                        math.inf, math.inf, False, reasons, seconds=time.perf_counter() - t0, width=w, height=h,
                        method=_method(obs), images=len(obs), per_image=per_image,
                        reduced_by=obs[0].scale)

    if sum(o.lines for o in use) < 2:
        return refused()
    start = DivisionModel(float(np.median([o.start.k1 for o in use])),
                          *np.median([[o.start.xc, o.start.yc] for o in use], axis=0))
    fit = fit_lines(*concatenate(use), (h, w), start, centre, config)
    # the edge points regrouped under the fitted model (it follows the lines out to the corners of
    # the frame, where the first grouping's model may not), and the fit repeated; under a model
    # fitted to a few wrong lines (texture), no line may be left
    for o in use:
        o.regroup(fit.refinement.model)
    use = [o for o in use if o.lines >= 1]
    if sum(o.lines for o in use) < 2:
        return refused()
    fit = fit_lines(*concatenate(use), (h, w), fit.refinement.model, centre, config)
    if len(use) > 1:
        rms = np.array([np.sqrt(np.mean(r * r)) / o.scale for r, o in zip(residuals(use, fit.refinement.model), use)])
        med = float(np.median(rms))
        bad = (rms > DISAGREE_FACTOR * med) & (rms > med + DISAGREE_MARGIN_PX)
        if bad.any() and not bad.all():
            for o in np.array(use, dtype=object)[bad]:
                per_image[obs.index(o)]["disagrees"] = True
            use = [o for o, b in zip(use, bad) if not b]
            fit = fit_lines(*concatenate(use), (h, w), fit.refinement.model, centre, config)
    ref, m = fit.refinement, fit.refinement.model
    for o, r in zip(obs, residuals(obs, m)):
        if len(r):
            per_image[obs.index(o)]["residual_px"] = float(np.sqrt(np.mean(r * r)) / o.scale)
    scale = float(np.mean([o.scale for o in use]))
    reasons = confidence_reasons(use, ref, m, scale)
    std = ref.param_std if fit.centre_mode == "fitted" else (ref.param_std[0],) + fit.free_std + ref.param_std[3:]
    first = use[0]
    return Estimate(
        k1=m.k1, xc=m.xc, yc=m.yc, lines=ref.lines, inliers=ref.inliers, edge_points=sum(o.edge_points for o in obs),
        residual_rms=ref.residual_rms / scale, border_std=ref.corner_std, confident=not reasons, reasons=reasons,
        k1_std=std[0], xc_std=std[1], yc_std=std[2], seconds=time.perf_counter() - t0,
        search=SearchRecord(first.search_votes, first.search_model.k1 if first.search_model else 0.0,
                            (first.search_model.xc, first.search_model.yc) if first.search_model
                            else ((w - 1) / 2, (h - 1) / 2), first.levels, first.candidates),
        width=w, height=h, k2=m.k2,
        k2_std=std[3] if len(std) > 3 else (math.inf if m.k2 else 0.0), model_kind=m.parameters,
        bic_gain=fit.bic_gain, reduced_by=scale, centre_mode=fit.centre_mode, method=_method(use), images=len(obs),
        per_image=per_image)


def _method(obs):
    kinds = {o.method for o in obs}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def estimate(image, centre="auto", config: SearchConfig = DEFAULT_CONFIG, engine=OpenCLVoteEngine, progress=None,
             pattern=None):
    """Estimate the division model of one image from its straight lines (:func:`estimate_joint` of one).

    Parameters
    ----------
    image : ndarray, HxW or HxWxC (BGR), uint8, uint16 or float; or a path
    centre : {"auto", "fit", "fixed"}
    config : SearchConfig
    engine : class
        :class:`~zoomcorr.calib.vote_engine.OpenCLVoteEngine` or its twin ``NumpyVoteEngine``.
    progress : callable, optional
    pattern : (int, int), "auto" or "none", optional

    Returns
    -------
    Estimate
    """
    return estimate_joint([image], centre, config, engine, pattern, progress)
