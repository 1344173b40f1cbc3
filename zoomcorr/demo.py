"""The main job on the built-in default: ``zoomcorr demo`` / ``make demo``.

1. Render chessboard templates at TEMPLATE_FOCALS_MM (seven focal lengths,
   even in log f over the flight's range: two fewer than the paper's nine, the
   law closer), distorted by the built-in law (the paper's camera, 720x576,
   eqs. 15-17).
2. Calibrate from them: each chessboard's corners fitted, then the zoom law.
3. Compare the recovered law with the built-in one over 3.6-50 mm (largest
   difference in corrected position over the frame).
4. Synthesise a zoom flight over the aerial photo, the focal length sweeping
   3.6 -> 50 -> 3.6 mm, write it as a video with its focal log.
5. Correct the video from the recovered calibration and the focal log;
   measure the per-frame error against the ground truth and the frames/s.
6. Write a before/after montage, the law plot, the videos and ``summary.json``.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

from .host.calibration import Calibration
from .host.corrector import Corrector
from .host.imageio import output_file, read_image, write_image
from .host.model import DivisionModel
from .host.zoomlaw import PAPER_LAW

#: The IPOL 2014 method's estimate for the sample photo (zoomcorr/data/README.md).
SAMPLE_K1 = -1.851e-06
FLIGHT_FRAMES = 96
FLIGHT_FOCALS_MM = (3.6, 50.0)
#: The templates: seven focal lengths even in log f over the flight's range (distortion changes fastest
#: at the wide end, and the ends are calibrated rather than reached by the law). The paper's nine
#: (``PAPER_TEMPLATE_FOCALS_MM``, 4.1-50 mm) left the law 0.28 px off over 3.6-50 mm; these, 0.18 px
#: (0.09 px before a chessboard's detection with the most lines was kept: README).
TEMPLATE_FOCALS_MM = tuple(round(float(f), 2) for f in np.geomspace(*FLIGHT_FOCALS_MM, 7))


def sample_path(name="building_1_1.jpg"):
    """Path of a sample image shipped in ``zoomcorr/data``."""
    return Path(str(resources.files("zoomcorr").joinpath("data", name)))


def montage(images, height=360, gap=8):
    """Side-by-side picture of ``images`` (BGR uint8), each scaled to ``height`` rows."""
    import cv2

    tiles = []
    for img in images:
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        scale = height / img.shape[0]
        tiles.append(cv2.resize(img, (round(img.shape[1] * scale), height), interpolation=cv2.INTER_AREA))
        tiles.append(np.full((height, gap, 3), 255, np.uint8))
    return np.concatenate(tiles[:-1], axis=1)


def law_difference_px(law_a, law_b, width, height, focals, step=24):
    """Largest distance (px) between the corrected positions two laws give, over frame points and focals."""
    xs, ys = np.meshgrid(np.linspace(0, width - 1, width // step + 1), np.linspace(0, height - 1, height // step + 1))
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    worst = (0.0, None)
    for f in focals:
        d = np.linalg.norm(law_a.at(f).undistort_points(pts) - law_b.at(f).undistort_points(pts), axis=1)
        if d.max() > worst[0]:
            worst = (float(d.max()), float(f))
    return worst


def template_pattern(x, y):
    """The demo's chessboard, on undistorted coordinates."""
    from .calib.synth import chessboard

    return chessboard(x, y, square=32, origin=(7, 5), angle_deg=2)


def render_templates(size, focals, log=sys.stderr):
    """Chessboard templates seen through the built-in law at ``focals``."""
    from .calib.synth import render_distorted

    w, h = size
    out = []
    for f in focals:
        t0 = time.perf_counter()
        img = render_distorted(template_pattern, PAPER_LAW.at(f), w, h, supersample=3, noise=1.0, seed=int(f * 10))
        out.append((f"template_f{f:g}mm", img, f))
        print(f"rendered template at {f:g} mm ({time.perf_counter() - t0:.2f} s)", file=log, flush=True)
    return out


