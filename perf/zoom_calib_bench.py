"""The ground calibration end to end on real zoom lenses: rendered templates -> calibrate -> straightness.

For each of several rectilinear zoom lenses of lensfun's database (Debian's
liblensfun-data-v1; zoom ratio at least 2, 5-12 calibrated focal lengths, all
profiles of one model), a chessboard template is rendered at 1920x1080
through the lens's own profile (poly3, poly5 or ptlens, not the division
model) at each of its calibrated focal lengths, the distortion centre
drifting with the zoom (from -1.5 % to +1.5 % of the width and +1 % to -1 % of
the height, linearly from the wide to the tele end), with sensor noise. Then
``calibrate_templates`` sees only the images and their focal lengths.

Judged over the whole zoom range, between the templates too: at 25 focal
lengths spread over the range (equal steps of log f) the true lens is the
profile lensfun itself would use there (its coefficients interpolated between
the calibrated ones, a cubic Hermite spline through coefficient x f) with the
centre at its drifted place; test lines straight in the scene (rows, columns
and diagonals across the frame, independent of the template) are distorted
by it and corrected by the calibration's model at that focal length. The
figure is their RMS distance to straight lines, px of the distorted image
(``perf.estimation_bench.straightness``). Reported: median and worst over all
lenses and focal lengths, the uncorrected figure, and the calibration's time
per lens, and the time ``fit_zoom_law`` takes on 300 samples drawn from each
calibrated law (a long sweep's worth).

Run: ``python -m zoomcorr.perf.zoom_calib_bench [--lenses N] [--size 1920x1080] [--quick]``;
writes ``perf/results/zoom_calib.json`` and ``zoom_calib.png``. Skips where no
lensfun database is found.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..calib.calibrate import calibrate_templates
from ..calib.importers import lensfun_lenses
from ..calib.synth import chessboard
from ..calib.zoomfit import fit_zoom_law
from ..host.errors import InputError
from ..host.model import DivisionModel
from .common import finish_figure, lensfun_parser, write_json
from .estimation_bench import LensfunLens, render, straightness, test_lines
from .lensfun_bench import hermite_kf

DRIFT = ((-0.015, 0.015), (0.01, -0.01))   # centre offset (fraction of width, height) at the wide, tele ends
EVAL_POINTS = 25


def zoom_lenses(db=None, count=6, min_ratio=2.0):
    """``count`` zoom lenses spread over the database: (name, {focal: (model, params)})."""
    zooms = []
    for lens in lensfun_lenses(db):
        dist = lens["distortion"]
        if lens["type"] != "rectilinear" or not 5 <= len(dist) <= 12 or len({m for m, _ in dist.values()}) != 1:
            continue
        if max(dist) / min(dist) < min_ratio:
            continue
        zooms.append((f"{lens['maker']} {lens['model']}", dict(sorted(dist.items()))))
    zooms.sort(key=lambda z: z[0])
    if not zooms:
        return []
    pick = np.linspace(0, len(zooms) - 1, count + 2)[1:-1].round().astype(int) if len(zooms) > count else \
        np.arange(len(zooms))
    return [zooms[i] for i in sorted(set(pick.tolist()))]


def profile_at(dist, f):
    """The lens's profile at focal length ``f``: lensfun's interpolation of its calibrated ones."""
    fs = np.array(sorted(dist))
    model = dist[fs[0]][0]
    names = dist[fs[0]][1].keys()
    return model, {n: float(hermite_kf(fs, np.array([dist[x][1][n] for x in fs]), f)) for n in names}


def centre_at(f, lo, hi, w, h):
    t = (math.log(f) - math.log(lo)) / (math.log(hi) - math.log(lo)) if hi > lo else 0.0
    return ((w - 1) / 2 + w * (DRIFT[0][0] + t * (DRIFT[0][1] - DRIFT[0][0])),
            (h - 1) / 2 + h * (DRIFT[1][0] + t * (DRIFT[1][1] - DRIFT[1][0])))


def run_lens(name, dist, w, h, index):
    fs = sorted(dist)
    lo, hi = fs[0], fs[-1]
    scene = lambda xu, yu: chessboard(xu, yu, square=h / 12, origin=(w * 0.011, h * 0.017), angle_deg=1.5)
    templates = []
    for i, f in enumerate(fs):
        lens = LensfunLens(*dist[f], w, h, centre_at(f, lo, hi, w, h))
        templates.append((f"{f:g} mm", render(scene, lens, w, h, seed=100 * index + i), f))
    t0 = time.perf_counter()
    # the lens's range is known (its name says it): a template left out at an end is extrapolated
    cal = calibrate_templates(templates, progress=False, focal_range_mm=(lo, hi))
    seconds = time.perf_counter() - t0
    rows = []
    for f in np.geomspace(lo, hi, EVAL_POINTS):
        c = centre_at(f, lo, hi, w, h)
        lens = LensfunLens(*profile_at(dist, f), w, h, c)
        pts, grp = test_lines(lens, w, h)
        rms, worst = straightness(cal.at(f), pts, grp)
        raw = straightness(DivisionModel(0.0, *c), pts, grp)[0]
        rows.append({"focal_mm": float(f), "rms_px": rms, "max_px": worst, "raw_rms_px": raw,
                     "at_template": bool(np.min(np.abs(np.array(fs) - f)) < 1e-6)})
    return {"lens": name, "model": dist[fs[0]][0], "focal_mm": fs, "calibration_s": seconds,
            "fit_300_samples_s": fit_time(cal.law),
            "law": cal.law.choices, "samples": [{k: s[k] for k in ("focal_mm", "confident", "centre", "model", "method",
                                                                   "residual_px")} | {"reasons": s.get("reasons", [])}
                                                for s in cal.samples], "points": rows}


def fit_time(law, n=300, repeats=5):
    """Median time (s) of ``fit_zoom_law`` (kind auto, k2 and centre weights) on ``n`` samples taken
    from a calibrated law over its range, with noise: what a long zoom sweep gives."""
    rng = np.random.default_rng(0)
    lo, hi = law.focal_range_mm
    f = np.geomspace(lo, hi, n)
    k1, k2 = law.k1(f) * (1 + rng.normal(0, 0.01, n)), law.k2(f) * (1 + rng.normal(0, 0.01, n))
    xc, yc = law.xc(f) + rng.normal(0, 0.5, n), law.yc(f) + rng.normal(0, 0.5, n)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fit_zoom_law(f, k1, xc, yc, k2=k2, centre_std_px=np.full(n, 0.5), frame_size=(1920, 1080))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def summarise(lenses):
    rms = np.array([p["rms_px"] for ln in lenses for p in ln["points"]])
    raw = np.array([p["raw_rms_px"] for ln in lenses for p in ln["points"]])
    return {"lenses": len(lenses), "focal_points": len(rms), "median_rms_px": float(np.median(rms)),
            "worst_rms_px": float(np.max(rms)), "median_raw_px": float(np.median(raw)),
            "worst_calibration_s": max(ln["calibration_s"] for ln in lenses),
            "worst_fit_300_samples_s": max(ln["fit_300_samples_s"] for ln in lenses),
            "templates_confident": sum(s["confident"] for ln in lenses for s in ln["samples"]),
            "templates": sum(len(ln["samples"]) for ln in lenses)}


def plot(lenses, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for i, ln in enumerate(lenses):
        f = [p["focal_mm"] for p in ln["points"]]
        ax.plot(f, [p["rms_px"] for p in ln["points"]], "-", color=f"C{i}", label=ln["lens"][:40])
        ax.plot(f, [p["raw_rms_px"] for p in ln["points"]], ":", color=f"C{i}", lw=0.8)
        ax.plot(ln["focal_mm"], [0.005] * len(ln["focal_mm"]), "|", color=f"C{i}", ms=10)
    ax.axhline(0.2, color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("focal length (mm); ticks: templates")
    ax.set_ylabel("straightness RMS (px); dotted: uncorrected")
    finish_figure(fig, ax, "calibrated from rendered templates, judged across the zoom range", path, legend_size=6)


def main(argv=None):
    ap = lensfun_parser(__doc__.splitlines()[0], "zoom_calib.json")
    ap.add_argument("--lenses", type=int, default=6, help="how many zoom lenses (default 6)")
    ap.add_argument("--size", default="1920x1080", help="frame size (default 1920x1080)")
    ap.add_argument("--quick", action="store_true", help="two lenses at 960x540")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in ("960x540" if args.quick else args.size).lower().split("x"))
    count = 2 if args.quick else args.lenses
    try:
        chosen = zoom_lenses(args.db, count)
    except InputError as exc:
        print(f"skipped: {exc}")
        return 0
    if not chosen:
        print("skipped: no zoom lens in the lensfun database")
        return 0
    lenses = []
    for i, (name, dist) in enumerate(chosen):
        ln = run_lens(name, dist, w, h, i)
        lenses.append(ln)
        rms = [p["rms_px"] for p in ln["points"]]
        print(f"{name} ({ln['model']}, {len(dist)} templates {min(dist):g}-{max(dist):g} mm): calibrated in "
              f"{ln['calibration_s']:.1f} s, straightness median {np.median(rms):.3f} px, worst {max(rms):.3f} px "
              f"(uncorrected median {np.median([p['raw_rms_px'] for p in ln['points']]):.2f} px)", flush=True)
    data = {"size": f"{w}x{h}", "summary": summarise(lenses), "lenses": lenses,
            "command": "python -m zoomcorr.perf.zoom_calib_bench" + (" --quick" if args.quick else
                                                                       f" --lenses {count} --size {w}x{h}")}
    out = write_json(args.output, data)
    plot(lenses, Path(args.output).with_suffix(".png"))
    print(json.dumps(data["summary"], indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
