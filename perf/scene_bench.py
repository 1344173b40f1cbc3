"""A zoom law from a flight alone: rendered flights through real zoom lenses, calibrated from their scenes.

The flights of ``perf/check_bench.py`` (lensfun zoom lenses, and the paper's camera, whose centre moves
by 4-5 % of the frame along its zoom, over the segment scene and the IPOL photos straightened with
zoomcorr's own estimates), each calibrated with no template and no calibration
(:func:`zoomcorr.calib.scene.calibrate_frames`). Scored against the lens's own law over the range the
calibration saw (25 focal lengths even in log f): the largest correction difference (px, up to a uniform
scale and shift, at 720x576) and the part of it that bends lines (up to a homography), what share of the
flight's zoom range (in log f) was seen, and the time.

Run: ``python -m zoomcorr.perf.scene_bench [--quick] [--lenses N] [--shared ../shared]``; writes
``perf/results/scene.json`` and ``scene.png``.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from ..calib.metrics import model_difference, projective_difference
from ..calib.scene import calibrate_frames
from ..host.calibration import Calibration
from ..host.errors import InputError
from .check_bench import PHOTOS, TARGET_SIZE, flight_options, lens_flight, photo_scenes, written
from .common import environment, finish_figure
from .flight import line_scene

#: Focal lengths the law is scored at over the range it saw.
SCORED = 25


def scored(cal, true, lo, hi, size):
    """Largest and median correction difference (px at 720x576) and largest visible part over [lo, hi]."""
    target = true.frames(TARGET_SIZE)
    scale = TARGET_SIZE[0] / size[0]
    xs = np.exp(np.linspace(math.log(lo), math.log(hi), SCORED)) if hi > lo else np.array([lo])
    err = [model_difference(cal.at(x).scaled(scale, scale), target(true.at(x)), *TARGET_SIZE) for x in xs]
    vis = [projective_difference(cal.at(x).scaled(scale, scale), target(true.at(x)), *TARGET_SIZE) for x in xs]
    return {"max_px_720x576": max(err), "median_px_720x576": float(np.median(err)), "visible_max_px_720x576": max(vis)}


def main(argv=None):
    args, size, frames_n, lenses, command = flight_options(argv, __doc__, "scene.json", 3, 1,
                                                           "1 lens, the segment scene, 72 frames")
    if lenses is None:
        return 0
    paper = Calibration.paper_camera()
    lenses = [(lens.provenance.get("lens"), lens, "fixed") for lens in lenses] \
        + [("paper camera", paper, "fixed"), ("paper camera", paper, "fit")]
    photos = [] if args.quick else photo_scenes(args.shared, PHOTOS)
    scenes = [("segments", line_scene(), False)] + [(n, s, True) for n, s in photos]
    cases, t0 = [], time.perf_counter()
    for name, true, centre in lenses:
        lo = true.law.focal_range_mm[0]
        for sname, scene, is_photo in scenes:
            top, items = lens_flight(true, scene, is_photo, size, frames_n, 1)
            case = {"lens": name, "scene": sname, "centre": centre, "flight_mm": [round(lo, 3), round(top, 3)],
                    "frames": frames_n}
            try:
                sc = calibrate_frames(items, size, centre=centre)
            except InputError as exc:
                case.update(seen_fraction=0.0, error=str(exc))
                cases.append(case)
                print(f"{name} / {sname} / centre {centre}: nothing seen ({exc})", flush=True)
                continue
            a, b = sc.calibration.law.focal_range_mm
            case.update(scored(sc.calibration, true, a, b, size), seen_mm=[round(a, 3), round(b, 3)],
                        seen_fraction=math.log(b / a) / math.log(top / lo) if top > lo else 1.0,
                        bands_seen=sum(x.confident for x in sc.bands), bands=len(sc.bands), seconds=sc.seconds,
                        frames_per_s=frames_n / max(sc.seconds, 1e-9), law=sc.calibration.law.choices)
            cases.append(case)
            print(f"{name} / {sname} / centre {centre}: seen {a:.3g}-{b:.3g} of {lo:.3g}-{top:.3g} mm, "
                  f"worst {case['max_px_720x576']:.2f} px, median {case['median_px_720x576']:.2f} px "
                  f"(visible worst {case['visible_max_px_720x576']:.2f}), {sc.seconds:.1f} s", flush=True)
    data = summarise(cases)
    data.update({"frames_per_flight": frames_n, "size": list(size), "seconds": time.perf_counter() - t0,
                 "environment": environment(), "cases": cases,
                 "command": command})
    return written(args.output, data, lambda path: plot(cases, path))


#: The groups of flights summarised and plotted: (JSON key, label, which cases).
GROUPS = (
    ("lensfun_segments", "lensfun, segments", lambda c: c["lens"] != "paper camera" and c["scene"] == "segments"),
    ("lensfun_photos", "lensfun, photos", lambda c: c["lens"] != "paper camera" and c["scene"] != "segments"),
    ("paper_camera_fixed_centre", "paper camera, centre held",
     lambda c: c["lens"] == "paper camera" and c["centre"] == "fixed"),
    ("paper_camera_fitted_centre", "paper camera, centre fitted",
     lambda c: c["lens"] == "paper camera" and c["centre"] == "fit"))


def summarise(cases):
    """Medians over the flights, per centre rule and for the lensfun lenses apart from the paper camera."""
    def stats(sel):
        done = [c for c in sel if "max_px_720x576" in c]
        med = (lambda k: round(float(np.median([c[k] for c in done])), 4) if done else None)
        return {"flights": len(sel), "calibrated": len(done), "worst_px_median": med("max_px_720x576"),
                "worst_px_max": round(max(c["max_px_720x576"] for c in done), 4) if done else None,
                "median_px_median": med("median_px_720x576"), "visible_worst_px_median": med("visible_max_px_720x576"),
                "within_0_5_px": round(sum(c["max_px_720x576"] <= 0.5 for c in done) / len(done), 4) if done else None,
                "seen_fraction_median": round(float(np.median([c["seen_fraction"] for c in sel])), 4) if sel else None,
                "frames_per_s_median": med("frames_per_s")}
    return {"lensfun": stats([c for c in cases if c["lens"] != "paper camera"]),
            **{key: stats([c for c in cases if which(c)]) for key, _, which in GROUPS}}


def plot(cases, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 5))
    for (_, label, which), colour in zip(GROUPS, ("C0", "C1", "C3", "C2")):
        sel = [c for c in cases if which(c)]
        done = [c for c in sel if "max_px_720x576" in c]
        ax.scatter([c["seen_fraction"] for c in done], [c["max_px_720x576"] for c in done], s=16, color=colour,
                   label=f"{label} ({len(done)} of {len(sel)} flights)")
    ax.axhline(0.5, color="k", lw=0.7, ls=":", label="0.5 px")
    ax.set_xlabel("share of the flight's zoom range seen (log f)")
    ax.set_ylabel("law's worst correction difference over it (px at 720x576)")
    ax.set_yscale("log")
    finish_figure(fig, ax, "zoom law from a flight's scene alone (rendered flights)", path, legend_size=7)


if __name__ == "__main__":
    sys.exit(main())