def flight_focals(n=FLIGHT_FRAMES, lo=FLIGHT_FOCALS_MM[0], hi=FLIGHT_FOCALS_MM[1]):
    """Focal length per frame: lo -> hi -> lo, geometric (a steady zoom)."""
    half = np.geomspace(lo, hi, n // 2)
    return np.concatenate([half, half[::-1]])


def flight_views(photo, focals, size):
    """Ground truth (undistorted) views of the photo and the frames the lens makes of them.

    The field of view narrows as the focal length grows (the crop of the
    photo scales as (3.6 / f)^0.6, so that the long end stays recognisable)
    and drifts along a gentle path.
    """
    import cv2

    w, h = size
    ph, pw = photo.shape[:2]
    from .host.geometry import pixel_grid, point_map, remap_maps

    pix = pixel_grid(w, h)
    truths, frames = [], []
    for i, f in enumerate(focals):
        s = (0.78 * pw / w) * (FLIGHT_FOCALS_MM[0] / f) ** 0.6   # photo px per frame px
        cx = pw / 2 + 0.06 * pw * np.sin(2 * np.pi * i / len(focals))
        cy = ph / 2 + 0.04 * ph * np.cos(2 * np.pi * i / len(focals))

        def to_photo(u, cx=cx, cy=cy, s=s):
            return remap_maps((u - [(w - 1) / 2, (h - 1) / 2]) * s + [cx, cy])

        mx, my = to_photo(pix)
        truths.append(cv2.remap(photo, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101))
        mx, my = to_photo(point_map(PAPER_LAW.at(f), w, h))
        frames.append(cv2.remap(photo, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101))
    return truths, frames


def run_demo(out_dir="demo-out", log=sys.stderr):
    """The whole main job; returns the summary written to ``summary.json``."""
    from .calib.calibrate import calibrate_templates, plot_law
    from .host.stream.av import correct_video
    from .perf.clips import write_video

    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    builtin = Calibration.paper_camera()
    size = builtin.frame_size
    w, h = size

    # 1-2. templates and ground calibration
    templates = render_templates(size, TEMPLATE_FOCALS_MM, log)
    for name, img, _ in templates[::4]:
        write_image(out / f"{name}.png", img)
    t0 = time.perf_counter()
    cal = calibrate_templates(templates, kind="auto", focal_range_mm=builtin.law.focal_range_mm, log=log)
    t_cal = time.perf_counter() - t0
    cal.provenance["templates_rendered_from"] = "built-in paper camera law"
    cal.save(out / "lens.json")
    plot_law(cal, out / "law.png", reference=PAPER_LAW)

    # 3. recovered law against the built-in one
    check = np.geomspace(*FLIGHT_FOCALS_MM, 60)
    worst_px, worst_f = law_difference_px(cal.law, PAPER_LAW, w, h, check)

    # 4. the synthetic zoom flight, as a video with its focal log
    photo = read_image(sample_path("aero1.jpg"))
    focals = flight_focals()
    truths, frames = flight_views(photo, focals, size)
    write_video(out / "flight_distorted.mp4", frames, fps=25, audio_hz=220,
                metadata={"title": "zoomcorr demo: synthetic zoom flight over a real aerial photo"})
    with output_file(out / "focal_log.csv", suffixes=None) as tmp:
        tmp.write_text("frame,focal_mm\n" + "".join(f"{i},{f:.4f}\n" for i, f in enumerate(focals)))

    # 5. correction: the video path end to end, and per-frame error in memory
    video = correct_video(out / "flight_distorted.mp4", out / "flight_corrected.mp4", Calibration.load(out / "lens.json"),
                          focal_log=out / "focal_log.csv", progress=False, log=log)
    from .host.cpu import cpu_summary

    corr = Corrector(frames[0].shape, np.uint8, tune=True)     # a long job: tuned (once per machine)
    errors, geom_err, times = [], [], []
    margin = 8
    for fr, truth, f in zip(frames, truths, focals):
        t0 = time.perf_counter()
        corrected = corr(fr, cal.at(f))
        times.append(time.perf_counter() - t0)
        diff = np.abs(corrected.astype(np.int16) - truth.astype(np.int16))[margin:-margin, margin:-margin]
        errors.append(float(diff.mean()))
        geom_err.append(law_difference_px(cal.law, PAPER_LAW, w, h, [f])[0])
    raw = [float(np.abs(fr.astype(np.int16) - t.astype(np.int16))[margin:-margin, margin:-margin].mean())
           for fr, t in zip(frames, truths)]

    # 6. pictures and summary
    import cv2

    from .calib.synth import render_distorted

    # first row: straight lines (the widest template), as seen, corrected from the recovered calibration, as drawn
    name, wide, f_wide = templates[0]
    straight = render_distorted(template_pattern, DivisionModel(0.0, (w - 1) / 2, (h - 1) / 2), w, h, supersample=3)
    tiles = [wide, Corrector(wide.shape, np.uint8)(wide, cal.at(f_wide)), straight]
    for tile, text in zip(tiles, (f"template as seen, f = {f_wide:g} mm", "corrected", "as drawn")):
        cv2.putText(tile, text, (12, 36), cv2.FONT_HERSHEY_SIMPLEX, 1.1, 0, 5, cv2.LINE_AA)
        cv2.putText(tile, text, (12, 36), cv2.FONT_HERSHEY_SIMPLEX, 1.1, 255, 2, cv2.LINE_AA)
    picks = [0, len(focals) // 4, len(focals) // 2 - 1]
    rows = [montage(tiles, height=240)]
    for i in picks:
        tiles = [frames[i].copy(), corr(frames[i], cal.at(focals[i])), truths[i].copy()]
        for tile, text in zip(tiles, (f"as seen, f = {focals[i]:.1f} mm", "corrected", "ground truth")):
            cv2.putText(tile, text, (12, 36), cv2.FONT_HERSHEY_SIMPLEX, 1.1, (0, 0, 0), 5, cv2.LINE_AA)
            cv2.putText(tile, text, (12, 36), cv2.FONT_HERSHEY_SIMPLEX, 1.1, (255, 255, 255), 2, cv2.LINE_AA)
        rows.append(montage(tiles, height=240))
    write_image(out / "before_after.jpg", np.concatenate(rows, axis=0))
    summary = {
        "frame_size": list(size),
        "templates_mm": list(TEMPLATE_FOCALS_MM),
        "samples_used": cal.provenance["used"],
        "law_choices": cal.law.choices,
        "calibration_seconds": round(t_cal, 2),
        "law_max_difference_px": round(worst_px, 4), "law_max_difference_at_mm": worst_f,
        "law_check_range_mm": list(FLIGHT_FOCALS_MM),
        "flight_frames": len(focals),
        "flight_mean_abs_error_grey": {"corrected": round(statistics.mean(errors), 3),
                                       "uncorrected": round(statistics.mean(raw), 3),
                                       "worst_corrected_frame": round(max(errors), 3)},
        "flight_geometric_error_px": {"max": round(max(geom_err), 4), "mean": round(statistics.mean(geom_err), 4)},
        "corrector_frames_per_s": round(1.0 / statistics.median(times[5:]), 1),
        "video": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in video.items()},
        "device": corr.device_name(),
        "cpu": cpu_summary(),
        "kernel": corr.config.short() if corr.config is not None else corr.backend,
        "outputs": ["lens.json", "law.png", "before_after.jpg", "flight_distorted.mp4", "flight_corrected.mp4",
                    "focal_log.csv", "summary.json"],
        "seconds": round(time.perf_counter() - t_start, 1),
    }
    with output_file(out / "summary.json", suffixes=None) as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def summary_lines(summary, out):
    """Three lines for a person: what the demo calibrated, how the flight came out, where to look."""
    err, v = summary["flight_mean_abs_error_grey"], summary["video"]
    lo, hi = summary["law_check_range_mm"]
    return [f"calibrated the paper's camera from {summary['samples_used']} chessboard templates in "
            f"{summary['calibration_seconds']:.1f} s: the law within {summary['law_max_difference_px']:.2f} px of "
            f"the true one over {lo:g}-{hi:g} mm",
            f"corrected a {summary['flight_frames']}-frame zoom flight: {err['corrected']:.2f} grey levels from "
            f"the truth (uncorrected {err['uncorrected']:.2f}); the corrector at "
            f"{summary['corrector_frames_per_s']:.0f} frames/s, the whole video loop at {v['frames_per_s']:.0f} "
            f"frames/s ({summary['kernel']}, {summary['cpu']['model']}, {summary['cpu']['isa']})",
            f"see {out}/before_after.jpg, {out}/law.png and {out}/flight_corrected.mp4; the figures: "
            f"{out}/summary.json ({summary['seconds']:.0f} s in all)"]
