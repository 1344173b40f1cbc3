"""The plumb-line fit of the division model to points of known lines: centre and k2 only where they pay.

:func:`fit_lines` fits k1 with the centre at the image centre, then frees the
centre where the data determine it (MAX_CENTRE_STD_FRACTION, not stopped at
CENTRE_WINDOW's edge), then adds k2 where the Bayesian information criterion
says it pays and it changes the correction by MIN_K2_EFFECT_PX.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..host.errors import InputError
from ..host.model import DivisionModel
from .edges import Edges
from .metrics import model_difference
from .refine import refine, robust_cost
from .search import DEFAULT_CONFIG, SearchConfig

#: The centre is fitted where its standard deviation is at most this fraction of the shorter
#: image side (and the fit did not stop at the window's edge); else it is fixed at the image centre.
MAX_CENTRE_STD_FRACTION = 0.01
#: The refinement keeps the centre in the central CENTRE_WINDOW of the width and height.
CENTRE_WINDOW = 0.2
#: k2 is kept only where its model's correction differs from the one-parameter one's by at
#: least this much somewhere in the frame (px, up to a uniform scale and shift).
MIN_K2_EFFECT_PX = 0.1


def at_edge(m, w, h, window=CENTRE_WINDOW):
    """The centre stopped at the refinement's window (within 1 px of it)."""
    return abs(m.xc - (w - 1) / 2) > window / 2 * w - 1 or abs(m.yc - (h - 1) / 2) > window / 2 * h - 1


@dataclass
class LineFit:
    """What :func:`fit_lines` chose and why."""

    refinement: object
    centre_mode: str
    bic_gain: float
    free_std: tuple


def fit_lines(points, groups, shape, start, centre="auto", config: SearchConfig = DEFAULT_CONFIG, k2=True,
              from_start=False):
    """Plumb-line fit of the division model to points of known lines.

    The one-parameter model with the centre fixed at the image centre first;
    then with the centre free, kept where ``centre`` is ``"fit"`` or, for
    ``"auto"``, where the data determine it; then k2, kept by the Bayesian
    information criterion.

    Parameters
    ----------
    points : ndarray (N, 2)
    groups : ndarray of int (N,)
        The line of each point.
    shape : (int, int)
        (height, width).
    start : DivisionModel
    centre : {"auto", "fit", "fixed"}
    k2 : bool
        Try the second coefficient (False: the one-parameter model only).
    from_start : bool
        The first fit refits k1 alone from ``start``, its centre and k2 kept (a calibration checked
        against new lines), instead of the one-parameter model at the image centre.

    Returns
    -------
    LineFit
    """
    if centre not in ("auto", "fit", "fixed"):
        raise InputError(f"centre must be auto, fit or fixed, got {centre!r}")
    h, w = shape
    e = Edges.of_points(points, shape)
    c0 = ((w - 1) / 2, (h - 1) / 2)
    best = refine(e, start if from_start else DivisionModel(start.k1, *c0), config, fit_centre=False,
                  groups=groups, centre_window=CENTRE_WINDOW)
    mode, free_std = "fixed", (math.inf, math.inf)
    if centre != "fixed":
        sx, sy = (start.xc, start.yc) if not at_edge(start, w, h) else c0
        free = refine(e, DivisionModel(best.model.k1, sx, sy), config, fit_centre=True, groups=groups,
                      centre_window=CENTRE_WINDOW)
        free_std = tuple(free.param_std[1:3])
        determined = max(free_std) <= MAX_CENTRE_STD_FRACTION * min(w, h) and not at_edge(free.model, w, h)
        if centre == "fit" or determined:
            best, mode = free, "fitted"
    fitted = mode == "fitted"
    if not k2:
        return LineFit(best, mode, 0.0, free_std)
    two = refine(e, best.model, config, fit_centre=fitted, fit_k2=True, groups=groups, centre_window=CENTRE_WINDOW)
    bic = 0.0
    if not (fitted and at_edge(two.model, w, h)):
        c1, n = robust_cost(e, groups, best.model)
        c2, _ = robust_cost(e, groups, two.model)
        if c2 > 0 and c1 > c2 and model_difference(two.model, best.model, w, h) >= MIN_K2_EFFECT_PX:
            bic = n * math.log(c1 / c2) - math.log(n)
    if bic > 0:
        best = two
    return LineFit(best, mode, bic, free_std)
