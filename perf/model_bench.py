"""How well the division model represents real lenses: one coefficient against two.

Every distortion profile of lensfun's database (Debian's liblensfun-data-v1:
ptlens, poly3 and poly5 profiles, rectilinear lenses) is fitted, as
``zoomcorr import-lensfun`` does, over frames of 720x576, 1920x1080 and
3840x2160 (the profile's 4:3 sensor corner at the frame's corner, up to a
uniform scale): the best one-parameter model and the best two-parameter one
(the better of the k1k2 fit and k1 alone, since k2 = 0 is one of its
models). The figure per profile is the largest error in corrected radius
over the frame (px); reported are the median and the 90th percentile.

Run: ``python -m zoomcorr.perf.model_bench [--db PATH] [--max-profiles N]``;
writes ``perf/results/model.json``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..calib.importers import lensfun_lenses, lensfun_model_for
from ..host.errors import InputError
from .common import finish_figure, lensfun_parser, write_json

SIZES = ((720, 576), (1920, 1080), (3840, 2160))


def plot(table, path):
    """Median and 90th percentile of one and two coefficients per frame size."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = list(table)
    x = np.arange(len(sizes))
    fig, ax = plt.subplots(figsize=(7, 4))
    for j, (key, label) in enumerate((("k1", "one coefficient"), ("k1k2", "two coefficients"))):
        ax.bar(x + (j - 0.5) * 0.4, [table[s][key]["median_px"] for s in sizes], 0.4, label=f"{label}: median")
        ax.scatter(x + (j - 0.5) * 0.4, [table[s][key]["p90_px"] for s in sizes], marker="_", s=300, color="k")
    ax.set_xticks(x)
    ax.set_xticklabels(sizes)
    ax.set_ylabel("largest error in corrected radius (px); bar: median, dash: 90th pct")
    finish_figure(fig, ax, "division model against lensfun's profiles", path)


def main(argv=None):
    ap = lensfun_parser(__doc__, "model.json")
    ap.add_argument("--max-profiles", type=int, default=0, help="stop after this many profiles (0: all)")
    args = ap.parse_args(argv)
    try:
        lenses = lensfun_lenses(args.db)
    except InputError as exc:
        print(f"skipped: {exc}")
        return 0
    profiles = [(m, p) for lens in lenses if lens["type"] == "rectilinear" for m, p in lens["distortion"].values()]
    if args.max_profiles:
        profiles = profiles[:args.max_profiles]
    t0 = time.perf_counter()
    table = {}
    for w, h in SIZES:
        one, two, skipped = [], [], 0
        for model, params in profiles:
            try:
                e1 = lensfun_model_for(model, params, w, h, "k1")[1]
            except InputError:
                skipped += 1
                continue
            try:
                e2 = min(e1, lensfun_model_for(model, params, w, h, "k1k2")[1])
            except InputError:
                e2 = e1
            one.append(e1)
            two.append(e2)
        table[f"{w}x{h}"] = {"profiles": len(one), "skipped": skipped,
                             "k1": {"median_px": float(np.median(one)), "p90_px": float(np.percentile(one, 90))},
                             "k1k2": {"median_px": float(np.median(two)), "p90_px": float(np.percentile(two, 90))}}
        print(f"{w}x{h}: one parameter median {table[f'{w}x{h}']['k1']['median_px']:.3f} / p90 "
              f"{table[f'{w}x{h}']['k1']['p90_px']:.3f} px; two: {table[f'{w}x{h}']['k1k2']['median_px']:.3f} / "
              f"{table[f'{w}x{h}']['k1k2']['p90_px']:.3f} px ({len(one)} profiles)", flush=True)
    data = {"table": table, "seconds": time.perf_counter() - t0,
            "command": "python -m zoomcorr.perf.model_bench" + (f" --db {args.db}" if args.db else "")
            + (f" --max-profiles {args.max_profiles}" if args.max_profiles else "")}
    write_json(args.output, data)
    plot(table, Path(args.output).with_suffix(".png"))
    print(json.dumps(data, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
