"""Benchmark of single-image estimation: accuracy on synthetic sets, real photos, speed.

Protocol (after the paper's section 3.1), 640x480 frames:

- ``syn1c``: centre at the image centre, k1 swept over barrel and pincushion
  up to 0.6 K_max;
- ``syn2c``: k1 = -1e-6 with the centre moved inside the search window;
- sources: rendered chessboards and a rectangle pattern (analytic, no border
  effects) and the real aerial photo (sampled, reflected at its border);
- metric: RMSE of checkpoints every 16 px between the true and the estimated
  undistortion (eq. 13 as corrected in docs/paper-errata.md);
- speed: edge detection plus the full (k1, xc, yc) search, and the search alone,
  on 1 and 2 cores (POCL_MAX_PTHREAD_COUNT, three alternating subprocesses each,
  medians of their 15 repeats), and one search level against the NumPy twin.

Run: ``python -m zoomcorr.perf.search_bench [--quick]``; writes
``perf/results/search.json`` and ``search.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ..calib.estimate import estimate
from ..calib.metrics import checkpoint_rmse
from ..calib.synth import chessboard, distort_image, render_distorted
from ..host.imageio import read_image
from ..host.model import DivisionModel
from .common import add_output, environment, save_figure, write_json

W, H = 640, 480
def rectangles(xu, yu, seed=7):
    """A pattern of axis-aligned rectangles (windows on a facade), grey levels."""
    rng = np.random.default_rng(seed)
    out = np.full(xu.shape, 90.0, np.float32)
    for _ in range(60):
        x0, y0 = rng.uniform(-200, 840), rng.uniform(-150, 630)
        w, h = rng.uniform(20, 160), rng.uniform(20, 120)
        inside = (xu >= x0) & (xu < x0 + w) & (yu >= y0) & (yu < y0 + h)
        out = np.where(inside, np.float32(rng.uniform(140, 240)), out)
    return out


SOURCES = {
    "chess40": lambda x, y: chessboard(x, y, square=40, origin=(5, 7), angle_deg=3),
    "chess28": lambda x, y: chessboard(x, y, square=28, origin=(-3, 11), angle_deg=-8),
    "rects": rectangles,
}


def kmax(cx=(W - 1) / 2, cy=(H - 1) / 2):
    return DivisionModel(0, cx, cy).k1_limit(W, H)


def cases(quick):
    c = ((W - 1) / 2, (H - 1) / 2)
    fr = [-0.6, -0.3, 0.3, 0.6] if quick else [-0.6, -0.45, -0.3, -0.15, 0.15, 0.3, 0.45, 0.6]
    syn1c = [DivisionModel(f * kmax(), *c) for f in fr]
    offs = [(25, 18), (-30, 10)] if quick else [(25, 18), (-30, 10), (12, -22), (-18, -16), (31, 0),
                                                 (0, 23), (-8, 5), (20, -9)]
    syn2c = [DivisionModel(-1e-6, c[0] + dx, c[1] + dy) for dx, dy in offs]
    return {"syn1c": syn1c, "syn2c": syn2c}


def aerial_frame(model, aero):
    # the photo scaled up so that more of the undistorted view lies inside it
    import cv2
    big = cv2.resize(aero, None, fx=1.5, fy=1.5, interpolation=cv2.INTER_CUBIC)
    return distort_image(big, model, size=(W, H), offset=(160.0, 120.0))


def run_synthetic(quick, aero):
    rows = []
    sources = dict(SOURCES)
    for set_name, models in cases(quick).items():
        for src_name in list(sources) + ["aerial"]:
            for m in models:
                if src_name == "aerial":
                    img = aerial_frame(m, aero)
                else:
                    img = render_distorted(sources[src_name], m, W, H, noise=1.0)
                est = estimate(img, pattern="none")   # the voting search, not the corners
                rows.append({"set": set_name, "source": src_name, "true": [m.k1, m.xc, m.yc],
                             "estimate": [est.k1, est.xc, est.yc],
                             "rmse": checkpoint_rmse(m, est.model, W, H), "confident": est.confident,
                             "reasons": est.reasons, "seconds": est.seconds})
                print(f"{set_name} {src_name:8s} k1={m.k1: .3e} c=({m.xc:.1f},{m.yc:.1f}) "
                      f"rmse={rows[-1]['rmse']:.3f} conf={est.confident} {est.seconds:.2f}s", flush=True)
    return rows


def time_search_here(repeats=5):
    """Median time of the full (k1, xc, yc) search (and of the whole estimate) on a 640x480 image."""
    from ..calib.edges import detect_edges
    from ..calib.search import SearchConfig, search, subsample
    from ..calib.vote_engine import OpenCLVoteEngine

    img = render_distorted(SOURCES["chess40"], DivisionModel(-1e-6, 330, 232), W, H, noise=1.0)
    estimate(img, pattern="none")  # warm-up: program builds
    t_search, t_only, t_total = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        edges = detect_edges(img)
        sub = subsample(edges, SearchConfig().max_points)
        engine = OpenCLVoteEngine(sub, SearchConfig())
        t1 = time.perf_counter()
        search(engine)
        t2 = time.perf_counter()
        t_search.append(t2 - t0)
        t_only.append(t2 - t1)
        t0 = time.perf_counter()
        estimate(img, pattern="none")
        t_total.append(time.perf_counter() - t0)
    return {"search_s": float(np.median(t_search)), "search_only_s": float(np.median(t_only)),
            "estimate_s": float(np.median(t_total)),
            "samples": {"search_s": t_search, "search_only_s": t_only, "estimate_s": t_total}}


def twin_ratio():
    """One search level (396 candidates) by the kernel and by its NumPy twin."""
    from ..calib.edges import detect_edges
    from ..calib.search import SearchConfig, subsample
    from ..calib.vote_engine import NumpyVoteEngine, OpenCLVoteEngine

    cfg = SearchConfig()
    img = render_distorted(SOURCES["chess40"], DivisionModel(-1e-6, 330, 232), W, H, noise=1.0)
    sub = subsample(detect_edges(img), cfg.max_points)
    cands = np.array([(k, x, y) for k in np.linspace(-2e-6, 0, 11)
                      for x in np.linspace(300, 340, 6) for y in np.linspace(220, 250, 6)])
    eng = OpenCLVoteEngine(sub, cfg)
    eng.votes(cands)
    t0 = time.perf_counter()
    for _ in range(3):
        v_cl = eng.votes(cands)
    t_cl = (time.perf_counter() - t0) / 3
    t0 = time.perf_counter()
    v_np = NumpyVoteEngine(sub, cfg).votes(cands)
    t_np = time.perf_counter() - t0
    return {"candidates": len(cands), "points": len(sub), "kernel_s": t_cl, "twin_s": t_np,
            "speedup": t_np / t_cl, "same_best": int(np.argmax(v_cl)) == int(np.argmax(v_np))}


def summarise(rows):
    out = {}
    for set_name in ("syn1c", "syn2c"):
        for src in sorted({r["source"] for r in rows}):
            sel = [r for r in rows if r["set"] == set_name and r["source"] == src]
            if not sel:
                continue
            rm = np.array([r["rmse"] for r in sel])
            conf = np.array([r["confident"] for r in sel])
            out[f"{set_name}/{src}"] = {
                "n": len(sel), "mean_rmse": float(rm.mean()), "max_rmse": float(rm.max()),
                "confident": int(conf.sum()),
                "max_rmse_confident": float(rm[conf].max()) if conf.any() else None}
    return out


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, set_name in zip(axes, ("syn1c", "syn2c")):
        for i, src in enumerate(sorted({r["source"] for r in rows})):
            sel = [r for r in rows if r["set"] == set_name and r["source"] == src]
            xs = np.arange(len(sel)) + 0.18 * i
            ax.scatter(xs, [max(r["rmse"], 1e-3) for r in sel], label=src,
                       marker="o", facecolors=["C%d" % i if r["confident"] else "none" for r in sel],
                       edgecolors="C%d" % i)
        ax.set_yscale("log")
        ax.axhline(0.25 if set_name == "syn1c" else 0.5, color="k", lw=0.8, ls="--", label="target")
        ax.set_title(f"{set_name}: RMSE per image (hollow: not confident)")
        ax.set_xlabel("case")
        ax.set_ylabel("RMSE (px)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer cases, no core scaling")
    ap.add_argument("--time-only", action="store_true", help=argparse.SUPPRESS)
    add_output(ap, "search.json")
    args = ap.parse_args(argv)
    if args.time_only:
        print(json.dumps(time_search_here()))
        return 0
    from ..demo import sample_path
    aero = read_image(sample_path("aero1.jpg"))
    rows = run_synthetic(args.quick, aero)
    speed = {"this_process": time_search_here()}
    if not args.quick:
        # 1 and 2 PoCL threads in alternating subprocesses (the machine drifts): 3 each, medians
        # over all their repeats
        runs = {1: [], 2: []}
        for _ in range(3):
            for threads in (1, 2):
                # PYTHONSAFEPATH: the installed package, not a source tree in the current folder
                env = dict(os.environ, POCL_MAX_PTHREAD_COUNT=str(threads), PYTHONSAFEPATH="1")
                r = subprocess.run([sys.executable, "-m", "zoomcorr.perf.search_bench", "--time-only"],
                                   capture_output=True, text=True, env=env, check=True)
                runs[threads].append(json.loads(r.stdout.strip().splitlines()[-1]))
        for threads, rs in runs.items():
            speed[f"pocl_threads_{threads}"] = {
                k: float(np.median(np.concatenate([r["samples"][k] for r in rs]))) for k in rs[0]["samples"]}
            speed[f"pocl_threads_{threads}"]["samples"] = sum(len(r["samples"]["search_s"]) for r in rs)
        one, two = speed["pocl_threads_1"], speed["pocl_threads_2"]
        # edges + search (what an estimate waits for), and the search alone (the kernel's part)
        speed["scaling_2_over_1"] = one["search_s"] / two["search_s"]
        speed["scaling_2_over_1_search_only"] = one["search_only_s"] / two["search_only_s"]
    twin = twin_ratio()
    from ..host.device import default_context
    data = {"environment": environment(default_context()[1]), "summary": summarise(rows),
            "speed": speed, "twin": twin, "synthetic": rows,
            "command": "python -m zoomcorr.perf.search_bench" + (" --quick" if args.quick else "")}
    out = write_json(args.output, data)
    plot(rows, Path(args.output).with_suffix(".png"))
    print(json.dumps({"summary": data["summary"], "speed": speed, "twin": twin}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
