"""Zoom laws on real lenses: held-out focal lengths over lensfun's database.

Every rectilinear zoom lens with at least 5 calibrated focal lengths is
converted to the division model at 720x576 (``zoomcorr.calib.importers``,
the importer's defaults: up to a uniform scale, k2 for the whole lens where
it fits better; ``--model k1``: the one-parameter model). Two protocols:
"all but one" leaves each interior focal length out in turn and fits the law
to the others; "N given" (lenses with at least 6) gives the law only N of
them, both ends and those nearest a geometric spacing (for three: the
widest, the longest and the nearest their geometric mean), and predicts the
rest. k1 and k2 are fitted with the same kind; ``auto`` is ``fit_zoom_law``'s
default (from two samples at least 3x apart the zoom-law prior's posterior
mean, the prior learned without the lens: 10 folds by maker and model; the spline up to 5
samples, from 6 the spline halfway to ``loo_choice``), ``loo_choice`` the
form of smallest leave-one-out error (the default before the spline; a line
in 1/f from two). The error is measured against the lens itself:
the largest difference over the frame between the radius the law's model
corrects to and the true undistorted radius of the left-out profile (px), up
to a uniform scale (which changes no line's straightness).
``lensfun`` is lensfun's own way, scored the same: its profile's
coefficients interpolated from the other focal lengths (a cubic Hermite
spline through coefficient * f), where all of a lens's profiles are of one
kind; ``floor`` is the conversion's own error at the left-out focal length
(what a law cannot beat). Reported: median and 90th percentile over all
left-out cases; "2 given" also split by the lens's range (its longest focal
length over its shortest), and "all but one" by the lens's count of focal
lengths and by how far apart the held-out one's two neighbours are (in 1/f,
a fraction of the lens's range): where the neighbours are close, a smooth
lens leaves an interpolant little to miss, and what remains is the profiles'
own scatter from one focal length to the next. Skips cleanly where no
database is found (Debian's liblensfun-data-v1, or ``--db PATH``).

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
from ..calib.metrics import radius_difference
from ..calib.zoomfit import fit_zoom_law, joint_loo_forms, loo_form, poly
from ..calib.zoomprior import CASES, cases_of, folds, learn_prior, lens_group, position
from ..host.errors import InputError
from .common import finish_figure, lensfun_parser, write_json

W, H = 720, 576
KINDS = ("table", "quadratic_f", "rational", "inverse", "loo_choice", "spline", "auto", "kf_hermite", "lensfun", "floor")
PLOTTED = ("loo_choice", "spline", "auto", "lensfun", "floor")
#: The "all but one" splits: by the lens's count of focal lengths, and by the span between the held-out
#: focal length's neighbours in 1/f as a fraction of the lens's range (upper bounds of the bins).
COUNT_BINS = ((5, 7, "5-7 focal lengths"), (8, 10 ** 6, "8 or more"))
SPAN_BINS = (0.15, 0.3, 0.5, 1.0)
#: A fold's prior is learned from at least this many lenses; with fewer (a small --db), two samples
#: take a line in 1/f there.
MIN_PRIOR_LENSES = 10
SPAN_NAMES = tuple(f"neighbours {lo:g}-{hi:g} of the range apart" for lo, hi in zip((0,) + SPAN_BINS, SPAN_BINS))
#: The "2 given" split: by the lens's range (longest / shortest focal length; lower bounds of the bins),
#: where the two-sample law takes the prior's shape from calib.zoomprior.PRIOR_LAW_MIN_SPAN on.
RANGE_BINS = (3.0, 5.0, 8.0)
RANGE_NAMES = tuple(f"range {lo:g}-{hi:g}x" for lo, hi in zip((1,) + RANGE_BINS, RANGE_BINS)) \
    + (f"range {RANGE_BINS[-1]:g}x and more",)


def neighbour_span(f, i):
    """The span between focal length ``f[i]``'s neighbours (``f`` sorted) in 1/f, as a fraction of the
    lens's range."""
    u = position(f, f[0], f[-1])
    return float(u[i + 1] - u[i - 1])


def split_of(case, f, i):
    """The splits of held-out focal length ``f[i]`` (``f`` sorted) in ``case``: for "all but one" (count,
    span), for "2" (range,)."""
    if case == "2":
        return (RANGE_NAMES[int(np.searchsorted(RANGE_BINS, f[-1] / f[0], side="right"))],)
    count = next(name for lo, hi, name in COUNT_BINS if lo <= len(f) <= hi)
    return count, SPAN_NAMES[int(np.searchsorted(SPAN_BINS, neighbour_span(f, i)))]


def stats(values):
    v = [e for e in values if e is not None]
    return {"median_px": float(np.median(v)), "p90_px": float(np.percentile(v, 90)), "cases": len(v)} if v else None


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


def predict(kind, f, k1, k2, x, prior=None):
    """(k1, k2) at focal length x from the samples (f, k1, k2) by a law of ``kind`` (``auto``'s two-sample
    law from ``prior``)."""
    if kind == "kf_hermite":
        return hermite_kf(f, k1, x), hermite_kf(f, k2, x) if np.any(k2) else 0.0
    if kind == "loo_choice" and len(f) >= 3:   # auto before the spline: the form of leave-one-out
        if np.any(k2):
            (c1, _), (c2, _) = joint_loo_forms(f, k1, k2, True, np.hypot(W, H) / 2)
            return float(c1(x)), float(c2(x))
        return float(loo_form("k1", f, k1, True)[0](x)), 0.0
    if kind == "loo_choice" or (kind == "auto" and prior is None and len(f) < 3):   # two samples: a line in 1/f
        kind = "inverse"
    if kind == "quadratic_f":
        return float(poly(f, k1, 2, "f")(x)), float(poly(f, k2, 2, "f")(x)) if np.any(k2) else 0.0
    c = np.full(len(f), (W - 1) / 2)
    law = fit_zoom_law(f, k1, c, c, kind=kind, k2=k2, frame_size=(W, H), prior=prior)
    m = law.at(x)
    return m.k1, m.k2


