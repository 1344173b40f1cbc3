"""Estimation on real photos: the IPOL 2014 article's images against that method's k1.

The 18 photos of buildings, a door and a printed pattern published with
"Automatic Lens Distortion Correction Using One-Parameter Division Models"
(Alemán-Flores, Alvarez, Gomez, Santana-Cedrés, IPOL 2014) are estimated with
the defaults (``zoomcorr estimate IMAGE``: the centre fitted where the data
determine it, else fixed) and the reference k1 is that method's (its centre
fixed at the image centre): another method's answer, not ground truth.
Where the estimate keeps k2, its k1 is not the one-parameter k1: the figure
compared is the one-parameter k1 closest to its correction over the frame
(:func:`~zoomcorr.calib.estimate.equivalent_k1`, up to a uniform scale).
Reported per photo: k1 against the reference, the relative difference,
confident or not and why, the centre fitted or fixed. An answer agrees with
the reference where its k1 is within 10 %. Summary: the share of confident
answers and, of those, the share that agree.

Run: ``python -m zoomcorr.perf.ipol_bench [--shared ../shared] [--markdown]``;
writes ``perf/results/ipol.json`` and ``ipol.png``; ``--markdown`` prints the
table for README. Skips where the photos are absent.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ..calib.estimate import equivalent_k1, estimate
from .common import add_output, save_figure, write_json

#: The IPOL 2014 method's k1 (px^-2) per photo (shared/data/ipol-lens-distortion/README.md).
IPOL = {
    "building_1_1": -1.851e-06, "building_1_2": -6.578e-07, "building_2_1": -1.727e-06,
    "building_2_2": -6.138e-07, "building_2_3": -9.206e-07, "building_2_4": -1.294e-06,
    "building_2_5": -1.522e-06, "building_2_6": -1.741e-06, "building_3_1": -1.155e-06,
    "building_3_2": -8.014e-07, "building_3_3": -5.541e-07, "building_3_4": -1.249e-06,
    "building_3_5": -1.746e-06, "door": 2.065e-07, "pattern_1": -1.618e-06, "pattern_2": -1.195e-06,
    "pattern_3": -8.398e-07, "pattern_4": -8.396e-07,
}
WITHIN = 0.10


def run(folder, names=None, centre="auto"):
    rows = []
    for name, k_ref in IPOL.items():
        p = Path(folder) / f"{name}.png"
        if (names and name not in names) or not p.is_file():
            continue
        est = estimate(p, centre=centre)
        k1 = equivalent_k1(est.model, est.width, est.height)
        rel = (k1 - k_ref) / abs(k_ref)
        rows.append({"image": name, "k1_ipol": k_ref, "k1": k1, "k1_model": est.k1, "k2": est.k2,
                     "model": est.model_kind,
                     "relative": rel, "within": bool(abs(rel) <= WITHIN), "confident": bool(est.confident),
                     "reasons": est.reasons, "centre": est.centre_mode, "xc": est.xc, "yc": est.yc,
                     "centre_std_px": max(est.xc_std, est.yc_std), "lines": est.lines,
                     "border_std_px": est.border_std, "residual_px": est.residual_rms, "seconds": est.seconds})
        print(f"{name:13s} ipol {k_ref: .3e} ours {k1: .3e} {est.model_kind:4s} ({rel:+.1%}) centre {est.centre_mode:6s} "
              f"{'confident' if est.confident else 'NOT: ' + '; '.join(est.reasons)}", flush=True)
    return rows


def summarise(rows):
    conf = [r for r in rows if r["confident"]]
    return {"photos": len(rows), "confident": len(conf),
            "confident_fraction": len(conf) / len(rows) if rows else None,
            "confident_agreeing": sum(r["within"] for r in conf),
            "confident_agreeing_fraction": sum(r["within"] for r in conf) / len(conf) if conf else None,
            "agreeing_all": sum(r["within"] for r in rows),
            "centre_fitted": sum(r["centre"] == "fitted" for r in rows)}


def markdown(rows):
    out = ["| photo | k1 IPOL 2014 | k1 zoomcorr (one-parameter equivalent) | difference | model | centre | confident |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['image']} | {r['k1_ipol']:.3e} | {r['k1']:.3e} | {r['relative']:+.1%} | "
                   f"{r['model']} | {r['centre']} | "
                   + ("yes" if r["confident"] else "no: " + "; ".join(r["reasons"])) + " |")
    return "\n".join(out)


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    for conf, style in ((True, dict(marker="o")), (False, dict(marker="o", facecolors="none", edgecolors="C0"))):
        sel = [r for r in rows if r["confident"] == conf]
        ax.scatter([r["k1_ipol"] for r in sel], [r["k1"] for r in sel], label="confident" if conf else "not confident",
                   **style)
    lo = min(min(r["k1_ipol"] for r in rows), min(r["k1"] for r in rows))
    hi = max(max(r["k1_ipol"] for r in rows), max(r["k1"] for r in rows))
    xs = np.linspace(lo, hi, 2)
    ax.plot(xs, xs, "k--", lw=0.8)
    ax.fill_between(xs, xs - WITHIN * np.abs(xs), xs + WITHIN * np.abs(xs), color="k", alpha=0.08, label="within 10 %")
    ax.set_xlabel("k1, IPOL 2014 method (px$^{-2}$)")
    ax.set_ylabel("k1, zoomcorr (px$^{-2}$)")
    ax.set_title("real photos: k1 against the IPOL method's")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(Path.cwd().resolve().parent / "shared"),
                    help="folder holding data/ipol-lens-distortion (default: ../shared)")
    ap.add_argument("--only", nargs="*", help="these photos only (names without .png)")
    ap.add_argument("--centre", choices=["auto", "fit", "fixed"], default="auto")
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    add_output(ap, "ipol.json")
    args = ap.parse_args(argv)
    folder = Path(args.shared) / "data" / "ipol-lens-distortion"
    if not folder.is_dir():
        print(f"skipped: no photos in {folder}")
        return 0
    rows = run(folder, args.only, args.centre)
    data = {"summary": summarise(rows), "rows": rows, "centre": args.centre,
            "command": "python -m zoomcorr.perf.ipol_bench" + ("" if args.centre == "auto" else f" --centre {args.centre}")}
    out = write_json(args.output, data)
    plot(rows, Path(args.output).with_suffix(".png"))
    print(json.dumps(data["summary"], indent=1))
    if args.markdown:
        print(markdown(rows))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
