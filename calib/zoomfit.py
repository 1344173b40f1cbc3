"""Fitting zoom laws to per-focal-length samples (paper section 3.2, and beyond).

Kinds of curve, per parameter (k2, the second coefficient, takes the same
kinds as k1; a law whose samples all have k2 = 0 keeps k2 = 0):

``table``
    The paper's lookup table: linear between neighbouring focal lengths.
``spline``
    A shape-preserving cubic (PCHIP) through the samples in 1/f (in the
    position for a law keyed by zoom position): no swing between samples.
``paper``
    Eqs. (15)-(17): for k1 a quadratic in f below a breakpoint and
    a / (f + b)^2 + c above it, the breakpoint chosen by the fit; a straight
    line in f for the centre (eq. 17 as corrected in docs/paper-errata.md).
``inverse``
    A polynomial in 1/f (degree 2 for k1, 1 for the centre): on real zoom
    lenses distortion coefficients follow roughly 1/f.
``rational``
    a / (f + b)^2 + c over the whole range.
``auto``
    Per parameter, the form with the smallest leave-one-out error among
    polynomials in f and in 1/f of degree 1-3 (as the samples allow; a
    constant for the centre), the rational form and (up to 12 samples) the
    paper's for k1 and k2, and, when the law is used only inside the sampled
    range, the table. But inside the range and up to SPLINE_MAX_SAMPLES
    samples, k1 and k2 take the spline: on lensfun's zoom lenses it predicts
    held-out focal lengths from three to five samples much better than the
    form leave-one-out picks (``perf/lensfun_bench.py``), as leave-one-out
    on so few samples is itself noise. With more, the spline passes halfway
    between each sample and that form (HALFWAY): the smooth form alone
    averages estimated samples' noise out (``perf/zoom_calib_bench.py``: the
    spline through 8-10 estimated templates lowered the median error but
    raised the worst), the spline alone follows the lens where the form
    cannot; halfway, held-out focal lengths of lensfun's lenses come closer
    than by either. From two samples inside their range (and a frame size)
    at least PRIOR_LAW_MIN_SPAN apart (a zoom's ends, most likely), k1 and
    k2 follow the zoom-law prior's posterior mean between them
    (:func:`zoomcorr.calib.zoomprior.prior_law`): on lensfun's lenses held
    out by lens, closer than the line in 1/f two samples gave before.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from ..host.errors import InputError
from ..host.zoomkey import check_key
from ..host.zoomlaw import (
    ZERO,
    CorrectionSpline,
    Piecewise,
    Polynomial,
    Rational,
    Spline,
    Table,
    ZoomLaw,
    correction_radii,
)

KINDS = ("table", "spline", "paper", "inverse", "rational", "auto")

#: "auto" takes, of the k1 forms within K1_TOLERANCE times the smallest
#: leave-one-out error, the first in this order.
K1_PREFERENCE = ("poly2(1/f)", "poly1(1/f)", "rational", "poly3(1/f)", "paper", "table",
                 "poly1(f)", "poly2(f)", "poly3(f)")
K1_TOLERANCE = 1.25


def poly(f, v, degree, variable, w=None):
    x = f if variable == "f" else 1.0 / f
    return Polynomial(tuple(float(c) for c in np.polyfit(x, v, degree, w=w)), variable)


def _rational(f, v, start=None):
    """a / (f + b)^2 + c: b by a grid then a shrinking local search; a and c in closed form. Its pole
    (f = -b) stays below 0.9 times ``start``, where the form begins to apply (the samples' least ``f``
    by default)."""
    f = np.asarray(f, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    lo = -0.9 * (f.min() if start is None else min(float(start), f.min()))

    def fit_b(bs):
        """Least-squares a, c and the squared error for every b of ``bs`` (vectorised 2x2 solves)."""
        bs = np.atleast_1d(bs)
        u = 1.0 / (f[None, :] + bs[:, None]) ** 2
        n = len(f)
        su, suu = u.sum(1), (u * u).sum(1)
        sv, suv = v.sum(), (u * v).sum(1)
        det = n * suu - su * su
        ok = np.abs(det) > 1e-300
        a = np.where(ok, (n * suv - su * sv) / np.where(ok, det, 1), 0.0)
        c = (sv - a * su) / n
        err = ((a[:, None] * u + c[:, None] - v) ** 2).sum(1)
        return np.where(ok, err, np.inf), a, c

    grid = np.concatenate([np.linspace(lo, 0, 20, endpoint=False), np.geomspace(1e-3, 10 * f.max(), 80)])
    err, _, _ = fit_b(grid)
    b = float(grid[int(np.argmin(err))])
    step = max(abs(b) * 0.1, 1e-2)
    for _ in range(40):  # shrink around the best b
        cands = np.array([c for c in (b - step, b, b + step) if c > lo])
        err, _, _ = fit_b(cands)
        b = float(cands[int(np.argmin(err))])
        step *= 0.6
    _, a, c = fit_b(b)
    return Rational(float(a[0]), b, float(c[0]))


def _paper_k1(f, v):
    """Eqs. (15)-(16): quadratic below the breakpoint, rational above.

    The split of the samples is chosen by least squares; the breakpoint
    between the two samples either side of it is where the branches meet.
    """
    order = np.argsort(f)
    f, v = f[order], v[order]
    best = None
    for i in range(3, len(f) - 2):  # at least 3 samples each side
        below = poly(f[:i], v[:i], 2, "f")
        above = _rational(f[i:], v[i:], f[i - 1])     # it applies from the breakpoint, above f[i - 1]
        # the breakpoint: where the branches meet between the two samples
        # (the law stays continuous), else where they come closest
        gap = np.linspace(f[i - 1], f[i], 201)
        diff = below(gap) - above(gap)
        cross = np.flatnonzero(np.sign(diff[:-1]) != np.sign(diff[1:]))
        bp = float(gap[cross[0]] if len(cross) else gap[np.argmin(np.abs(diff))])
        err = float(np.sum((below(f[:i]) - v[:i]) ** 2) + np.sum((above(f[i:]) - v[i:]) ** 2))
        if best is None or err < best[0]:
            best = (err, Piecewise(float(bp), below, above))
    if best is None:
        raise InputError(f"the paper's k1 law needs at least 6 samples (3 each side of the breakpoint), got {len(f)}")
    return best[1]


#: 'auto' tries the paper's piecewise form up to this many samples.
PAPER_MAX_SAMPLES = 12
#: The distortion coefficients (the centre's curves are the others).
COEFFICIENTS = ("k1", "k2")


def candidates(n, name, with_table, inverse=True):
    """(label, fitter) pairs for 'auto', as the sample count allows; fitters take (f, v, w).

    Without ``inverse`` (a law keyed by zoom position, which may be 0), only
    forms in the variable itself: polynomials and the table.
    """
    out = []
    coefficient = name in COEFFICIENTS
    for variable, degree in itertools.product(("f", "1/f") if inverse else ("f",), (0, 1, 2, 3)):
        if n >= degree + 2 and not (degree == 0 and coefficient) and not (degree == 0 and variable == "1/f"):
            out.append((f"poly{degree}({variable})",
                        lambda f, v, w=None, d=degree, var=variable: poly(f, v, d, var, w)))
    if coefficient and n >= 4 and inverse:
        out.append(("rational", lambda f, v, w=None: _rational(f, v)))
    # leave-one-out still leaves 3 samples each side; beyond PAPER_MAX_SAMPLES the breakpoint
    # search makes its leave-one-out quadratic in the samples, and the smooth forms suffice
    if coefficient and 7 <= n <= PAPER_MAX_SAMPLES and inverse:
        out.append(("paper", lambda f, v, w=None: _paper_k1(f, v)))
    if with_table:
        out.append(("table", lambda f, v, w=None: Table(tuple(map(float, f)), tuple(map(float, v)))))
    return out


#: Up to this many samples 'auto' takes the spline for k1 and k2 where the law stays inside their range
#: (leave-one-out on so few is itself noise); past it the spline leans to the form of smallest
#: leave-one-out error (HALFWAY), which averages the samples' noise out where the spline would follow
#: it. 5: lensfun's lenses, all but one given, come closer so than with 6 (``perf/lensfun_bench.py``).
SPLINE_MAX_SAMPLES = 5


def spline_by_default(n, with_table):
    return with_table and n <= SPLINE_MAX_SAMPLES


#: From more samples than SPLINE_MAX_SAMPLES, inside the sampled range, 'auto' passes k1's and k2's
#: spline through points this far from each sample toward the form of smallest leave-one-out error.
HALFWAY = 0.5


def halfway(f, v, form):
    """The samples ``v`` moved HALFWAY toward ``form``'s values at their focal lengths ``f``."""
    return (1 - HALFWAY) * np.asarray(v, dtype=np.float64) + HALFWAY * np.asarray(form(f), dtype=np.float64)


