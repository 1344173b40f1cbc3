"""A zoom sweep calibrated as a user would: ``calibrate --video SWEEP --focal-log LOG``, judged over the sweep.

The sweep: ``FRAMES`` frames of a chessboard filling the frame, seen through
the paper's camera (720x576, the law of eqs. 15-17) while the zoom runs from
4.1 to 50 mm (equal steps of log f), with sensor noise, encoded as H.264
(CRF 12) with its per-frame focal log. ``calibrate_video`` picks 12 frames
(the ends of the sweep first, then where the law's band is widest) and fits
the law; ``bands`` is the way before the band: the sharpest frame in each of
12 equal log-f bands, calibrated together (``sweep_frames`` +
``calibrate_templates``), in the same run on the same video.

Judged against the paper's law at 200 focal lengths over the whole sweep
(equal steps of 1/f): the largest difference in corrected radius over the
frame (px, up to a uniform scale, ``zoomprior.law_error``), its median and
worst, where the worst is, the law's range against the sweep's, and the
band's coverage of the true error.

Run: ``python -m zoomcorr.perf.sweep_bench [--frames N]``; writes ``perf/results/sweep.json`` and
``sweep.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..calib.calibrate import calibrate_templates, calibrate_video, sweep_frames
from ..calib.synth import chessboard, render_distorted
from ..calib.zoomprior import law_error
from ..host.focal import read_focal_log
from ..host.zoomlaw import PAPER_FRAME_SIZE, PAPER_LAW
from .clips import write_video
from .common import add_output, environment, finish_figure, write_json

FRAMES = 150
LO, HI = 4.1, 50.0
PICKED = 12


def make_sweep(folder, frames=FRAMES):
    w, h = PAPER_FRAME_SIZE
    board = lambda x, y: chessboard(x, y, square=h / 12, origin=(5, 9), angle_deg=1.5)  # noqa: E731
    focals = np.geomspace(LO, HI, frames)
    images = []
    for i, f in enumerate(focals):
        g = render_distorted(board, PAPER_LAW.at(f), w, h, noise=1.0, seed=i)
        images.append(np.repeat(g[:, :, None], 3, axis=2))
    video, log = Path(folder) / "sweep.mp4", Path(folder) / "sweep.csv"
    write_video(video, images, fps=25, crf=12)
    log.write_text("frame,focal_mm\n" + "".join(f"{i},{float(f)!r}\n" for i, f in enumerate(focals)))
    return video, log


def judge(cal):
    fs = 1 / np.linspace(1 / LO, 1 / HI, 200)
    errs, bands = [], []
    for f in fs:
        with np.errstate(all="ignore"):
            m = cal.law.held(f)
        t = PAPER_LAW.at(f)
        errs.append(law_error(m.k1, m.k2, t.k1, t.k2, PAPER_FRAME_SIZE))
        bands.append(cal.band_at(f) if cal.band is not None else np.nan)
    errs, bands = np.array(errs), np.array(bands)
    i = int(np.argmax(errs))
    return {"median_px": float(np.median(errs)), "worst_px": float(errs[i]), "worst_at_mm": float(fs[i]),
            "law_range_mm": list(cal.law.focal_range_mm), "law": cal.law.choices,
            "frames_mm": sorted(float(s["focal_mm"]) for s in cal.samples),
            "confident": sum(bool(s["confident"]) for s in cal.samples),
            "band_covers": float(np.mean(errs <= bands)) if cal.band is not None else None,
            "curve": {"focal_mm": fs.tolist(), "error_px": errs.tolist(), "band_px": bands.tolist()}}


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for j, (name, r) in enumerate(results.items()):
        c = r["curve"]
        ax.plot(c["focal_mm"], c["error_px"], color=f"C{j}", label=f"{name}: error")
        if not np.all(np.isnan(c["band_px"])):
            ax.plot(c["focal_mm"], c["band_px"], "--", color=f"C{j}", lw=0.8, label=f"{name}: band")
        ax.plot(r["frames_mm"], np.full(len(r["frames_mm"]), 0.01 * (j + 1)), "|", color=f"C{j}", ms=12)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("focal length (mm); ticks at the bottom: the frames calibrated")
    ax.set_ylabel("law vs the paper's camera (px)")
    finish_figure(fig, ax, f"a {FRAMES}-frame sweep, {PICKED} frames calibrated", path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=FRAMES, help=f"frames of the sweep (default {FRAMES})")
    add_output(ap, "sweep.json")
    args = ap.parse_args(argv)
    results, seconds = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        video, log = make_sweep(tmp, args.frames)
        focal = read_focal_log(log)
        t0 = time.perf_counter()
        results["band-guided"] = judge(calibrate_video(video, focal, PICKED, progress=False))
        seconds["band-guided"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        # the way before the band: the sharpest frame of each band, the ends of the sweep not sought
        bands = sweep_frames(video, focal, PICKED, progress=False, ends=False)
        results["bands"] = judge(calibrate_templates(bands, progress=False))
        seconds["bands"] = time.perf_counter() - t0
    data = {"frames": args.frames, "picked": PICKED, "range_mm": [LO, HI], "results": results,
            "seconds": seconds, "environment": environment(),
            "command": "python -m zoomcorr.perf.sweep_bench" + (f" --frames {args.frames}" if args.frames != FRAMES
                                                               else "")}
    write_json(args.output, data)
    plot(results, Path(args.output).with_suffix(".png"))
    print(json.dumps({k: {q: v for q, v in r.items() if q != "curve"} for k, r in results.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
