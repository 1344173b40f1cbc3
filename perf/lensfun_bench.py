"""Zoom laws on real lenses: leave-one-out prediction over lensfun's database.

Every rectilinear zoom lens with at least 5 calibrated focal lengths is
converted to the division model at 720x576 (``zoomcorr.calib.importers``,
the importer's defaults: up to a uniform scale, k2 for the whole lens where
it fits better; ``--model k1``: the one-parameter model). Each interior
focal length is left out in turn, the law is fitted to the others (k1 and k2
with the same kind) and evaluated there, and the error is measured against
the lens itself: the largest difference over the frame between the radius
the law's model corrects to and the true undistorted radius of the left-out
profile (px), up to a uniform scale (which changes no line's straightness).
``lensfun`` is lensfun's own way, scored the same: its profile's
coefficients interpolated from the other focal lengths (a cubic Hermite
spline through coefficient * f), where all of a lens's profiles are of one
kind; ``floor`` is the conversion's own error at the left-out focal length
(what a law cannot beat). Reported: median and 90th percentile over all
left-out cases. Skips cleanly where no database is found (Debian's
liblensfun-data-v1, or ``--db PATH``).

Run: ``python -m zoomcorr.perf.lensfun_bench [--db PATH] [--max-lenses N] [--model k1|best]``;
writes ``perf/results/lensfun.json`` (``lensfun_k1.json`` for ``--model k1``).
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from ..calib.importers import (
    frame_radii,
    invert_radial,
    lens_models,
    lensfun_forward,
    lensfun_lenses,
    lensfun_unit,
)
from ..calib.zoomfit import fit_zoom_law, poly
from ..host.errors import InputError
from .common import finish_figure, lensfun_parser, write_json

W, H = 720, 576
KINDS = ("table", "quadratic_f", "rational", "inverse", "auto", "kf_hermite", "lensfun", "floor")


def hermite_kf(f, k, x):
    """k(x) from a Catmull-Rom (cubic Hermite) spline through k*f, divided by x (lensfun-like)."""
    v = k * f
    i = int(np.clip(np.searchsorted(f, x) - 1, 0, len(f) - 2))

    def slope(j):
        if j == 0:
            return (v[1] - v[0]) / (f[1] - f[0])
        if j == len(f) - 1:
            return (v[-1] - v[-2]) / (f[-1] - f[-2])
        return (v[j + 1] - v[j - 1]) / (f[j + 1] - f[j - 1])
    h = f[i + 1] - f[i]
    t = (x - f[i]) / h
    h00, h10, h01, h11 = 2 * t ** 3 - 3 * t ** 2 + 1, t ** 3 - 2 * t ** 2 + t, -2 * t ** 3 + 3 * t ** 2, t ** 3 - t ** 2
    return (h00 * v[i] + h10 * h * slope(i) + h01 * v[i + 1] + h11 * h * slope(i + 1)) / x


def predict(kind, f, k1, k2, x):
    """(k1, k2) at focal length x from the samples (f, k1, k2) by a law of ``kind``."""
    if kind == "kf_hermite":
        return hermite_kf(f, k1, x), hermite_kf(f, k2, x) if np.any(k2) else 0.0
    if kind == "quadratic_f":
        return float(poly(f, k1, 2, "f")(x)), float(poly(f, k2, 2, "f")(x)) if np.any(k2) else 0.0
    c = np.full(len(f), (W - 1) / 2)
    law = fit_zoom_law(f, k1, c, c, kind=kind, k2=k2, frame_size=(W, H))
    m = law.at(x)
    return m.k1, m.k2


def true_radii(model, params, rd):
    """The undistorted radius (px) of each distorted radius ``rd`` under a lensfun profile at W x H."""
    unit = lensfun_unit(W, H)
    return invert_radial(lambda r: lensfun_forward(model, params, r), rd / unit) * unit


def error_up_to_scale(corrected, truth):
    """Largest |s corrected - truth| (px) at the least-squares uniform scale s."""
    s = float(np.dot(corrected, truth) / max(np.dot(corrected, corrected), 1e-300))
    return float(np.max(np.abs(s * corrected - truth)))


def lensfun_prediction(dist, f, keep, x, rd):
    """lensfun's own interpolation of its profiles' coefficients to focal length x, as radii; None where
    the lens mixes profile kinds."""
    kinds = {m for m, _ in dist.values()}
    if len(kinds) != 1:
        return None
    kind = kinds.pop()
    profiles = [p for _, p in dist.values()]
    names = sorted({k for p in profiles for k in p})
    params = {n: float(hermite_kf(f[keep], np.array([p.get(n, 0.0) for p in profiles])[keep], x)) for n in names}
    return true_radii(kind, params, rd)


def plot(summary, path, title):
    """Median and 90th percentile per law kind."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = list(summary)
    x = np.arange(len(kinds))
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.bar(x - 0.2, [summary[k]["median_px"] for k in kinds], 0.4, label="median")
    ax.bar(x + 0.2, [summary[k]["p90_px"] for k in kinds], 0.4, label="90th percentile")
    ax.set_xticks(x)
    ax.set_xticklabels(kinds, fontsize=8)
    ax.set_ylabel("leave-one-out error (px)")
    finish_figure(fig, ax, title, path)


