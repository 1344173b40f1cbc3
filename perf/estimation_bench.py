"""Estimation on frames rendered through real lens profiles (lensfun), at 1080p and 4K.

Each case is one zoom lens of lensfun's database (Debian's
liblensfun-data-v1) at the wide end of its range, the profile's own model
(poly3, poly5 or ptlens, not the division model) with its distortion centre
moved off the image centre, and one scene rendered through it: a chessboard,
or a grid of thin lines. ``zoomcorr.estimate`` then sees only the image.

Straightness after correction is measured on test lines independent of the
scene: a grid of straight lines of the undistorted view (rows, columns and
two diagonals across the frame), distorted by the true lens, corrected by the
estimate, and each fitted with a straight line; the figure is the RMS
distance of their points to those lines, in pixels of the distorted image
(``zoomcorr.calib.refine.straightness_residuals``). The floor is the same
figure for the best two-parameter division model fitted to the true lens
(the true centre, the radii over the frame): what no estimate of the model
can beat.

Run: ``python -m zoomcorr.perf.estimation_bench [--quick] [--lenses N]``;
writes ``perf/results/estimation.json``. Skips where no lensfun database is found.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..calib.estimate import estimate
from ..calib.importers import (
    convert,
    frame_radii,
    lensfun_forward,
    lensfun_lenses,
    lensfun_unit,
)
from ..calib.refine import straightness_residuals
from ..calib.synth import chessboard, render_distorted
from ..host.errors import InputError
from .common import finish_figure, lensfun_parser, write_json

SIZES = {"1920x1080": (1920, 1080), "3840x2160": (3840, 2160)}


class LensfunLens:
    """A lensfun profile on a frame, its centre at ``centre``: distorted <-> undistorted pixels."""

    def __init__(self, model, params, width, height, centre):
        self.model, self.params = model, params
        self.unit = lensfun_unit(width, height)
        self.centre = np.asarray(centre, np.float64)
        far = 1.2 * math.hypot(width, height) / self.unit
        ru = np.linspace(0.0, far, 40001)
        rd = lensfun_forward(model, params, ru)
        fold = np.flatnonzero(np.diff(rd) <= 0)
        end = fold[0] + 1 if len(fold) else len(ru)
        corner = math.hypot(max(centre[0], width - 1 - centre[0]), max(centre[1], height - 1 - centre[1]))
        if rd[end - 1] * self.unit < 1.02 * corner:
            raise InputError(f"lensfun {model} {params} folds back inside the frame")
        self._ru, self._rd = ru[:end] * self.unit, rd[:end] * self.unit

    def _map(self, p, r_from, r_to):
        d = np.asarray(p, np.float64) - self.centre
        r = np.hypot(d[:, 0], d[:, 1])
        s = np.divide(np.interp(r, r_from, r_to), r, out=np.ones_like(r), where=r > 0)
        return self.centre + d * s[:, None]

    def undistort_points(self, p):
        return self._map(p, self._rd, self._ru)

    def distort_points(self, p):
        return self._map(p, self._ru, self._rd)


def line_grid(xu, yu, spacing, width=3.0, origin=(0.0, 0.0), contrast=(30, 220)):
    """Dark straight lines (``width`` px) every ``spacing`` px, both ways, on a light ground."""
    du = np.abs((xu - origin[0] + spacing / 2) % spacing - spacing / 2)
    dv = np.abs((yu - origin[1] + spacing / 2) % spacing - spacing / 2)
    return np.where(np.minimum(du, dv) < width / 2, contrast[0], contrast[1]).astype(np.float32)


def render(pattern, lens, width, height, supersample=2, noise=1.5, seed=0):
    """The scene ``pattern(xu, yu)`` as the lens sees it, uint8, box-filtered, with sensor noise."""
    return render_distorted(pattern, lens, width, height, supersample=supersample, noise=noise, seed=seed)


def test_lines(lens, width, height, n=9, samples=400):
    """Straight lines of the undistorted view across the frame, as the lens shows them.

    Returns ``(points, groups)``: distorted (x, y) inside the frame and a line index each.
    """
    corners = lens.undistort_points(np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]],
                                             float))
    x0, y0 = corners[:, 0].min(), corners[:, 1].min()
    x1, y1 = corners[:, 0].max(), corners[:, 1].max()
    t = np.linspace(0, 1, samples)
    lines = []
    for f in np.linspace(0.04, 0.96, n):
        lines.append(np.column_stack([x0 + f * (x1 - x0) + 0 * t, y0 + t * (y1 - y0)]))
        lines.append(np.column_stack([x0 + t * (x1 - x0), y0 + f * (y1 - y0) + 0 * t]))
    lines.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
    lines.append(np.column_stack([x0 + t * (x1 - x0), y1 - t * (y1 - y0)]))
    pts, groups = [], []
    for q, line in enumerate(lines):
        d = lens.distort_points(line)
        inside = (d[:, 0] >= 0) & (d[:, 0] <= width - 1) & (d[:, 1] >= 0) & (d[:, 1] <= height - 1)
        if inside.sum() >= 20:
            pts.append(d[inside])
            groups.append(np.full(inside.sum(), len(pts) - 1))
    return np.concatenate(pts), np.concatenate(groups)


def straightness(model, points, groups):
    """RMS and largest distance (px of the distorted image) of the corrected test lines to straight lines."""
    try:
        r = straightness_residuals(points, groups, model, int(groups.max()) + 1)
    except InputError:
        return math.inf, math.inf
    return float(np.sqrt(np.mean(r * r))), float(np.max(np.abs(r)))


def floor_model(lens, width, height):
    """The best two-parameter division model of the true lens (its centre, radii over the frame)."""
    rd = frame_radii(width, height, centre=tuple(lens.centre))
    ru = np.interp(rd, lens._rd, lens._ru)
    for choice in ("k1k2", "k1"):
        try:
            return convert(rd, ru, tuple(lens.centre), width, height, choice)[0]
        except InputError:
            continue
    raise InputError("no division model fits this lens over the frame")


def wide_ends(db=None, count=12):
    """``count`` rectilinear zoom lenses spread over the database: (name, model, params, focal) at their
    wide end (fisheyes are another projection, not a radial distortion of a rectilinear one)."""
    zooms = []
    for lens in lensfun_lenses(db):
        dist = lens["distortion"]
        if len(dist) >= 3 and lens["type"] == "rectilinear":
            f = min(dist)
            zooms.append((f"{lens['maker']} {lens['model']}", *dist[f], f))
    zooms.sort(key=lambda z: z[0])
    pick = np.linspace(0, len(zooms) - 1, count).round().astype(int)
    return [zooms[i] for i in sorted(set(pick.tolist()))]


SCENES = {
    "chessboard": lambda w, h: (lambda xu, yu: chessboard(xu, yu, square=h / 13, origin=(w * 0.01, h * 0.02),
                                                          angle_deg=2.0)),
    "line grid": lambda w, h: (lambda xu, yu: line_grid(xu, yu, spacing=h / 9, width=max(2.0, h / 360),
                                                        origin=(w * 0.013, h * 0.021))),
}


def run_case(name, model, params, focal, size, scene, index):
    w, h = SIZES[size]
    shift = (0.02 * w * (1 if index % 2 else -1), 0.015 * h * (1 if index % 3 else -1))
    lens = LensfunLens(model, params, w, h, ((w - 1) / 2 + shift[0], (h - 1) / 2 + shift[1]))
    img = render(SCENES[scene](w, h), lens, w, h, seed=index)
    pts, grp = test_lines(lens, w, h)
    raw = straightness(DivisionModel_identity(lens), pts, grp)
    floor = straightness(floor_model(lens, w, h), pts, grp)
    t0 = time.perf_counter()
    est = estimate(img)
    seconds = time.perf_counter() - t0
    got = straightness(est.model, pts, grp)
    return {"lens": name, "profile": {"model": model, **params}, "focal_mm": focal, "size": size,
            "scene": scene, "true_centre": lens.centre.tolist(), "raw_rms_px": raw[0],
            "floor_rms_px": floor[0], "rms_px": got[0], "max_px": got[1], "confident": bool(est.confident),
            "reasons": est.reasons, "model": est.model_kind, "k1": est.k1, "k2": est.k2,
            "centre": [est.xc, est.yc], "seconds": seconds}


def DivisionModel_identity(lens):
    from ..host.model import DivisionModel
    return DivisionModel(0.0, *lens.centre)


def summarise(rows):
    out = {}
    for size in sorted({r["size"] for r in rows}):
        sel = [r for r in rows if r["size"] == size]
        rms = np.array([r["rms_px"] for r in sel])
        out[size] = {"cases": len(sel), "median_rms_px": float(np.median(rms)), "worst_rms_px": float(rms.max()),
                     "median_floor_px": float(np.median([r["floor_rms_px"] for r in sel])),
                     "median_raw_px": float(np.median([r["raw_rms_px"] for r in sel])),
                     "confident_fraction": float(np.mean([r["confident"] for r in sel])),
                     "k1k2_fraction": float(np.mean([r["model"] == "k1k2" for r in sel])),
                     "median_seconds": float(np.median([r["seconds"] for r in sel])),
                     "worst_seconds": float(np.max([r["seconds"] for r in sel]))}
    return out


def plot(rows, path):
    """Straightness after correction against the floor, per case (log-log; the diagonal is the floor)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 5))
    marks = {("1920x1080", "chessboard"): "o", ("1920x1080", "line grid"): "s", ("3840x2160", "chessboard"): "^"}
    for (size, scene), mark in marks.items():
        sel = [r for r in rows if r["size"] == size and r["scene"] == scene]
        if not sel:
            continue
        for conf in (True, False):
            pts = [r for r in sel if r["confident"] == conf]
            if not pts:
                continue
            ax.scatter([max(r["floor_rms_px"], 1e-3) for r in pts], [r["rms_px"] for r in pts], marker=mark,
                       facecolors=None if conf else "none", edgecolors="C3" if not conf else None,
                       label=f"{size} {scene}" + ("" if conf else " (not confident)"))
    lim = [1e-3, 10]
    ax.plot(lim, lim, "k--", lw=0.8, label="floor")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lim)
    ax.set_xlabel("floor: best two-parameter model of the true lens (px RMS)")
    ax.set_ylabel("estimate (px RMS)")
    finish_figure(fig, ax, "straightness after correction, lensfun-rendered frames", path, legend_size=7)


