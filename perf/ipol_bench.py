"""Estimation on real photos: the IPOL 2014 article's images against that method's k1.

The 18 photos of buildings, a door and a printed pattern published with
"Automatic Lens Distortion Correction Using One-Parameter Division Models"
(Alemán-Flores, Alvarez, Gomez, Santana-Cedrés, IPOL 2014) are estimated with
the defaults (``zoomcorr estimate IMAGE``: the centre fitted where the data
determine it, else fixed) and the reference k1 is that method's (its centre
fixed at the image centre): another method's answer, not ground truth.
Where the estimate keeps k2, its k1 is not the one-parameter k1: the figure
compared is the one-parameter k1 closest to its correction over the frame
(:func:`~zoomcorr.calib.metrics.equivalent_k1`, up to a uniform scale).
Reported per photo: k1 against the reference, the relative difference,
confident or not and why, the centre fitted or fixed. An answer agrees with
the reference where its k1 is within 10 %. Since a two-parameter answer with
a fitted centre is not the reference's model, the same lines are also fitted
with the reference's own (k1 alone, the centre held at the image centre):
that k1 is compared like for like, and the residuals show which model
straightens the lines better. Summary: the share of confident
answers and, of those, the share that agree.

Second, real scenes with a known distortion: each photo answered confidently is
straightened by its estimate (the scene as a pinhole would see it, up to the
estimate's own error), then distorted again through known division models
(barrel and pincushion, with k2, the centre moved off the image centre) and
estimated. An answer is right where its one-parameter equivalent k1 is within
10 % of the known model's or its checkpoint RMSE (eq. 13, every 16 px) is at
most 0.5 px; also reported, the straightness of test lines across the frame
after correction (px, as in ``estimation_bench``): the share confident and the
share of confident answers that are right.

Run: ``python -m zoomcorr.perf.ipol_bench [--shared ../shared] [--markdown] [--no-resynth]``;
writes ``perf/results/ipol.json`` and ``ipol.png``; ``--markdown`` prints the
table for README. Skips where the photos are absent.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ..calib.edges import Edges
from ..calib.estimate import estimate
from ..calib.metrics import checkpoint_rmse, equivalent_k1
from ..calib.observe import observe
from ..calib.refine import refine
from ..calib.synth import distort_image
from ..host.geometry import point_map, remap_maps
from ..host.imageio import read_image
from ..host.model import DivisionModel
from .common import add_output, finish_figure, write_json
from .estimation_bench import straightness, test_lines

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
        same = like_for_like(p, est)
        rows.append({"image": name, "k1_ipol": k_ref, "k1": k1, "k1_model": est.k1, "k2": est.k2,
                     "model": est.model_kind,
                     "relative": rel, "within": bool(abs(rel) <= WITHIN),
                     "k1_one_parameter_fixed": same.model.k1, "relative_one_parameter": (same.model.k1 - k_ref) / abs(k_ref),
                     "within_one_parameter": bool(abs(same.model.k1 - k_ref) <= WITHIN * abs(k_ref)),
                     "residual_one_parameter_px": same.residual_rms, "confident": bool(est.confident),
                     "reasons": est.reasons, "centre": est.centre_mode, "xc": est.xc, "yc": est.yc,
                     "centre_std_px": max(est.xc_std, est.yc_std), "lines": est.lines,
                     "border_std_px": est.border_std, "residual_px": est.residual_rms, "seconds": est.seconds})
        print(f"{name:13s} ipol {k_ref: .3e} ours {k1: .3e} {est.model_kind:4s} ({rel:+.1%}; one-parameter at the "
              f"image centre {(same.model.k1 - k_ref) / abs(k_ref):+.1%}) centre {est.centre_mode:6s} "
              f"{'confident' if est.confident else 'NOT: ' + '; '.join(est.reasons)}", flush=True)
    return rows


#: Known models for the resynthesised scenes: (k1 R^2, k2 R^4, centre offset as fractions of w, h),
#: R the half diagonal.
KNOWN = ((-0.25, 0.0, (0.02, -0.015)), (-0.18, -0.05, (-0.015, 0.01)), (0.12, 0.0, (0.01, 0.02)))
RIGHT_PX = 0.5


def resynthesised(folder, rows):
    out = []
    for r in rows:
        if not r["confident"]:
            continue
        photo = read_image(Path(folder) / f"{r['image']}.png")
        h, w = photo.shape[:2]
        est = DivisionModel(r["k1_model"], r["xc"], r["yc"], r["k2"])
        # the straight scene: scene(u) = photo(distort(u)) over the frame's coordinates
        import cv2
        mapx, mapy = remap_maps(point_map(est, w, h, to="distorted"), invalid=None)
        scene = cv2.remap(photo, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        R = np.hypot(w, h) / 2
        for a, b, (ox, oy) in KNOWN:
            true = DivisionModel(a / R ** 2, (w - 1) / 2 + ox * w, (h - 1) / 2 + oy * h, b / R ** 4)
            got = estimate(distort_image(scene, true))
            e = checkpoint_rmse(true, got.model, w, h)
            pts, grp = test_lines(true, w, h)
            st = straightness(got.model, pts, grp)[0]
            k_rel = (equivalent_k1(got.model, w, h) - equivalent_k1(true, w, h)) / abs(equivalent_k1(true, w, h))
            out.append({"image": r["image"], "k1R2": a, "k2R4": b, "rmse_px": e, "straightness_px": st,
                        "k1_relative": k_rel, "right": bool(abs(k_rel) <= WITHIN or e <= RIGHT_PX),
                        "confident": bool(got.confident), "reasons": got.reasons, "centre": got.centre_mode})
            print(f"  {r['image']:13s} k1R^2 {a:+.2f} k2R^4 {b:+.2f}: rmse {e:.3f} px straightness {st:.3f} px "
                  f"k1 {k_rel:+.1%} "
                  f"{'confident' if got.confident else 'NOT: ' + '; '.join(got.reasons)}", flush=True)
    return out


def like_for_like(path, est):
    """The reference's own model (k1 alone, the centre held at the image centre) on the lines the
    estimate ``est`` ends on (the image's edge points grouped under its model)."""
    o = observe(path)
    o.regroup(est.model)
    h, w = o.shape
    return refine(Edges.of_points(o.points, o.shape), DivisionModel(o.start.k1, (w - 1) / 2, (h - 1) / 2),
                  fit_centre=False, groups=o.groups)


def summarise(rows):
    conf = [r for r in rows if r["confident"]]
    return {"photos": len(rows), "confident": len(conf),
            "confident_fraction": len(conf) / len(rows) if rows else None,
            "confident_agreeing": sum(r["within"] for r in conf),
            "confident_agreeing_fraction": sum(r["within"] for r in conf) / len(conf) if conf else None,
            "agreeing_all": sum(r["within"] for r in rows),
            "one_parameter_agreeing_confident": sum(r["within_one_parameter"] for r in conf),
            "one_parameter_agreeing_all": sum(r["within_one_parameter"] for r in rows),
            "centre_fitted": sum(r["centre"] == "fitted" for r in rows)}


def markdown(rows):
    head = ("| photo | k1 IPOL 2014 | zoomcorr: k1 (one-parameter equivalent) | difference | model | centre | "
            "residual px | k1 alone, centre held (the reference's model) | difference | residual px | confident |")
    out = [head, "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['image']} | {r['k1_ipol']:.3e} | {r['k1']:.3e} | {r['relative']:+.1%} | "
                   f"{r['model']} | {r['centre']} | {r['residual_px']:.2f} | {r['k1_one_parameter_fixed']:.3e} | "
                   f"{r['relative_one_parameter']:+.1%} | {r['residual_one_parameter_px']:.2f} | "
                   + ("yes" if r["confident"] else "no: " + "; ".join(r["reasons"])) + " |")
    return "\n".join(out)


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    for conf, style in ((True, {"marker": "o"}), (False, {"marker": "o", "facecolors": "none", "edgecolors": "C0"})):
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
    finish_figure(fig, ax, "real photos: k1 against the IPOL method's", path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(Path.cwd().resolve().parent / "shared"),
                    help="folder holding data/ipol-lens-distortion (default: ../shared)")
    ap.add_argument("--only", nargs="*", help="these photos only (names without .png)")
    ap.add_argument("--centre", choices=["auto", "fit", "fixed"], default="auto")
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    ap.add_argument("--no-resynth", action="store_true", help="the photos only, not the resynthesised scenes")
    add_output(ap, "ipol.json")
    args = ap.parse_args(argv)
    folder = Path(args.shared) / "data" / "ipol-lens-distortion"
    if not folder.is_dir():
        print(f"skipped: no photos in {folder}")
        return 0
    rows = run(folder, args.only, args.centre)
    resynth = [] if args.no_resynth else resynthesised(folder, rows)
    conf = [r for r in resynth if r["confident"]]
    summary = summarise(rows)
    if resynth:
        summary["resynthesised"] = {"cases": len(resynth), "confident": len(conf),
                                    "confident_right": sum(r["right"] for r in conf),
                                    "right_all": sum(r["right"] for r in resynth),
                                    "median_straightness_confident_px":
                                        float(np.median([r["straightness_px"] for r in conf])) if conf else None,
                                    "worst_straightness_confident_px":
                                        float(np.max([r["straightness_px"] for r in conf])) if conf else None}
    data = {"summary": summary, "rows": rows, "resynthesised": resynth, "centre": args.centre,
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
