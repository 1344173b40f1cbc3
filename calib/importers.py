"""Importers: lensfun's database and OpenCV calibrations, converted to the division model.

lensfun describes distortion per focal length as a map from undistorted to
distorted radius, in units where 1 is half the shorter side of the sensor
the profile was made on (taken here as a 4:3 frame whose corner is the
frame's corner):

- ``poly3``:  r_d = r_u (1 - k1 + k1 r_u^2)
- ``poly5``:  r_d = r_u (1 + k1 r_u^2 + k2 r_u^4)
- ``ptlens``: r_d = r_u (a r_u^3 + b r_u^2 + c r_u + 1 - a - b - c)

OpenCV's (Brown's) model maps undistorted to distorted too, in units of the
focal length: r_d = r_u (1 + k1 s^2 + k2 s^4 + k3 s^6), s = r_u / f (the
tangential terms are left out: the division model is radial).

Each is converted to the division model by least squares over the frame
(:func:`fit_division`): the k1 (and k2) whose corrected radius
r_d / (1 + k1 r_d^2 + k2 r_d^4) best matches the true undistorted radius at
the frame's pixels, up to a uniform scale of the corrected image (which
changes no line's straightness). Every imported sample records the fit's
residual: the largest error in corrected radius over the frame, px.
"""

from __future__ import annotations

import glob
import math
import os
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..host.calibration import Calibration
from ..host.errors import InputError
from ..host.model import DivisionModel
from .zoomfit import fit_zoom_law

LENSFUN_DIRS = ("/usr/share/lensfun/version_1", "/usr/share/lensfun", "/usr/local/share/lensfun/version_1")
#: The model choices of the importers: one or two coefficients, or the better (the default).
MODEL_CHOICES = ("k1", "k1k2", "best")
#: "best" keeps k2 when it lowers the conversion residual below this fraction of k1's alone.
K2_GAIN = 0.9


def lensfun_forward(model, params, ru):
    """lensfun's r_d(r_u) in its normalised units (see the module docstring)."""
    ru = np.asarray(ru, dtype=np.float64)
    if model == "poly3":
        k1 = params.get("k1", 0.0)   # lensfun's defaults for a missing coefficient: 0
        return ru * (1 - k1 + k1 * ru ** 2)
    if model == "poly5":
        return ru * (1 + params.get("k1", 0.0) * ru ** 2 + params.get("k2", 0.0) * ru ** 4)
    if model == "ptlens":
        a, b, c = params.get("a", 0.0), params.get("b", 0.0), params.get("c", 0.0)
        return ru * (a * ru ** 3 + b * ru ** 2 + c * ru + 1 - a - b - c)
    raise InputError(f"unknown lensfun distortion model {model!r}; expected poly3, poly5 or ptlens")


def lensfun_unit(width, height, aspect=4 / 3):
    """lensfun's unit radius (px) on a ``width x height`` frame: half the shorter side of the
    ``aspect`` frame with the same diagonal (the profile's sensor, corner to corner)."""
    return math.hypot(width, height) / 2 / math.hypot(aspect, 1.0)


def frame_radii(width, height, n=400, centre=None):
    """``n`` radii (px) evenly from 0 to the frame's farthest pixel centre from ``centre``
    (the image centre by default): every radius the frame holds, once (the fits and their
    largest errors are over these, so the corners count as much as the middle)."""
    cx, cy = centre if centre is not None else ((width - 1) / 2, (height - 1) / 2)
    far = math.hypot(max(cx, width - 1 - cx), max(cy, height - 1 - cy))
    return np.linspace(0.0, far, n)


def invert_radial(forward, rd, hi=None):
    """r_u with forward(r_u) = rd, on forward's first increasing branch from 0.

    ``forward`` is sampled densely out to ``hi`` (3 rd.max() + 1 by default)
    and inverted by interpolation, then polished by bisection-safe secant
    steps; raises :class:`InputError` where ``rd`` lies beyond the branch
    (the model folds back inside the frame).
    """
    rd = np.asarray(rd, np.float64)
    hi = hi if hi is not None else 3.0 * float(rd.max()) + 1.0
    grid = np.linspace(0.0, hi, 40001)
    f = forward(grid)
    rising = np.flatnonzero(np.diff(f) <= 0)
    end = rising[0] + 1 if len(rising) else len(grid)
    if rd.max() > f[end - 1]:
        raise InputError(f"the distortion model folds back at r = {grid[end - 1]:.4g} before reaching the "
                         f"frame's radius {rd.max():.4g}")
    lo_i = np.clip(np.searchsorted(f[:end], rd) - 1, 0, max(end - 2, 0))
    a, b = grid[lo_i], grid[lo_i + 1]
    fa, fb = f[lo_i], f[lo_i + 1]
    for _ in range(3):  # regula falsi inside each grid cell
        mid = np.where(fb > fa, a + (rd - fa) * (b - a) / np.where(fb > fa, fb - fa, 1), a)
        fm = forward(mid)
        below = fm < rd
        a, fa = np.where(below, mid, a), np.where(below, fm, fa)
        b, fb = np.where(below, b, mid), np.where(below, fb, fm)
    return np.where(fb > fa, a + (rd - fa) * (b - a) / np.where(fb > fa, fb - fa, 1), a)