def spline_fitter(variable="1/f"):
    """A fitter (f, v, w) -> :class:`Spline` in ``variable`` (weights ignored: it passes through the samples)."""
    return lambda f, v, w=None: Spline(tuple(map(float, f)), tuple(map(float, v)), variable)


def _complexity(label, n):
    """Number of coefficients of a candidate form (for the parsimony rule)."""
    if label.startswith("poly"):
        return int(label[4]) + 1
    return {"rational": 3, "paper": 6}.get(label, n)   # table, spline: one value per sample


def leave_one_out(f, v, fitter, w=None, ends=False):
    """Leave-one-out errors of ``fitter`` at the interior samples, and at the ends if ``ends``.

    Leaving out an end sample tests extrapolation: wanted when the law will
    be used beyond the samples. With weights ``w`` (1 / standard deviation),
    each error is weighted too.
    """
    order = np.argsort(f)
    f, v = f[order], v[order]
    w = None if w is None else np.asarray(w, float)[order]
    errs = []
    for i in (range(len(f)) if ends else range(1, len(f) - 1)):
        keep = np.arange(len(f)) != i
        try:
            curve = fitter(f[keep], v[keep], None if w is None else w[keep])
            errs.append(float(curve(f[i]) - v[i]) * (1.0 if w is None else w[i] / w.mean()))
        except (np.linalg.LinAlgError, InputError, ValueError):
            errs.append(math.inf)
    return np.array(errs)