def main(argv=None):
    ap = lensfun_parser(__doc__, "lensfun.json")
    ap.add_argument("--max-lenses", type=int, default=0, help="stop after this many lenses (0: all)")
    ap.add_argument("--model", choices=["best", "k1"], default="best",
                    help="the conversion: k2 where it fits better (default), or k1 alone")
    args = ap.parse_args(argv)
    output = args.output if args.model == "best" or args.output.name != "lensfun.json" \
        else args.output.with_name("lensfun_k1.json")
    try:
        lenses = lensfun_lenses(args.db)
    except InputError as exc:
        print(f"skipped: {exc}")
        return 0
    t0 = time.perf_counter()
    rd = frame_radii(W, H)
    errors = {k: [] for k in KINDS}
    used = with_k2 = samples = 0
    for lens in lenses:
        dist = lens["distortion"]
        if len(dist) < 5 or lens["type"] != "rectilinear":
            continue
        f = np.array(list(dist))
        try:
            models = [m for _, m, _, _ in lens_models(dist, W, H, args.model)]
            truths = [true_radii(m, p, rd) for m, p in dist.values()]
        except InputError:
            continue
        k1 = np.array([m.k1 for m in models])
        k2 = np.array([m.k2 for m in models])
        used += 1
        samples += len(models)
        with_k2 += int(np.sum(k2 != 0))
        for i in range(1, len(f) - 1):
            keep = np.arange(len(f)) != i
            for kind in KINDS:
                try:
                    if kind == "floor":
                        corrected = rd / models[i].denominator(rd * rd)
                    elif kind == "lensfun":
                        pred = lensfun_prediction(dist, f, keep, f[i], rd)
                        if pred is None:
                            continue
                        errors[kind].append(error_up_to_scale(pred, truths[i]))
                        continue
                    else:
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore")
                            a, b = predict(kind, f[keep], k1[keep], k2[keep], f[i])
                        den = 1 + a * rd ** 2 + b * rd ** 4
                        if not np.all(den > 0):
                            errors[kind].append(float("inf"))
                            continue
                        corrected = rd / den
                    errors[kind].append(error_up_to_scale(corrected, truths[i]))
                except (InputError, np.linalg.LinAlgError, ValueError):
                    errors[kind].append(float("inf"))
        if args.max_lenses and used >= args.max_lenses:
            break
    summary = {k: {"median_px": float(np.median(v)), "p90_px": float(np.percentile(v, 90)), "cases": len(v)}
               for k, v in errors.items() if v}
    data = {"lenses": used, "samples": samples, "samples_with_k2": with_k2, "frame": [W, H],
            "conversion": args.model, "summary": summary, "seconds": time.perf_counter() - t0,
            "command": "python -m zoomcorr.perf.lensfun_bench" + (f" --db {args.db}" if args.db else "")
            + (f" --max-lenses {args.max_lenses}" if args.max_lenses else "")
            + (" --model k1" if args.model == "k1" else "")}
    write_json(output, data)
    plot(summary, Path(output).with_suffix(".png"),
         f"zoom laws on {used} lensfun lenses at {W}x{H}, conversion: {args.model}")
    print(json.dumps(data, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