def fit_division(rd, ru, parameters="k1k2", scale_free=True, minimax_rounds=20):
    """The division model's (k1, k2) whose corrected radii best match ``ru``.

    Parameters
    ----------
    rd, ru : ndarray
        Distorted radii (px) over the frame and the true undistorted radius
        of each (px).
    parameters : {"k1", "k1k2"}
        Fit k1 alone (k2 = 0) or both.
    scale_free : bool
        Compare up to a uniform scale (which changes no line's straightness);
        ``False`` matches the radii as they are.
    minimax_rounds : int
        After the least-squares fit, rounds of reweighting (Lawson's
        algorithm) towards the smallest largest error; 0: least squares.

    Returns
    -------
    (k1, k2, residual) : (float, float, float)
        px^-2, px^-4, and the largest error in corrected radius (px, at
        the fitted scale).
    """
    rd, ru = np.asarray(rd, np.float64), np.asarray(ru, np.float64)
    # scaled so that the normal equations are well conditioned
    R = float(rd.max())
    x, y = rd / R, ru / R
    cols = 2 if parameters == "k1k2" else 1
    sel = x > 0
    # a linear start: x / y = s (1 + a x^2 + b x^4), weighted by y (errors in radius)
    powers = [x[sel] ** (2 * (i + 1)) for i in range(cols)]
    if scale_free:
        A = np.column_stack([np.ones(sel.sum())] + powers) * y[sel, None]
        sol, *_ = np.linalg.lstsq(A, x[sel], rcond=None)
        theta = np.array([1.0 / sol[0]] + list(sol[1:] / sol[0]))  # (1/s, a[, b])
    else:
        A = np.column_stack(powers) * y[sel, None]
        sol, *_ = np.linalg.lstsq(A, x[sel] - y[sel], rcond=None)
        theta = np.array([1.0] + list(sol))

    def residual(t):
        den = 1 + t[1] * x ** 2 + (t[2] * x ** 4 if cols == 2 else 0)
        return np.where(den > 0, t[0] * x / np.where(den > 0, den, 1), np.inf) - y

    def jac(t):
        den = 1 + t[1] * x ** 2 + (t[2] * x ** 4 if cols == 2 else 0)
        cols_ = [x / den] if scale_free else []
        cols_.append(-t[0] * x ** 3 / den ** 2)
        if cols == 2:
            cols_.append(-t[0] * x ** 5 / den ** 2)
        return np.column_stack(cols_)

    free = slice(0, None) if scale_free else slice(1, None)

    def gauss_newton(theta, w, iterations=30):
        """Weighted least squares from theta, steps halved until the cost falls."""
        sw = np.sqrt(w)
        cost = np.sum(w * residual(theta) ** 2)
        for _ in range(iterations):
            step, *_ = np.linalg.lstsq(jac(theta) * sw[:, None], -sw * residual(theta), rcond=None)
            for _ in range(20):
                new = theta.copy()
                new[free] += step
                c = np.sum(w * residual(new) ** 2)
                if c <= cost:
                    break
                step = step / 2
            else:
                return theta
            done = cost - c <= 1e-15 * max(cost, 1e-300)
            theta, cost = new, c
            if done:
                break
        return theta

    # least squares, then Lawson's reweighting towards the smallest largest error (the
    # figure that matters for a correction: the frame's corners), kept where it helps
    w = np.full(len(x), 1.0 / len(x))
    theta = gauss_newton(theta, w)
    best = (np.max(np.abs(residual(theta))), theta)
    for _ in range(minimax_rounds):
        w = w * (np.abs(residual(theta)) + 1e-12)
        w /= w.sum()
        theta = gauss_newton(theta, w, 10)
        worst = np.max(np.abs(residual(theta)))
        if worst < best[0]:
            best = (worst, theta)
    theta = best[1]
    k1 = float(theta[1] / R ** 2)
    k2 = float(theta[2] / R ** 4) if cols == 2 else 0.0
    return k1, k2, float(np.max(np.abs(residual(theta))) * R)


