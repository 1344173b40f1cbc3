"""Importers: lensfun's database and OpenCV calibrations, converted to the division model.

lensfun describes distortion per focal length as a map from undistorted to
distorted radius, in units where 1 is half the shorter image side:

- ``poly3``:  r_d = r_u (1 - k1 + k1 r_u^2)
- ``poly5``:  r_d = r_u (1 + k1 r_u^2 + k2 r_u^4)
- ``ptlens``: r_d = r_u (a r_u^3 + b r_u^2 + c r_u + 1 - a - b - c)

Each is converted to the division model (centre at the image centre) by least
squares over the frame: the k1 whose corrected radius r_d / (1 + k1 r_d^2) best
matches, up to a uniform scale, the true undistorted radius at the frame's
pixels.
"""

from __future__ import annotations

import glob
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..host.calibration import Calibration
from ..host.errors import InputError
from .zoomfit import fit_zoom_law

LENSFUN_DIRS = ("/usr/share/lensfun/version_1", "/usr/share/lensfun", "/usr/local/share/lensfun/version_1")


def lensfun_forward(model, params, ru):
    """lensfun's r_d(r_u) in its normalised units (see the module docstring)."""
    ru = np.asarray(ru, dtype=np.float64)
    if model == "poly3":
        k1 = params["k1"]
        return ru * (1 - k1 + k1 * ru ** 2)
    if model == "poly5":
        return ru * (1 + params["k1"] * ru ** 2 + params.get("k2", 0.0) * ru ** 4)
    if model == "ptlens":
        a, b, c = params.get("a", 0.0), params.get("b", 0.0), params.get("c", 0.0)
        return ru * (a * ru ** 3 + b * ru ** 2 + c * ru + 1 - a - b - c)
    raise InputError(f"unknown lensfun distortion model {model!r}; expected poly3, poly5 or ptlens")


def frame_radii(width, height, step=8):
    """Distances (px) of a grid of the frame's pixels from its centre."""
    xs, ys = np.meshgrid(np.arange(0, width, step) - (width - 1) / 2, np.arange(0, height, step) - (height - 1) / 2)
    return np.hypot(xs, ys).ravel()


