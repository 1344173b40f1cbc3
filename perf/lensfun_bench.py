"""Zoom laws on real lenses: leave-one-out prediction over lensfun's database.

Every zoom lens with at least 5 calibrated focal lengths is converted to the
division model at 720x576 (zoomcorr.calib.importers); each interior focal
length is left out in turn, the law is fitted to the others and evaluated
there, and the error is the largest difference in corrected radius over the
frame (px). Reported per law kind: median and 90th percentile over all
left-out cases, for two conversions of lensfun's models: up to a uniform
scale (the importer's; lensfun's models may magnify the centre, the division
model keeps its scale) and with the radii matched as they are. Skips cleanly where no database is found (Debian's
liblensfun-data-v1, or ``--db PATH``).

Run: ``python -m zoomcorr.perf.lensfun_bench [--db PATH] [--max-lenses N]``;
writes ``perf/results/lensfun.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

import numpy as np

from ..calib.importers import division_k1_for, frame_radii, lensfun_lenses
from ..calib.zoomfit import fit_zoom_law
from ..host.errors import InputError
from .common import RESULTS, write_json

W, H = 720, 576
KINDS = ("table", "quadratic_f", "rational", "inverse", "auto", "kf_hermite")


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


def predict(kind, f, k, x):
    if kind == "kf_hermite":
        return hermite_kf(f, k, x)
    c = np.full(len(f), (W - 1) / 2)
    law_kind = {"quadratic_f": {"k1": "auto"}, "table": "table", "rational": "rational",
                "inverse": "inverse", "auto": "auto"}[kind]
    if kind == "quadratic_f":
        from ..calib.zoomfit import _poly
        return float(_poly(f, k, 2, "f")(x))
    law = fit_zoom_law(f, k, c, c, kind=law_kind)
    return law.k1(x)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", help="lensfun XML file or folder (default: the system's)")
    ap.add_argument("--max-lenses", type=int, default=0, help="stop after this many lenses (0: all)")
    ap.add_argument("-o", "--output", default=str(RESULTS / "lensfun.json"))
    args = ap.parse_args(argv)
    try:
        lenses = lensfun_lenses(args.db)
    except InputError as exc:
        print(f"skipped: {exc}")
        return 0
    rd = frame_radii(W, H)
    summaries = {}
    for conversion, scale_free in (("scale_free", True), ("radius_as_is", False)):
        errors = {k: [] for k in KINDS}
        used = 0
        for lens in lenses:
            dist = lens["distortion"]
            if len(dist) < 5:
                continue
            f = np.array(list(dist))
            k = np.array([division_k1_for(m, p, W, H, scale_free=scale_free)[0] for m, p in dist.values()])
            used += 1
            for i in range(1, len(f) - 1):
                keep = np.arange(len(f)) != i
                truth = rd / (1 + k[i] * rd ** 2)
                for kind in KINDS:
                    try:
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore")
                            kp = float(predict(kind, f[keep], k[keep], f[i]))
                        errors[kind].append(float(np.max(np.abs(rd / (1 + kp * rd ** 2) - truth))))
                    except (InputError, np.linalg.LinAlgError, ValueError):
                        errors[kind].append(float("inf"))
            if args.max_lenses and used >= args.max_lenses:
                break
        summaries[conversion] = {k: {"median_px": float(np.median(v)), "p90_px": float(np.percentile(v, 90)),
                                     "cases": len(v)} for k, v in errors.items() if v}
    data = {"lenses": used, "frame": [W, H], "summary": summaries,
            "conversions": {"scale_free": "k1 fitted up to a uniform scale (the importer's default)",
                            "radius_as_is": "k1 fitted to lensfun's radii as they are"},
            "command": "python -m zoomcorr.perf.lensfun_bench" + (f" --db {args.db}" if args.db else "")}
    write_json(args.output, data)
    print(json.dumps(data, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