def choose_models(fit, items, parameters="best"):
    """One model choice for a set of samples (a lens's focal lengths, a set of calibration files).

    ``fit(item, "k1" | "k1k2")`` gives ``(DivisionModel, residual_px)`` for each item.
    ``parameters="best"`` uses k2 for all items where the two-parameter fits are valid for all
    and bring the set's largest residual under ``K2_GAIN`` times the one-parameter fits'; k1 alone
    for all otherwise (a zoom law then sees coefficients of one model, not k1 jumping where k2
    comes and goes).

    Returns
    -------
    list of (DivisionModel, residual_px), one per item
    """
    if parameters not in MODEL_CHOICES:
        raise InputError(f"model must be one of {', '.join(MODEL_CHOICES)}, got {parameters!r}")
    one = [fit(item, "k1") for item in items]
    if parameters == "k1":
        return one
    try:
        two = [fit(item, "k1k2") for item in items]
    except InputError:
        if parameters == "k1k2":
            raise
        return one
    if parameters == "k1k2" or max(e for _, e in two) < K2_GAIN * max(e for _, e in one):
        return two
    return one


def convert(rd, ru, centre, width, height, parameters="best", scale_free=True):
    """A :class:`DivisionModel` fitted to radii (:func:`fit_division`), checked on the frame.

    ``parameters``: ``"k1"``, ``"k1k2"`` (an :class:`InputError` where that fit leaves the
    model's domain over the frame) or ``"best"`` (:func:`choose_models` for this one sample).

    Returns
    -------
    (DivisionModel, residual_px)
    """
    if parameters not in ("k1", "k1k2"):
        return choose_models(lambda _, p: convert(rd, ru, centre, width, height, p, scale_free), [None],
                             parameters)[0]
    if parameters == "k1":
        k1, _, err = fit_division(rd, ru, "k1", scale_free)
        kmax = DivisionModel(0.0, *centre).k1_limit(width, height)
        if not abs(k1) < kmax:  # beyond what one coefficient can do over this frame: its nearest valid value
            k1 = math.copysign(0.99 * kmax, k1)
            err = float(np.max(np.abs(rd / (1 + k1 * rd ** 2) - ru)))
        return DivisionModel(k1, *centre), err
    k1, k2, err = fit_division(rd, ru, "k1k2", scale_free)
    two = DivisionModel(k1, *centre, k2=k2)
    try:
        two.check_domain(width, height)
    except InputError:
        raise InputError(f"the two-parameter fit ({two}) is outside the model's domain over the "
                         f"{width}x{height} frame; use the one-parameter model") from None
    return two, err


def lensfun_model_for(model, params, width, height, parameters="best", scale_free=True):
    """The division model (centre at the image centre) closest to a lensfun profile.

    lensfun's models keep radius 1 fixed and may magnify the centre, the
    division model keeps the centre's scale: they are compared up to a
    uniform scale of the corrected image (``scale_free``; with ``False`` the
    radii are matched as they are, and k1 also absorbs lensfun's central
    magnification).

    Returns
    -------
    (DivisionModel, residual_px)
    """
    unit = lensfun_unit(width, height)
    rd = frame_radii(width, height)
    ru = invert_radial(lambda r: lensfun_forward(model, params, r), rd / unit) * unit
    return convert(rd, ru, ((width - 1) / 2, (height - 1) / 2), width, height, parameters, scale_free)


def division_k1_for(model, params, width, height, scale_free=True):
    """The one-parameter k1 (px^-2) closest to a lensfun profile, and the residual (px)."""
    m, err = lensfun_model_for(model, params, width, height, "k1", scale_free)
    return m.k1, err


def lensfun_files(db=None):
    """The XML files of a lensfun database (a file, a folder, or the usual system folders)."""
    places = [db] if db else [d for d in LENSFUN_DIRS if os.path.isdir(d)]
    files = []
    for p in places:
        if p and os.path.isfile(p):
            files.append(p)
        elif p and os.path.isdir(p):
            files.extend(sorted(glob.glob(os.path.join(p, "*.xml"))))
    return files