def poly_leave_one_out(f, v, degree, variable, w=None, ends=False):
    """:func:`leave_one_out` of a polynomial fit, in closed form.

    A least-squares polynomial's leave-one-out residual is its residual
    divided by ``1 - h_ii`` (the hat matrix's diagonal), so all of them come
    from one fit: the cost does not grow with the square of the samples.
    """
    order = np.argsort(f)
    f, v = np.asarray(f, float)[order], np.asarray(v, float)[order]
    wt = np.ones(len(f)) if w is None else np.asarray(w, float)[order]
    x = f if variable == "f" else 1.0 / f
    e = _hat_leave_one_out(np.vander(x, degree + 1), v, wt) * (1.0 if w is None else wt / wt.mean())
    return e if ends else e[1:-1]


def _fit_one(name, f, v, kind, with_table, w=None, inverse=True):
    coefficient = name in COEFFICIENTS
    if name == "k2" and not np.any(v):
        return ZERO, "zero"
    if not inverse and kind in ("paper", "inverse", "rational"):
        raise InputError(f"law kind {kind!r} is a form in the focal length; a law keyed by zoom position "
                         f"takes table or auto")
    if kind == "table":
        return Table(tuple(map(float, f)), tuple(map(float, v))), "table"
    if kind == "spline" or (kind == "auto" and coefficient and spline_by_default(len(f), with_table)):
        var = "1/f" if inverse else "f"
        return spline_fitter(var)(f, v), f"spline({var})"
    if kind == "paper":
        return (_paper_k1(f, v), "paper") if coefficient else (poly(f, v, 1, "f", w), "paper (line)")
    if kind == "inverse":
        deg = 2 if coefficient else 1
        return poly(f, v, min(deg, len(f) - 1), "1/f", w), f"poly{deg}(1/f)"
    if kind == "rational":
        return (_rational(f, v), "rational") if coefficient else (poly(f, v, 1, "f", w), "line")
    return loo_form(name, f, v, with_table, w, inverse)


