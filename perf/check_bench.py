"""The calibration check on rendered flights: real zoom lenses (lensfun) over real photos and a line scene.

Each flight sweeps a lensfun zoom lens's range and back (``FRAMES`` frames,
720x576 unless ``--size``: the size the targets are stated at), panning over a scene, every frame rendered through
the lens's own division model at its focal length (``perf/flight.py``). Scenes:
IPOL photos (``../shared/data/ipol-lens-distortion``, ``PHOTOS``), each first
straightened with zoomcorr's own estimates of it until the estimate of the result
finds it straight to ``perf.flight.STRAIGHT_PX`` (a photo whose estimates do not get
there has lines too far from straight to judge a check by: it is left out and
named), over the part of the range
where the photo is magnified at most ``MAX_MAGNIFICATION`` times; and a scene
of straight segments drawn at twice the photo's resolution, over the whole
range. Each flight is checked (``zoomcorr.calib.check``, 6 bands) against:

- the right calibration (the lens's law): a ``drift`` verdict is a false alarm;
- another copy of the lens: k1 and k2 off by 10-40 % (random signs);
- the centre shifted by 1-3 % of the frame.

Per band the truth is the largest correction difference between the
calibration and the lens at the band's median zoom (px at the flight's size,
and at 720x576 for the README's targets), and the part of it that bends lines
(up to a homography: ``projective_difference``), which is all a plumb-line check
can see. Reported: detection of drift over
0.5 px (at 720x576) in bands with at least 20 frames with lines (of all of
them, and of those whose visible part exceeds 0.5 px), false alarms
on the right calibration, the refined law's largest error in its confident
bands (``--refine``), frames per second of the check.

Run: ``python -m zoomcorr.perf.check_bench [--quick] [--lenses N] [--shared ../shared]``;
writes ``perf/results/check.json`` and ``check.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..calib.check import DRIFT_PX, check_frames, refined
from ..calib.importers import lensfun_lenses
from ..calib.metrics import model_difference, projective_difference
from ..calib.zoomfit import fit_zoom_law
from ..host.calibration import Calibration
from ..host.errors import InputError
from ..host.imageio import read_image
from .common import add_output, environment, finish_figure, write_json
from .flight import STRAIGHT_PX, line_scene, render_flight, straightened_scene, sweep, wide_scale

FRAMES = 120
#: The IPOL photos tried as scenes (those that straighten are used).
PHOTOS = ("building_1_1.png", "building_2_1.png", "building_2_5.png", "building_3_5.png", "door.png")
MAX_MAGNIFICATION = 2.0
BANDS = 6
TARGET_SIZE = (720, 576)


def photo_scenes(shared, names, log=print):
    """(name, scene) of the IPOL photos that straighten (``perf.flight.straightened_scene``); the others are
    named on ``log`` with what their estimates found."""
    from ..calib.estimate import estimate

    out = []
    folder = Path(shared) / "data" / "ipol-lens-distortion"
    for name in names:
        path = folder / name
        if not path.exists():
            continue
        scene, history = straightened_scene(read_image(path), estimate)
        if scene is None:
            log(f"scene {name} left out: " + (f"not found straight to {STRAIGHT_PX} px (its estimates found "
                + ", ".join(f"{v:.2f}" for v in history) + " px)" if history else "its estimate is not confident"))
        else:
            out.append((name, scene))
    return out


def zoom_lenses(count, size):
    """``count`` lensfun zoom lenses (rectilinear, >= 5 focal lengths, a 3x range or more), spread over the
    database, as calibrations at ``size``."""
    from ..calib.importers import import_lensfun

    cands = [lens for lens in lensfun_lenses() if lens["type"] == "rectilinear" and len(lens["distortion"]) >= 5
             and max(lens["distortion"]) >= 3 * min(lens["distortion"])]
    cands.sort(key=lambda lens: (lens["maker"], lens["model"]))
    out, step = [], max(1, len(cands) // max(count, 1))
    for lens in cands[::step]:
        try:
            out.append(import_lensfun(f"{lens['maker']} {lens['model']}", *size))
        except InputError:
            continue
        if len(out) >= count:
            break
    return out


def perturbed(cal, kind, rng):
    """Another lens copy (k1, k2 off by 10-40 %) or the centre shifted by 1-3 % of the frame."""
    w, h = cal.frame_size
    good = [s for s in cal.samples if s.get("confident")]
    f = np.array([s["focal_mm"] for s in good])
    k1 = np.array([s["k1"] for s in good])
    k2 = np.array([s["k2"] for s in good])
    xc = np.array([s["xc"] for s in good])
    yc = np.array([s["yc"] for s in good])
    if kind == "copy":
        a, b = (rng.choice([-1, 1]) * rng.uniform(0.1, 0.4) for _ in range(2))
        k1, k2, what = k1 * (1 + a), k2 * (1 + b), f"k1 {a:+.0%}, k2 {b:+.0%}"
    else:
        ang = rng.uniform(0, 2 * np.pi)
        d = rng.uniform(0.01, 0.03)
        xc, yc, what = xc + d * w * np.cos(ang), yc + d * h * np.sin(ang), f"centre moved {d:.1%}"
    law = fit_zoom_law(f, k1, xc, yc, k2=k2, frame_size=(w, h))
    samples = [{"focal_mm": float(a), "k1": float(b), "k2": float(c), "xc": float(d), "yc": float(e),
                "confident": True, "centre_std_px": None} for a, b, c, d, e in zip(f, k1, k2, xc, yc)]
    return Calibration((w, h), law, samples), what


def lens_flight(true, scene, is_photo, size, frames_n, seed):
    """A flight of ``frames_n`` frames of ``size`` through the calibration ``true`` over ``scene``, over the
    lens's range and back (a photo: the part where it is magnified at most MAX_MAGNIFICATION times):
    (the flight's longest focal length, its frames as (image, focal length, index))."""
    lo, hi = true.law.focal_range_mm
    view = true.frames(size)
    top = min(hi, lo * wide_scale(scene, view(true.at(lo)), size) * MAX_MAGNIFICATION) if is_photo else hi
    focals = sweep(lo, top, frames_n)
    frames = render_flight(scene, [view(true.at(f)) for f in focals], focals, size, seed=seed)
    return top, [(im, float(f), i) for i, (im, f) in enumerate(zip(frames, focals))]


def truth_px(cal, true, x, size, metric=model_difference):
    view = true.frames(size)
    return metric(view(cal.at(x)), view(true.at(x)), *size)


def flight_options(argv, doc, output, lenses, quick_lenses, quick_help):
    """The flight benchmarks' command line: (arguments, frame size, frames per flight, lensfun lenses as
    calibrations at that size, the command that gives them); no lenses where lensfun's database is
    missing (said on stdout)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=quick_help)
    ap.add_argument("--lenses", type=int, default=lenses, help=f"lensfun lenses (default {lenses})")
    ap.add_argument("--size", default="720x576", help="flight frame size (default 720x576)")
    ap.add_argument("--shared", default="../shared",
                    help="folder holding data/ipol-lens-distortion (default: ../shared)")
    add_output(ap, output)
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    module = Path(output).stem
    command = (f"python -m zoomcorr.perf.{module}_bench" + (" --quick" if args.quick else "")
               + (f" --lenses {args.lenses}" if args.lenses != lenses else "")
               + (f" --size {args.size}" if args.size != "720x576" else ""))
    try:
        found = zoom_lenses(quick_lenses if args.quick else args.lenses, size)
    except InputError as exc:
        print(f"skipped: {exc}")
        found = None
    return args, size, 72 if args.quick else FRAMES, found, command


def main(argv=None):
    args, size, frames_n, lenses, command = flight_options(argv, __doc__, "check.json", 5, 2,
                                                           "2 lenses, 1 photo, 72 frames")
    if lenses is None:
        return 0
    photos = photo_scenes(args.shared, ["building_2_1.png"] if args.quick else PHOTOS)
    scenes = [("segments", line_scene(), False)] + [(n, s, True) for n, s in photos]
    rng = np.random.default_rng(7)
    cases, flights, checked_frames, check_seconds = [], [], 0, 0.0
    t0 = time.perf_counter()
    for li, true in enumerate(lenses):
        for sname, scene, is_photo in scenes:
            _, items = lens_flight(true, scene, is_photo, size, frames_n, li)
            view = true.frames(size)
            cals = [("right", true, "the lens's own law")] + [(k, *perturbed(true, k, rng)) for k in
                                                              ("copy", "copy", "centre")]
            for kind, cal, what in cals:
                c = check_frames(items, cal, size, bands=BANDS)
                checked_frames += c.sampled
                check_seconds += c.seconds
                refined_err = None
                if kind != "right" and any(b.confident for b in c.bands):
                    try:
                        new = refined(cal, c, size, recheck=lambda k: check_frames(items, k, size, bands=BANDS))
                        errs = [truth_px(new, true, x, size) for b in c.bands if b.confident
                                for x in np.linspace(b.x_range[0], b.x_range[1], 5)]
                        before = [truth_px(cal, true, x, size) for b in c.bands if b.confident
                                  for x in np.linspace(b.x_range[0], b.x_range[1], 5)]
                        refined_err = {"after_px": max(errs), "before_px": max(before)}
                    except InputError:
                        pass
                for b in c.bands:
                    x = b.x_median if math.isfinite(b.x_median) else math.sqrt(b.x_range[0] * b.x_range[1])
                    cases.append({"lens": true.provenance.get("lens"), "scene": sname, "calibration": kind,
                                  "perturbation": what, "band_mm": [round(v, 3) for v in b.x_range],
                                  "frames": b.frames, "lines": b.lines, "verdict": b.verdict,
                                  "confident": b.confident, "residual_px": b.residual_px,
                                  "residual_std_px": b.residual_std_px, "measured_by": b.measured_by,
                                  "lines_residual_px": b.lines_px[0],
                                  "views_residual_px": b.views.residual_px if b.views else None,
                                  "view_pairs": b.views.pairs if b.views else 0,
                                  "truth_px": truth_px(cal, true, x, size),
                                  "truth_px_720x576": truth_px(cal, true, x, TARGET_SIZE),
                                  "visible_px_720x576": truth_px(cal, true, x, TARGET_SIZE, projective_difference)})
                x0 = c.bands[0].x_median
                move = view(true.at(x0)).centre - view(cal.at(x0)).centre
                flights.append({"lens": true.provenance.get("lens"), "scene": sname, "calibration": kind,
                                "perturbation": what, "centre": c.centre.to_dict() if c.centre else None,
                                "true_centre_move_px": [round(float(v), 3) for v in move]})
                if refined_err:
                    cases[-1]["refined"] = refined_err
                    cases[-1]["refined_case"] = True
                print(f"{true.provenance.get('lens')} / {sname} / {kind} ({what}): "
                      + ", ".join(f"{b.verdict}({b.residual_px:.2f})" for b in c.bands)
                      + (f"; refined {refined_err['before_px']:.2f} -> {refined_err['after_px']:.2f} px"
                         if refined_err else ""), flush=True)
    data = summarise(cases)
    data.update(centre_summary(flights))
    data.update({"lenses": [c.provenance.get("lens") for c in lenses], "scenes": [s for s, _, _ in scenes],
                 "frames_per_flight": frames_n, "size": list(size), "bands": BANDS, "drift_px": DRIFT_PX,
                 "check_frames_per_s": checked_frames / max(check_seconds, 1e-9),
                 "seconds": time.perf_counter() - t0, "environment": environment(), "cases": cases,
                 "flights": flights, "command": command})
    return written(args.output, data, lambda path: plot(cases, path))


def written(path, data, plot):
    """``data`` written to ``path`` as JSON, ``plot(png path)`` beside it, the summary on stdout; 0."""
    write_json(path, data)
    plot(Path(path).with_suffix(".png"))
    print(json.dumps({k: v for k, v in data.items() if k not in ("cases", "environment")}, indent=1))
    return 0


def centre_summary(flights):
    """How often each kind of calibration had its centre's move kept, and how far off the kept moves
    were where the centre did move (px at the flight's size)."""
    kinds = sorted({f["calibration"] for f in flights})
    kept = {k: round(float(np.mean([bool(f["centre"] and f["centre"]["moved"]) for f in flights
                                    if f["calibration"] == k])), 4) for k in kinds}
    errs = [math.dist(f["centre"]["px"], f["true_centre_move_px"]) for f in flights
            if f["calibration"] == "centre" and f["centre"] and f["centre"]["moved"]]
    return {"centre_kept": kept, "centre_error_px_median": float(np.median(errs)) if errs else None,
            "centre_error_px_max": float(max(errs)) if errs else None}


def summarise(cases):
    enough = [c for c in cases if c["frames"] >= 20]
    drifted = [c for c in enough if c["calibration"] != "right" and c["truth_px_720x576"] > 0.5]
    right = [c for c in cases if c["calibration"] == "right"]
    refined_cases = [c["refined"] for c in cases if c.get("refined")]

    def rate(sel, pred):
        return round(sum(map(pred, sel)) / len(sel), 4) if sel else None
    by_scene = {}
    for scene in sorted({c["scene"] for c in cases}):
        d = [c for c in drifted if c["scene"] == scene]
        r = [c for c in right if c["scene"] == scene]
        by_scene[scene] = {"detected": rate(d, lambda c: c["verdict"] == "drift"), "drift_bands": len(d),
                           "false_alarms": rate(r, lambda c: c["verdict"] == "drift"), "right_bands": len(r),
                           "confident_right": rate(r, lambda c: c["confident"])}
    # the part of the drift that bends lines (up to a homography): what any plumb-line check can see
    visible = [c for c in drifted if c["visible_px_720x576"] > 0.5]
    return {"detection_rate": rate(drifted, lambda c: c["verdict"] == "drift"), "drift_bands": len(drifted),
            "detection_rate_visible": rate(visible, lambda c: c["verdict"] == "drift"),
            "visible_drift_bands": len(visible),
            "detection_by_kind": {k: rate([c for c in drifted if c["calibration"] == k],
                                          lambda c: c["verdict"] == "drift") for k in ("copy", "centre")},
            "false_alarm_rate": rate(right, lambda c: c["verdict"] == "drift"), "right_bands": len(right),
            "measured_by_views": rate([c for c in cases if c["confident"]], lambda c: c.get("measured_by") == "views"),
            "not_enough_lines_drifted": rate(drifted, lambda c: c["verdict"] == "not enough lines"),
            "refined_after_px_median": float(np.median([r["after_px"] for r in refined_cases]))
            if refined_cases else None,
            "refined_within_0_3_px": rate(refined_cases, lambda r: r["after_px"] <= 0.3),
            "refined_before_px_median": float(np.median([r["before_px"] for r in refined_cases]))
            if refined_cases else None,
            "by_scene": by_scene}


def plot(cases, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 5))
    for kind, colour in (("right", "C2"), ("copy", "C3"), ("centre", "C1")):
        sel = [c for c in cases if c["calibration"] == kind and c["confident"]]
        ax.scatter([c["truth_px"] for c in sel], [c["residual_px"] for c in sel], s=10, color=colour,
                   label=f"{kind} ({len(sel)} confident bands)")
    top = max([1.0] + [c["truth_px"] for c in cases if c["confident"]])
    ax.plot([0, top], [0, top], "k--", lw=0.7)
    ax.axhline(DRIFT_PX, color="C3", lw=0.7, ls=":", label=f"drift threshold {DRIFT_PX} px")
    ax.set_xlabel("true correction difference at the band's median (px)")
    ax.set_ylabel("residual the check measured (px)")
    finish_figure(fig, ax, "calibration check on rendered flights (lensfun lenses)", path, legend_size=7)


if __name__ == "__main__":
    sys.exit(main())