def lensfun_lenses(db=None):
    """Every lens of the database: dicts of maker, model, and distortion samples per focal length."""
    files = lensfun_files(db)
    if not files:
        raise InputError("no lensfun database found; install Debian's liblensfun-data-v1 or pass its path")
    lenses = []
    for f in files:
        try:
            root = ET.parse(f).getroot()
        except ET.ParseError as exc:
            raise InputError(f"lensfun file {f} is not valid XML ({exc})") from None
        for lens in root.iter("lens"):
            maker = (lens.findtext("maker") or "").strip()
            model = (lens.findtext("model") or "").strip()
            samples = {}
            for d in lens.iter("distortion"):
                try:
                    focal = float(d.get("focal"))
                    params = {k: float(v) for k, v in d.attrib.items() if k not in ("model", "focal")}
                except (TypeError, ValueError):
                    continue
                if d.get("model") in ("poly3", "poly5", "ptlens"):
                    samples[focal] = (d.get("model"), params)
            lenses.append({"maker": maker, "model": model, "file": os.path.basename(f),
                           "type": (lens.findtext("type") or "rectilinear").strip(),
                           "distortion": dict(sorted(samples.items()))})
    return lenses


def find_lens(name, db=None):
    """The lens whose "maker model" contains every word of ``name`` (case-insensitive)."""
    words = name.lower().split()
    hits = [ln for ln in lensfun_lenses(db)
            if all(w in f"{ln['maker']} {ln['model']}".lower() for w in words) and ln["distortion"]]
    if not hits:
        raise InputError(f"no lens matching {name!r} with distortion data in the lensfun database")
    hits.sort(key=lambda ln: (-len(ln["distortion"]), ln["model"]))
    full = [f"{ln['maker']} {ln['model']}" for ln in hits]
    exact = [ln for ln, f in zip(hits, full) if f.lower() == " ".join(words) or ln["model"].lower() == " ".join(words)]
    if exact:
        return exact[0]
    others = sorted(set(full[1:]) - {full[0]})
    if others:
        shown = "; ".join(others[:5]) + (f"; and {len(others) - 5} more" if len(others) > 5 else "")
        warnings.warn(f"{len(others) + 1} lenses match {name!r}: took {full[0]!r} (the most calibrated focal "
                      f"lengths); the others: {shown} (give more of the name to choose)", RuntimeWarning,
                      stacklevel=3)
    return hits[0]


def lens_models(distortion, width, height, parameters="best"):
    """Division models for every focal length of a lensfun lens, one choice for the whole lens
    (:func:`choose_models`).

    Returns
    -------
    list of (focal_mm, DivisionModel, residual_px, (lensfun model, params))
    """
    items = list(distortion.items())
    fits = choose_models(lambda item, p: lensfun_model_for(*item[1], width, height, p), items, parameters)
    return [(f, m, e, prof) for (f, prof), (m, e) in zip(items, fits)]


def _law_from_samples(samples, kind, frame_size):
    f = [s["focal_mm"] for s in samples]
    return fit_zoom_law(f, [s["k1"] for s in samples], [s["xc"] for s in samples], [s["yc"] for s in samples],
                        kind=kind, k2=[s.get("k2", 0.0) for s in samples], frame_size=frame_size)


def import_lensfun(name, width, height, db=None, kind="auto", parameters="best"):
    """A :class:`Calibration` for a lensfun lens at a frame size (the law fitted to its focal lengths).

    The model is chosen for the whole lens (:func:`lens_models`). Each sample
    records ``fit_residual_px``, the conversion's largest error in corrected
    radius over the frame. ``kind`` as :func:`~zoomcorr.calib.zoomfit.fit_zoom_law`'s.
    """
    lens = find_lens(name, db)
    samples = []
    for focal, m, err, (model, params) in lens_models(lens["distortion"], width, height, parameters):
        samples.append({"focal_mm": focal, "k1": m.k1, "k2": m.k2, "xc": m.xc, "yc": m.yc,
                        "model": m.parameters, "confident": True,
                        "source": f"lensfun {lens['file']}: {model} {params}", "fit_residual_px": err})
    if len(samples) < 3:
        raise InputError(f"{lens['maker']} {lens['model']} has {len(samples)} calibrated focal lengths; "
                         "a zoom law needs at least 3")
    law = _law_from_samples(samples, kind, (width, height))
    return Calibration((width, height), law, samples,
                       {"source": "lensfun", "lens": f"{lens['maker']} {lens['model']}", "law_kind": kind,
                        "model": parameters})