def division_k1_for(model, params, width, height, scale_free=True):
    """The division model's k1 (px^-2, centre at the image centre) closest to a lensfun model.

    lensfun's models keep radius 1 (half the shorter side) fixed and may
    magnify the centre, the division model keeps the centre's scale: they are
    compared up to a uniform scale of the corrected image (which changes no
    line's straightness). k1 minimises the corrected radius error over the
    frame's pixels (golden-section search, the scale solved in closed form).
    With ``scale_free=False`` the radii are matched as they are (no scale):
    the division model then also absorbs lensfun's central magnification.

    Returns
    -------
    (k1, error) : (float, float)
        k1 in px^-2 and the largest remaining error in corrected radius (px).
    """
    R = min(width, height) / 2
    rd = frame_radii(width, height)
    # the true undistorted radius of every distorted radius: invert lensfun's
    # monotone r_d(r_u) by bisection (in normalised units)
    target = rd / R
    lo, hi = np.zeros_like(target), np.full_like(target, 3.0 * target.max() + 1.0)
    for _ in range(60):
        mid = (lo + hi) / 2
        below = lensfun_forward(model, params, mid) < target
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    ru = (lo + hi) / 2 * R

    def fit(k1):
        u = rd / (1 + k1 * rd ** 2)
        scale = float(np.dot(u, ru) / max(np.dot(u, u), 1e-300)) if scale_free else 1.0
        return float(np.sum((scale * u - ru) ** 2)), scale * u

    kmax = 1.0 / rd.max() ** 2
    a, b = -0.99 * kmax, 0.99 * kmax
    g = (math.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = fit(c)[0], fit(d)[0]
    for _ in range(100):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = fit(c)[0]
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = fit(d)[0]
    k1 = (a + b) / 2
    return float(k1), float(np.max(np.abs(fit(k1)[1] - ru)))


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
    return hits[0]


def import_lensfun(name, width, height, db=None, kind="auto"):
    """A :class:`Calibration` for a lensfun lens at a frame size (the law fitted to its focal lengths)."""
    lens = find_lens(name, db)
    samples = []
    for focal, (model, params) in lens["distortion"].items():
        k1, err = division_k1_for(model, params, width, height)
        samples.append({"focal_mm": focal, "k1": k1, "xc": (width - 1) / 2, "yc": (height - 1) / 2,
                        "confident": True, "source": f"lensfun {lens['file']}: {model} {params}",
                        "conversion_error_px": err})
    if len(samples) < 3:
        raise InputError(f"{lens['maker']} {lens['model']} has {len(samples)} calibrated focal lengths; "
                         "a zoom law needs at least 3")
    f = [s["focal_mm"] for s in samples]
    law = fit_zoom_law(f, [s["k1"] for s in samples], [s["xc"] for s in samples], [s["yc"] for s in samples],
                       kind=kind)
    return Calibration((width, height), law, samples,
                       {"source": "lensfun", "lens": f"{lens['maker']} {lens['model']}", "law_kind": kind})


def import_opencv(path, focal_mm, width=None, height=None):
    """A one-focal-length :class:`Calibration` from an OpenCV calibration YAML/XML.

    Reads ``camera_matrix`` and ``distortion_coefficients`` (k1, k2, p1, p2[, k3]),
    and fits the division model's k1 and centre (the principal point) to the
    Brown model's radial part over the frame (tangential terms are ignored).
    The law is constant in f over a 1 mm band around ``focal_mm``.
    """
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise InputError(f"cannot read OpenCV calibration {str(path)!r}")
    try:
        K = fs.getNode("camera_matrix").mat()
        D = fs.getNode("distortion_coefficients").mat()
        w = width or int(fs.getNode("image_width").real() or 0)
        h = height or int(fs.getNode("image_height").real() or 0)
    finally:
        fs.release()
    if K is None or K.shape != (3, 3) or D is None or D.size < 4:
        raise InputError(f"{path}: needs camera_matrix (3x3) and distortion_coefficients (4 or more)")
    if not (w and h):
        raise InputError(f"{path}: no image_width/image_height; pass the frame size")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    d = D.ravel()
    k1b, k2b = d[0], d[1]
    k3b = d[4] if d.size > 4 else 0.0
    f = math.sqrt(fx * fy)
    # Brown: r_d = r_u (1 + k1 s^2 + k2 s^4 + k3 s^6), s = r_u / f (normalised)
    xs, ys = np.meshgrid(np.arange(0, w, 8) - cx, np.arange(0, h, 8) - cy)
    rd = np.hypot(xs, ys).ravel()
    lo, hi = np.zeros_like(rd), 3 * rd + 1
    for _ in range(60):
        mid = (lo + hi) / 2
        s2 = (mid / f) ** 2
        below = mid * (1 + k1b * s2 + k2b * s2 ** 2 + k3b * s2 ** 3) < rd
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    ru = (lo + hi) / 2
    k1 = float(np.sum(ru * rd ** 2 * (rd - ru)) / max(np.sum((ru * rd ** 2) ** 2), 1e-300))
    for _ in range(8):
        den = 1 + k1 * rd ** 2
        jac = -rd ** 3 / den ** 2
        k1 -= float(np.sum((rd / den - ru) * jac) / max(np.sum(jac * jac), 1e-300))
    fm = float(focal_mm)
    samples = [{"focal_mm": fm, "k1": k1, "xc": float(cx), "yc": float(cy), "confident": True,
                "source": f"OpenCV {Path(path).name}"}]
    from ..host.zoomlaw import Polynomial, ZoomLaw
    law = ZoomLaw(Polynomial((k1,)), Polynomial((float(cx),)), Polynomial((float(cy),)), (fm - 0.5, fm + 0.5),
                  choices={"k1": "constant", "xc": "constant", "yc": "constant"})
    return Calibration((w, h), law, samples, {"source": "OpenCV calibration", "file": str(path)})