def true_radii(model, params, rd):
    """The undistorted radius (px) of each distorted radius ``rd`` under a lensfun profile at W x H."""
    unit = lensfun_unit(W, H)
    return invert_radial(lambda r: lensfun_forward(model, params, r), rd / unit) * unit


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
    """Median (solid) and 90th percentile (dashed) against the number of samples given, per law kind."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    x = np.arange(len(CASES))
    for j, kind in enumerate(PLOTTED):
        for stat, ls in (("median_px", "-"), ("p90_px", "--")):
            y = [summary[c][kind][stat] if kind in summary[c] else np.nan for c in CASES]
            ax.plot(x, y, ls, marker="o", color=f"C{j}", label=kind if stat == "median_px" else None)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{c} given" if c[0].isdigit() else c for c in CASES])
    ax.set_yscale("log")
    ax.set_ylabel("error at a held-out focal length (px)")
    finish_figure(fig, ax, title + " (solid: median, dashed: 90th percentile)", path)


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
    errors = {c: {k: [] for k in KINDS} for c in CASES}
    splits = {"all but one": [], "2": []}   # per case, in the order of its errors: the splits each falls in
    converted = []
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
        converted.append((lens_group(lens), f, np.array([m.k1 for m in models]), np.array([m.k2 for m in models]),
                          (dist, models, truths)))
        if args.max_lenses and len(converted) >= args.max_lenses:
            break
    # the zoom-law prior (auto's two-sample law) by lens-level folds: a lens never in the prior it meets
    parts = folds(converted)
    shaping = [sum(c[0] not in part for c in converted) for part in parts]   # every lens here has >= 5
    priors = [learn_prior(converted, part) if n >= MIN_PRIOR_LENSES else None for part, n in zip(parts, shaping)]
    prior_of = {g: priors[i] for i, part in enumerate(parts) for g in part}
    used, samples = len(converted), sum(len(c[1]) for c in converted)
    with_k2 = sum(int(np.sum(c[3] != 0)) for c in converted)
    lens_count = dict.fromkeys(CASES, 0)
    for group, f, k1, k2, (dist, models, truths) in converted:
        cases = list(cases_of(f))
        for case in {c for c, _, _ in cases}:
            lens_count[case] += 1
        for case, keep, left_out in cases:
            if case in splits:
                splits[case].extend(split_of(case, f, i) for i in left_out)
            for kind in KINDS:
                for i in left_out:
                    errors[case][kind].append(case_error(kind, dist, f, k1, k2, keep, i, models, truths, rd,
                                                         prior_of[group]))
    summary = {c: {k: s for k, s in ((k, stats(v)) for k, v in errors[c].items()) if s} for c in CASES}
    by_split = {case: {name: {k: s for k, s in ((k, stats([e for e, sp in zip(v, splits[case]) if name in sp]))
                                                for k, v in errors[case].items()) if s}
                       for name in names}
                for case, names in (("all but one", [name for *_, name in COUNT_BINS] + list(SPAN_NAMES)),
                                    ("2", RANGE_NAMES))}
    data = {"lenses": used, "lenses_per_case": lens_count, "samples": samples, "samples_with_k2": with_k2,
            "frame": [W, H], "conversion": args.model, "summary": summary,
            "all_but_one_split": by_split["all but one"], "two_given_split": by_split["2"], "seconds": time.perf_counter() - t0,
            "command": "python -m zoomcorr.perf.lensfun_bench" + (f" --db {args.db}" if args.db else "")
            + (f" --max-lenses {args.max_lenses}" if args.max_lenses else "")
            + (" --model k1" if args.model == "k1" else "")}
    write_json(output, data)
    plot(summary, Path(output).with_suffix(".png"),
         f"zoom laws on {used} lensfun lenses at {W}x{H}, conversion: {args.model}")
    print(json.dumps(data, indent=1))
    return 0


def case_error(kind, dist, f, k1, k2, keep, i, models, truths, rd, prior=None):
    """The error (px) of ``kind``'s prediction at focal length ``f[i]`` from the samples ``keep`` (``prior``:
    the zoom-law prior that never saw the lens); None where the kind does not apply (lensfun's spline of a
    lens that mixes profile kinds)."""
    try:
        if kind == "floor":
            return radius_difference(rd / models[i].denominator(rd * rd), truths[i])
        if kind == "lensfun":
            pred = lensfun_prediction(dist, f, keep, f[i], rd)
            return None if pred is None else radius_difference(pred, truths[i])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a, b = predict(kind, f[keep], k1[keep], k2[keep], f[i], prior)
        den = 1 + a * rd ** 2 + b * rd ** 4
        return radius_difference(rd / den, truths[i]) if np.all(den > 0) else float("inf")
    except (InputError, np.linalg.LinAlgError, ValueError):
        return float("inf")


if __name__ == "__main__":
    sys.exit(main())