def loo_form(name, f, v, with_table, w=None, inverse=True):
    """The candidate form (:func:`candidates`) of smallest RMS leave-one-out error, fitted, and its label."""
    scores = []
    for label, fitter in candidates(len(f), name, with_table, inverse):
        e = _loo_errors(label, fitter, f, v, w, ends=not with_table)
        scores.append((float(np.sqrt(np.mean(e ** 2))) if len(e) else math.inf, label, fitter))
    label, fitter = _choose(scores, name, len(f))
    return fitter(f, v, w), label


def _hat_leave_one_out(X, v, wt):
    """Leave-one-out errors of the weighted linear least-squares fit ``X beta ~ v`` in closed form:
    each residual divided by ``1 - h_ii`` (the hat matrix's diagonal), all from one fit."""
    A = X * wt[:, None]
    q, rr = np.linalg.qr(A)
    if np.min(np.abs(np.diag(rr))) <= 1e-12 * np.max(np.abs(np.diag(rr))):
        raise np.linalg.LinAlgError("singular fit")
    beta = np.linalg.solve(rr, q.T @ (wt * v))
    h = np.sum(q * q, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = (X @ beta - v) / (1 - h)
    return np.where(h < 1 - 1e-12, e, np.inf)


def rational_leave_one_out(f, v, ends=False):
    """:func:`leave_one_out` of the rational form a / (f + b)^2 + c with b held at the full fit's.

    For a fixed b the form is linear in (a, c), so its leave-one-out errors come
    in closed form from one fit; b itself moves little when one of many samples
    is left out (it is refitted where the samples are few: see ``_loo_errors``).
    """
    order = np.argsort(f)
    f, v = np.asarray(f, float)[order], np.asarray(v, float)[order]
    b = _rational(f, v).b
    u = 1.0 / (f + b) ** 2
    e = _hat_leave_one_out(np.column_stack([u, np.ones_like(u)]), v, np.ones_like(v))
    return e if ends else e[1:-1]


#: Up to this many samples the rational form's leave-one-out refits b for every left-out
#: sample; beyond it b is held at the full fit's (closed form, see rational_leave_one_out).
RATIONAL_REFIT_MAX = 24


def _loo_errors(label, fitter, f, v, w, ends):
    """Leave-one-out errors (prediction minus sample) of one candidate form; closed forms for the
    polynomials, and for the rational form beyond RATIONAL_REFIT_MAX samples."""
    try:
        if label.startswith("poly"):
            return poly_leave_one_out(f, v, int(label[4]), label[6:-1], w, ends=ends)
        if label == "rational" and len(f) > RATIONAL_REFIT_MAX:
            return rational_leave_one_out(f, v, ends=ends)
    except np.linalg.LinAlgError:
        return np.full(len(f) if ends else max(len(f) - 2, 0), math.inf)
    return leave_one_out(f, v, fitter, w, ends=ends)


def _choose(scores, name, n):
    """Of the forms close to the smallest error (10 %; K1_TOLERANCE for the coefficients): for the
    centre (noisy where the distortion is weak) the simplest; for the coefficients the first in the
    order of K1_PREFERENCE (forms in 1/f first: real zoom lenses follow them, and leave-one-out on
    a handful of samples is itself noisy). ``scores``: (error, label, fitter)."""
    coefficient = name in COEFFICIENTS
    best = min(sc[0] for sc in scores)
    ok = [sc for sc in scores if sc[0] <= (K1_TOLERANCE if coefficient else 1.1) * best]
    if coefficient:
        rank = {lab: i for i, lab in enumerate(K1_PREFERENCE)}
        _, label, fitter = min(ok, key=lambda sc: (rank.get(sc[1], len(rank)), sc[0]))
    else:
        _, label, fitter = min(ok, key=lambda sc: (_complexity(sc[1], n), sc[0]))
    return label, fitter


def joint_loo_forms(f, k1, k2, with_table, radius_px, inverse=True):
    """k1(f) and k2(f) of one form, chosen by the leave-one-out error of the correction itself.

    The two coefficients trade off against each other from one focal length to the next; a form
    chosen for each by its own values can pair curves whose combination bends where neither does.
    Here every candidate form is scored by the largest error in corrected radius (px, out to
    ``radius_px``) of its leave-one-out (k1, k2) at each left-out focal length.
    """
    r = np.linspace(0.0, radius_px, 33)
    ends = not with_table
    sel = slice(None) if ends else slice(1, len(f) - 1)
    truth = r / (1 + np.outer(k1[sel], r * r) + np.outer(k2[sel], r ** 4))
    scores = []
    for label, fitter in candidates(len(f), "k1", with_table, inverse):
        p1 = k1[sel] + _loo_errors(label, fitter, f, k1, None, ends)
        p2 = k2[sel] + _loo_errors(label, fitter, f, k2, None, ends)
        with np.errstate(invalid="ignore", over="ignore"):
            den = 1 + np.outer(p1, r * r) + np.outer(p2, r ** 4)
            err = np.where(np.all(den > 0, axis=1), np.max(np.abs(r / np.where(den > 0, den, 1) - truth), axis=1),
                           math.inf)
        scores.append((float(np.sqrt(np.mean(err ** 2))) if len(err) else math.inf, label, fitter))
    label, fitter = _choose(scores, "k1", len(f))
    return (fitter(f, k1, None), label), (fitter(f, k2, None), label)


def _few_samples_law(f, vals, focal_range, key="focal_mm", prior_curves=None):
    """One sample: every parameter constant (a fixed lens, or one zoom position). Two: k1 and k2 from
    ``prior_curves`` where given (the zoom-law prior's shape between the two, see
    :func:`zoomcorr.calib.zoomprior.prior_law`), else linear in 1/f (in the zoom position for a law keyed
    by it); the centre constant (their mean)."""
    curves, choices = {}, {}
    var = "f" if key == "zoom" else "1/f"
    for name, v in zip(("k1", "xc", "yc", "k2"), vals):
        if name == "k2" and not np.any(v):
            curves[name], choices[name] = ZERO, "zero"
        elif prior_curves is not None and name in COEFFICIENTS:
            curves[name], choices[name] = prior_curves[name == "k2"], f"prior mean({var})"
        elif len(f) == 2 and name in COEFFICIENTS:
            curves[name], choices[name] = poly(f, v, 1, var), f"poly1({var})"
        else:
            curves[name], choices[name] = Polynomial((float(np.mean(v)),), "f"), "constant"
    return ZoomLaw(focal_range_mm=tuple(map(float, focal_range)), choices=choices, key=key, **curves)


def fit_zoom_law(focal_mm, k1, xc, yc, kind="auto", focal_range_mm=None, centre_std_px=None, k2=None,
                 frame_size=None, key="focal_mm", prior=None):
    """Fit a :class:`~zoomcorr.host.zoomlaw.ZoomLaw` to per-focal-length samples.

    Parameters
    ----------
    focal_mm, k1, xc, yc : array_like, shape (N,)
        Samples: focal length (mm), k1 (px^-2), centre (px); focal lengths
        distinct. One sample gives a constant law (a fixed lens, or one zoom
        position). Two give, with ``auto`` inside their range, a frame size
        and focal lengths at least PRIOR_LAW_MIN_SPAN times apart, k1 and k2
        through the zoom-law prior's posterior mean (the shape of lensfun's
        zoom lenses between two ends; ``prior``), else a law linear in 1/f;
        the kinds choose among forms from three samples on.
    kind : {"table", "spline", "paper", "inverse", "rational", "auto"} or dict
        One kind for every parameter, or a dict per parameter name.
    focal_range_mm : (float, float), optional
        The range the law may be evaluated in (outside it the nearest end is
        held). Defaults to the samples' range; a wider one (the lens's
        nominal range) lets a parametric law extrapolate there, and keeps
        'auto' from choosing the table, which cannot.
    centre_std_px : array_like, shape (N,), optional
        Uncertainty of each sample's centre (px): the centre's curves are
        fitted with weights 1/std. Where the distortion is weak the centre
        is barely observable, and such samples should not bend the law.
    k2 : array_like, shape (N,), optional
        The samples' second coefficient (px^-4); zero by default. Fitted with
        the same kinds as k1.
    frame_size : (int, int), optional
        The frames' (width, height). With it and a nonzero k2, ``auto``
        chooses one form for k1 and k2 together, by the leave-one-out error
        in corrected radius over the frame (see ``joint_loo_forms``);
        without it, each by its own values.
    key : {"focal_mm", "hfov_deg", "zoom"}
        What the law is keyed by; ``focal_mm`` and ``focal_range_mm`` are
        then in its variable (:func:`zoomcorr.host.zoomkey.to_law`: for a
        field of view, the focal length in sensor widths). A law keyed by zoom
        position is fitted with forms in the position only.
    prior : zoomcorr.calib.zoomprior.Prior, optional
        The prior two samples take their shape from (the package's by
        default; a cross-validation passes one that never saw the lens).

    Returns
    -------
    ZoomLaw
        With ``.choices`` naming the form chosen for each parameter.
    """
    k2 = np.zeros(np.size(focal_mm)) if k2 is None else k2
    arrays = [np.asarray(a, dtype=np.float64).ravel() for a in (focal_mm, k1, xc, yc, k2)]
    f = arrays[0]
    if len({len(a) for a in arrays}) != 1:
        raise InputError(f"focal_mm, k1, xc, yc and k2 must have equal lengths, got {[len(a) for a in arrays]}")
    if len(f) < 1:
        raise InputError("a zoom law needs at least 1 sample, got none")
    inverse = check_key(key) != "zoom"
    if not all(np.all(np.isfinite(a)) for a in arrays) or (inverse and np.any(f <= 0)):
        raise InputError("samples must be finite, with focal lengths > 0 mm" if inverse else "samples must be finite")
    if len(np.unique(f)) != len(f):
        raise InputError(f"focal lengths must be distinct, got {sorted(f.tolist())}")
    kinds = kind if isinstance(kind, dict) else {n: kind for n in ZoomLaw.PARAMETERS}
    for n, k in kinds.items():
        if k not in KINDS:
            raise InputError(f"law kind for {n} must be one of {', '.join(KINDS)}, got {k!r}")
    order = np.argsort(f)
    f, *vals = (a[order] for a in arrays)
    lo, hi = (float(f.min()), float(f.max())) if focal_range_mm is None else map(float, focal_range_mm)
    if not (lo <= f.min() and hi >= f.max() and (lo > 0 or not inverse)):
        raise InputError(f"focal_range_mm {focal_range_mm} must contain every sample ({f.min():g}-{f.max():g})")
    with_table = lo >= f.min() and hi <= f.max()
    if len(f) < 3:
        from .zoomprior import PRIOR_LAW_MIN_SPAN, prior_law
        auto = all(kinds.get(n, kinds.get("k1", "auto")) == "auto" for n in COEFFICIENTS)
        # two ends of a zoom (inside their range, far enough apart, distorted): the prior's shape
        shaped = len(f) == 2 and auto and with_table and inverse and frame_size is not None \
            and f[1] >= PRIOR_LAW_MIN_SPAN * f[0] and (np.any(vals[0]) or np.any(vals[3]))
        curves = prior_law(f, vals[0], vals[3], frame_size, prior) if shaped else None
        return _few_samples_law(f, vals, (lo, hi), key, curves)
    w_c = None
    if centre_std_px is not None:
        sd = np.asarray(centre_std_px, dtype=np.float64).ravel()[order]
        if len(sd) != len(f):
            raise InputError(f"centre_std_px must have {len(f)} values, got {len(sd)}")
        sd = np.where(np.isfinite(sd) & (sd > 0), sd, np.nanmax(np.where(np.isfinite(sd), sd, np.nan)) * 10
                      if np.any(np.isfinite(sd)) else 1.0)
        w_c = 1.0 / np.maximum(sd, 1e-3)
    curves, choices = {}, {}
    k1_kind, k2_kind = kinds.get("k1", "auto"), kinds.get("k2", kinds.get("k1", "auto"))
    with_k2 = frame_size is not None and bool(np.any(vals[3]))
    def joint_forms():   # one form for k1 and k2, chosen by the correction's leave-one-out error
        return joint_loo_forms(f, vals[0], vals[3], with_table, math.hypot(*frame_size) / 2, inverse)

    halfway_to = {}
    if with_table and not spline_by_default(len(f), with_table):
        # 'auto' past SPLINE_MAX_SAMPLES inside the range: the spline (below) through the samples
        # moved HALFWAY to the form of smallest leave-one-out error
        if with_k2 and k1_kind == k2_kind == "auto":
            (c1, label), (c2, _) = joint_forms()
            forms = {"k1": (c1, label), "k2": (c2, label)}
        else:
            forms = {name: loo_form(name, f, vals[i], with_table, None, inverse)
                     for name, i, k in (("k1", 0, k1_kind), ("k2", 3, k2_kind))
                     if k == "auto" and (name == "k1" or np.any(vals[i]))}
        for name, (form, label) in forms.items():
            i = 0 if name == "k1" else 3
            vals[i] = halfway(f, vals[i], form)
            halfway_to[name] = f" halfway to {label}"
        kinds = {"k2": k2_kind, **kinds, **dict.fromkeys(forms, "spline")}
        k1_kind, k2_kind = kinds.get("k1", "auto"), kinds["k2"]
    pair = with_k2 and (k1_kind == k2_kind == "spline"
                        or (k1_kind == k2_kind == "auto" and spline_by_default(len(f), with_table)))
    if pair:   # k1 and k2 together: splines of the correction at two radii
        var = "1/f" if inverse else "f"
        curves["k1"], curves["k2"] = CorrectionSpline.fit(f, vals[0], vals[3], correction_radii(frame_size), var)
        choices["k1"] = choices["k2"] = f"correction spline({var})"
    elif with_k2 and k1_kind == k2_kind == "auto":
        (curves["k1"], choices["k1"]), (curves["k2"], choices["k2"]) = joint_forms()
    for name, v in zip(("k1", "xc", "yc", "k2"), vals):
        if name not in curves:
            curves[name], choices[name] = _fit_one(name, f, v, kinds.get(name, kinds.get("k1", "auto"))
                                                   if name == "k2" else kinds.get(name, "auto"), with_table,
                                                   None if name in COEFFICIENTS else w_c, inverse)
    for name, tail in halfway_to.items():
        choices[name] += tail
    return ZoomLaw(focal_range_mm=(lo, hi), choices=choices, key=key, **curves)