def _read_opencv(path, width=None, height=None):
    """K (3x3), D and the frame size from an OpenCV FileStorage (YAML/XML/JSON)."""
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error:
        fs = None
    if fs is None or not fs.isOpened():
        raise InputError(f"cannot read OpenCV calibration {str(path)!r}")
    try:
        def node(*names):
            for n in names:
                nd = fs.getNode(n)
                if not nd.empty():
                    return nd
            return None

        k_node, d_node = node("camera_matrix", "K", "cameraMatrix"), node("distortion_coefficients", "D",
                                                                          "dist_coeffs", "distCoeffs")
        K = k_node.mat() if k_node is not None else None
        D = d_node.mat() if d_node is not None else None
        wn, hn = node("image_width", "width"), node("image_height", "height")
        w = width or int(wn.real() if wn is not None else 0)
        h = height or int(hn.real() if hn is not None else 0)
    finally:
        fs.release()
    if K is None or K.shape != (3, 3) or D is None or D.size < 4:
        raise InputError(f"{path}: needs camera_matrix (or K, 3x3) and distortion_coefficients (or D, "
                         "4 or more values)")
    if not (w and h):
        raise InputError(f"{path}: no image_width/image_height; pass the frame size")
    return K.astype(np.float64), D.ravel().astype(np.float64), int(w), int(h)


def opencv_model_for(K, D, width, height, parameters="best"):
    """The division model (centre at the principal point) closest to a Brown model's radial part.

    Returns
    -------
    (DivisionModel, residual_px)
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    k1b, k2b = D[0], D[1]
    k3b = D[4] if D.size > 4 else 0.0
    f = math.sqrt(fx * fy)
    rd = frame_radii(width, height, centre=(cx, cy))

    def brown(ru):
        s2 = (ru / f) ** 2
        return ru * (1 + k1b * s2 + k2b * s2 ** 2 + k3b * s2 ** 3)

    ru = invert_radial(brown, rd)
    return convert(rd, ru, (float(cx), float(cy)), width, height, parameters, scale_free=False)


def import_opencv(items, focal_mm=None, width=None, height=None, parameters="best", kind="auto"):
    """A :class:`Calibration` from OpenCV calibrations, one per focal length (one model choice for
    all of them, :func:`choose_models`).

    Parameters
    ----------
    items : path, or sequence of (path, focal_mm)
        OpenCV FileStorage files (YAML/XML) with ``camera_matrix`` (or ``K``)
        and ``distortion_coefficients`` (or ``D``: k1, k2, p1, p2[, k3]), and
        the focal length each was made at. With one file, ``focal_mm`` gives
        its focal length.
    width, height : int, optional
        Frame size, where the files have no ``image_width`` / ``image_height``.
    parameters : {"k1", "k1k2", "best"}
        The division model's coefficients.
    kind : str
        The zoom law's kind, with several files.

    The division model's centre is the principal point, and its
    coefficients fit the Brown model's radial part over the frame
    (tangential terms are ignored); each sample records the fit's
    residual. One file gives a constant law over a 1 mm band around its
    focal length.
    """
    if isinstance(items, (str, os.PathLike)):
        if focal_mm is None:
            raise InputError(f"give the focal length of {str(items)!r}")
        items = [(items, focal_mm)]
    files, size = [], None
    for path, focal in items:
        K, D, w, h = _read_opencv(path, width, height)
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise InputError(f"{path} is for {w}x{h} frames, the others for {size[0]}x{size[1]}")
        files.append((K, D))
    fits = choose_models(lambda kd, p: opencv_model_for(*kd, *size, p), files, parameters)
    samples = [{"focal_mm": float(focal), "k1": m.k1, "k2": m.k2, "xc": m.xc, "yc": m.yc, "model": m.parameters,
                "confident": True, "source": f"OpenCV {Path(path).name}", "fit_residual_px": err}
               for (path, focal), (m, err) in zip(items, fits)]
    focals = [s["focal_mm"] for s in samples]
    if len(set(focals)) != len(focals):
        raise InputError(f"focal lengths must be distinct, got {sorted(focals)}")
    samples.sort(key=lambda s: s["focal_mm"])
    if len(samples) == 1:
        from ..host.zoomlaw import Polynomial, ZoomLaw
        s = samples[0]
        fm = s["focal_mm"]
        law = ZoomLaw(Polynomial((s["k1"],)), Polynomial((s["xc"],)), Polynomial((s["yc"],)), (fm - 0.5, fm + 0.5),
                      choices={"k1": "constant", "k2": "constant", "xc": "constant", "yc": "constant"},
                      k2=Polynomial((s["k2"],)))
    elif len(samples) == 2:
        raise InputError("a zoom law needs at least 3 focal lengths (or one); got 2 OpenCV files")
    else:
        law = _law_from_samples(samples, kind, size)
    return Calibration(size, law, samples, {"source": "OpenCV calibration",
                                            "files": [str(p) for p, _ in items], "model": parameters})