def main(argv=None):
    ap = lensfun_parser(__doc__, "estimation.json")
    ap.add_argument("--lenses", type=int, default=12, help="zoom lenses at 1080p (default 12)")
    ap.add_argument("--lenses-4k", type=int, default=4, help="of them, how many also at 4K (default 4)")
    ap.add_argument("--quick", action="store_true", help="2 lenses, 1080p only")
    args = ap.parse_args(argv)
    try:
        lenses = wide_ends(args.db, 2 if args.quick else args.lenses)
    except InputError as exc:
        print(f"skipped: {exc}")
        return 0
    rows = []
    for i, (name, model, params, focal) in enumerate(lenses):
        for size in ("1920x1080",) + (("3840x2160",) if not args.quick and i < args.lenses_4k else ()):
            for scene in SCENES:
                if size == "3840x2160" and scene != "chessboard":
                    continue
                try:
                    r = run_case(name, model, params, focal, size, scene, i)
                except InputError as exc:
                    print(f"{size} {scene:10s} {name[:40]:40s} skipped: {exc}", flush=True)
                    continue
                rows.append(r)
                print(f"{size} {scene:10s} {name[:40]:40s} raw {r['raw_rms_px']:7.3f} floor {r['floor_rms_px']:6.3f} "
                      f"estimate {r['rms_px']:7.3f} (max {r['max_px']:.2f}) {r['model']:4s} "
                      f"{'confident' if r['confident'] else 'NOT: ' + '; '.join(r['reasons'])} {r['seconds']:.2f} s",
                      flush=True)
    data = {"summary": summarise(rows), "cases": rows,
            "command": "python -m zoomcorr.perf.estimation_bench" + (" --quick" if args.quick else "")}
    write_json(args.output, data)
    plot(rows, Path(args.output).with_suffix(".png"))
    print(json.dumps(data["summary"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
